"""The page's camera: off-screen MuJoCo rendering in a thread of its own, as JPEG frames.

The control loop must keep the control rate whatever rendering costs. Off-screen EGL on a
machine without a GPU is Mesa's software rasteriser, whose frame time grows with the
machine's load. So the camera renders a copy of the scene: the control thread hands it the
simulator state after each step (:meth:`Camera.offer`, a few microseconds), and the camera
thread renders the newest state it has, skipping any it had no time for. A slow frame then
delays the next frame, never the robot. A state equal to the last one rendered (the robot
waiting at an alarm, or for a person's key) is not rendered or sent again, so the frame rate
a page sees is that of new pictures.

The camera has its own copy of the MuJoCo model (so that no rendering setting touches the
physics' model) and its own ``MjData``, and owns its OpenGL context: ``mujoco.Renderer`` makes
it current in the thread that creates it. What it needs of an env is the render surface
every task family's env has: ``model`` and ``data`` (MuJoCo's ``MjModel`` and ``MjData``)
and ``prepare_render()`` (place the goal marker in the model after a reset). A reset may
move a marker or a body in the model (a Fetch goal, a Meta-World drawer), so each offered
state carries the model's site and body poses along. The view is the task's free camera
(:attr:`aril.tasks.Task.camera`, else :data:`CAMERA`).

Its platform is the one ``MUJOCO_GL`` named when mujoco was imported; the ``aril`` command
sets it to EGL when it is unset (:func:`aril.kernels.default_gl`), so that ``aril serve``
runs on a machine without a display. A machine that cannot render gets one line
(:class:`RendererError`).
"""

from __future__ import annotations

import copy
import gc
import io
import logging
import math
import os
import sys
import threading
import time
import warnings
from collections.abc import Callable, Mapping
from typing import Any

import mujoco
import numpy as np
from PIL import Image

log = logging.getLogger(__name__)

FRAME_SIZE = (320, 240)
"""Width and height of the frames."""

JPEG_QUALITY = 80

CAMERA = {"distance": 1.5, "azimuth": 155.0, "elevation": -26.0, "lookat": (1.3, 0.75, 0.6)}
"""The free camera of a task that states none (``Task.camera`` is ``None``: the Fetch
tasks): from the far side of the table, facing the robot, a little from its left. Screen up
is about world -x and screen right world +y (:func:`screen_axes`). It frames the table top
and the height a carried cube is lifted to."""

Axis = tuple[float, float, float]

_STATE = mujoco.mjtState.mjSTATE_INTEGRATION

_SCENE = ("site_pos", "site_quat", "body_pos", "body_quat")
"""The model's arrays a reset may change and a picture shows (goal markers; the drawer, door
or button box a Meta-World instance places): copied with every offered state."""

_Scene = tuple[np.ndarray, ...]

_COSTLY = (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION)
"""Render passes the frames go without: in the software rasteriser a Meta-World frame (one
shadow-casting light, a reflective floor) cost ~115 ms with them and ~14 ms without. The
Fetch scenes cast no shadows and reflect nothing: their frames are the same either way."""


def screen_axes(pose: Mapping[str, Any]) -> tuple[Axis, Axis]:
    """The world axes nearest to screen up and screen right on the table, for a free camera
    ``pose`` (``azimuth`` in degrees, as MuJoCo's ``MjvCamera``).

    Up is the camera's horizontal forward, ``(cos az, sin az, 0)``, rounded to the nearest
    signed world axis (x on a tie); right is the other horizontal axis, signed as the
    camera's right, ``(sin az, -cos az, 0)``. :data:`CAMERA` gives up -x, right +y.
    """
    az = math.radians(float(pose["azimuth"]))
    fx, fy = math.cos(az), math.sin(az)
    rx, ry = fy, -fx
    if abs(fx) >= abs(fy) - 1e-12:  # a tie (az = 45 degrees, up to rounding): x
        return (math.copysign(1.0, fx), 0.0, 0.0), (0.0, math.copysign(1.0, ry), 0.0)
    return (0.0, math.copysign(1.0, fy), 0.0), (math.copysign(1.0, rx), 0.0, 0.0)


class RendererError(RuntimeError):
    """The camera cannot render: one line, naming ``MUJOCO_GL`` and the renderer's reason."""


def _renderer_error(e: BaseException, said: list[str] | None = None) -> RendererError:
    if isinstance(e, RendererError):
        return e
    why = (str(e).strip().splitlines() or [type(e).__name__])[0]
    extra = f"; {said[0]}" if said else ""
    gl = os.environ.get("MUJOCO_GL", "")
    return RendererError(f"the camera cannot render with MUJOCO_GL={gl or '(unset)'}: {why}{extra}")


def check_renderer(size: tuple[int, int] = FRAME_SIZE) -> None:
    """Make and free a renderer of ``size``, so that a machine that cannot render learns it
    at once, before a session is made.

    Called from the main thread before any other starts, so that the warnings a failing
    platform prints (GLFW's, without a display) become part of the one line.

    Raises:
        RendererError: no renderer can be made, with the renderer's reason.
    """
    model = mujoco.MjModel.from_xml_string("<mujoco/>")
    model.vis.global_.offwidth, model.vis.global_.offheight = size
    hook = sys.unraisablehook
    # A GL context that failed half-way raises again when it is garbage-collected (mujoco's
    # EGL context frees what it never made); that second traceback would break the line.
    sys.unraisablehook = lambda _: None
    error: RendererError | None = None
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                mujoco.Renderer(model, height=size[1], width=size[0]).close()
            except Exception as e:
                said = [str(w.message).strip().splitlines()[0] for w in caught if str(w.message)]
                error = _renderer_error(e, said)
        # Outside the except block: its traceback no longer holds the half-made context.
        gc.collect()
    finally:
        sys.unraisablehook = hook
    if error is not None:
        raise error


