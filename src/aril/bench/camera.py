"""``camera_frame_ms``: what one frame of ``aril serve``'s camera costs, per task family.

The page shows what the camera thread renders (:class:`aril.serve.camera.Camera`: the newest
state the control loop offers, rendered off-screen and JPEG-encoded). Its frame rate is
``1000 / camera_frame_ms`` while the robot moves, whatever the control rate. A frame is
timed from the offer of a state to the JPEG's publication, in the camera's own thread as
``aril serve`` runs it, on the states of an expert episode (each step a new picture).
"""

from __future__ import annotations

import queue
import time

from aril.bench.timing import summarize
from aril.envs import make_env
from aril.serve.camera import Camera
from aril.tasks import get_task

CAMERA_TASKS = ("pick_and_place", "mw_reach", "rs_lift")
"""One task of each built-in family (each must be installed: a missing one is an error)."""

FRAME_TIMEOUT_S = 60.0


def measure_camera(task: str, frames: int, clock=time.perf_counter) -> dict[str, float]:
    """Statistics of ``camera_frame_ms`` over ``frames`` frames of expert steps, after one
    warm-up frame; the expert starts a new instance when an episode ends."""
    tk = get_task(task)
    env = make_env(task)
    got: queue.Queue[bytes] = queue.Queue()
    seed = 10_000
    env.reset(options={"instance": tk.sample_instance(seed)})
    cam = Camera(env, got.put, pose=tk.camera)
    cam.new_episode()
    cam.start()  # returns once the first frame is rendered
    got.get(timeout=FRAME_TIMEOUT_S)
    ms: list[float] = []
    try:
        while len(ms) < frames + 1:
            _, solved, out_of_time = env.advance(tk.clip_action(tk.expert(env.flat_state())))
            if solved or out_of_time:
                seed += 1
                env.reset(options={"instance": tk.sample_instance(seed)})
                cam.new_episode()
            t = clock()
            cam.offer()
            try:
                got.get(timeout=FRAME_TIMEOUT_S)
            except queue.Empty:
                raise RuntimeError(
                    f"{task}: the camera published no frame in {FRAME_TIMEOUT_S:g} s"
                ) from None
            ms.append((clock() - t) * 1e3)
    finally:
        cam.stop()
        env.close()
    return summarize(ms[1:])


__all__ = ["CAMERA_TASKS", "measure_camera"]