class Camera:
    """JPEG frames of an env's scene, rendered in a background thread.

    Args:
        env: the task's env (:func:`aril.envs.make_env`) whose scene to show: it gives
            ``model``, ``data`` and ``prepare_render()``.
        publish: called with each JPEG frame, from the camera thread.
        size: frame width and height.
        pose: the free camera (``distance``, ``azimuth``, ``elevation``, ``lookat``;
            :attr:`aril.tasks.Task.camera`); ``None``: :data:`CAMERA`.
    """

    def __init__(
        self,
        env: Any,
        publish: Callable[[bytes], None],
        size: tuple[int, int] = FRAME_SIZE,
        pose: Mapping[str, Any] | None = None,
    ) -> None:
        self._env = env
        self._publish = publish
        self.width, self.height = size
        self.pose = dict(CAMERA if pose is None else pose)
        """The free camera the frames are rendered from."""
        m = copy.deepcopy(env.model)
        # No 4x multisampling (the scenes' default): in the software rasteriser it made a
        # 320x240 frame cost ~26 ms instead of ~10 ms (nor shadows and reflections: _COSTLY).
        m.vis.quality.offsamples = 0
        m.vis.global_.offwidth, m.vis.global_.offheight = self.width, self.height
        self._model = m
        self._data = mujoco.MjData(m)
        self._slot: tuple[np.ndarray, _Scene] | None = None
        self._cv = threading.Condition()
        self._stop = False
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._times: list[float] = []
        self._last: tuple[np.ndarray, _Scene] | None = None
        self.render_s = 0.0
        """Smoothed seconds per rendered frame (render and JPEG encoding)."""
        self.rendered = 0
        """Frames rendered (an unchanged scene is neither rendered nor sent again)."""

    def start(self) -> None:
        """Start the camera thread; returns once it has rendered a frame.

        Raises:
            RendererError: it could not render (one line, with the renderer's reason).
        """
        self._thread = threading.Thread(target=self._run, name="aril-serve-camera", daemon=True)
        self._thread.start()
        self._ready.wait()
        if isinstance(self._error, Exception):
            raise _renderer_error(self._error) from self._error
        if self._error is not None:
            raise self._error

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the camera thread."""
        with self._cv:
            self._stop = True
            self._cv.notify()
        if self._thread is not None:
            self._thread.join(timeout)

    def new_episode(self) -> None:
        """Place the goal marker after a reset (from the control thread): the env's
        ``prepare_render()``."""
        self._env.prepare_render()

    def offer(self) -> None:
        """Hand the camera the env's current state (from the control thread)."""
        m = self._env.model
        state = np.empty(mujoco.mj_stateSize(m, _STATE))
        mujoco.mj_getState(m, self._env.data, state, _STATE)
        scene = tuple(getattr(m, name).copy() for name in _SCENE)
        with self._cv:
            self._slot = (state, scene)  # an older state not yet rendered is dropped
            self._cv.notify()

    @property
    def fps(self) -> float | None:
        """Frames rendered per second, over the last 30 (while the scene changes)."""
        t = self._times
        return round((len(t) - 1) / (t[-1] - t[0]), 1) if len(t) > 1 and t[-1] > t[0] else None

    def _run(self) -> None:
        try:
            renderer = mujoco.Renderer(self._model, height=self.height, width=self.width)
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            cam.distance = float(self.pose["distance"])
            cam.azimuth = float(self.pose["azimuth"])
            cam.elevation = float(self.pose["elevation"])
            cam.lookat[:] = np.asarray(self.pose["lookat"], dtype=np.float64)
            self.offer()
            first = self._frame(renderer, cam)
            if first is not None:
                self._publish(first)
        except BaseException as e:  # reported by start(), in the caller's thread
            self._error = e
            self._ready.set()
            return
        self._ready.set()
        try:
            while True:
                with self._cv:
                    while self._slot is None and not self._stop:
                        self._cv.wait()
                    if self._stop:
                        return
                jpeg = self._frame(renderer, cam)
                if jpeg is not None:
                    self._publish(jpeg)
        except Exception:
            log.exception("the camera stopped on an error; the robot goes on without it")
        finally:
            renderer.close()

    def _frame(self, renderer: mujoco.Renderer, cam: mujoco.MjvCamera) -> bytes | None:
        """The newest offered state as a JPEG; ``None`` if it is the scene last rendered."""
        with self._cv:
            slot, self._slot = self._slot, None
        assert slot is not None
        t0 = time.perf_counter()
        state, scene = slot
        last = self._last
        if last is not None and np.array_equal(last[0], state) and _same(last[1], scene):
            return None  # the robot waits (an alarm, a person thinking): nothing new to see
        m, d = self._model, self._data
        mujoco.mj_setState(m, d, state, _STATE)
        for name, values in zip(_SCENE, scene, strict=True):
            getattr(m, name)[:] = values
        mujoco.mj_forward(m, d)
        renderer.update_scene(d, camera=cam)
        for flag in _COSTLY:
            renderer.scene.flags[flag] = 0
        buf = io.BytesIO()
        Image.fromarray(renderer.render()).save(buf, "JPEG", quality=JPEG_QUALITY)
        now = time.perf_counter()
        self.render_s = 0.9 * self.render_s + 0.1 * (now - t0) if self.render_s else now - t0
        self.rendered += 1
        self._times = [*self._times[-30:], now]
        self._last = (state, scene)
        return buf.getvalue()


def _same(a: _Scene, b: _Scene) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


__all__ = ["CAMERA", "FRAME_SIZE", "Camera", "RendererError", "check_renderer", "screen_axes"]
