"""The video of monitored rollouts: :func:`render_rollouts`.

Each state of an episode is one frame: the camera picture with a caption band on top
saying who acts (``policy``, ``ALARM``, ``expert``), over the uncertainty trace so far
(:class:`aril.render.panel.TracePanel`). The alarm frame and the last frame, whose bottom
band says how the episode ended, are held on screen.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from tqdm.auto import tqdm

from aril.data.demos import instance_seeds
from aril.gate.monitor import Monitor
from aril.loop.evaluate import TEST_STREAM
from aril.render.frames import caption, check_size, compose, panel_height
from aril.render.panel import TracePanel, gate_label
from aril.render.rollouts import (
    Clock,
    Episode,
    gate_summary,
    make_monitor,
    make_render_env,
    run_episode,
)
from aril.render.video import VideoSink, atomic_target, video_format
from aril.settings import Gate
from aril.tasks import make_expert

if TYPE_CHECKING:
    from aril.gate.uncertainty import Calibration
    from aril.learn.bundle import ModelBundle

FPS = 10.0
"""Default frames per second: 2.5 times slower than real time (a control step is 0.04 s),
slow enough to follow the trace."""

ALARM_HOLD_S = 1.0
"""Seconds the alarm frame is held."""
END_HOLD_S = 1.5
"""Seconds the last frame of an episode (with its outcome) is held."""


def render_rollouts(
    bundle: ModelBundle,
    out: str | os.PathLike,
    *,
    episodes: int = 1,
    seed: int = 0,
    gate: Gate | None = None,
    calibration: Calibration | None = None,
    monitor: Monitor | None = None,
    width: int = 480,
    height: int = 360,
    fps: float = FPS,
    alarm_hold_s: float = ALARM_HOLD_S,
    end_hold_s: float = END_HOLD_S,
    progress: bool = False,
) -> dict[str, Any]:
    """Render monitored rollouts of ``bundle`` on test instances into one video.

    The episodes are the first ``episodes`` instances of the test set at ``seed`` (the
    instances of ``aril evaluate --seed``), one after the other. Each state is one frame:
    the initial state, then the state after each action; the alarm frame and the last frame
    are held for ``alarm_hold_s`` and ``end_hold_s`` seconds.

    Args:
        bundle: the trained model; its policy acts.
        out: ``.mp4`` or ``.gif`` file, written atomically (a temporary file in the same
            folder, renamed into place; nothing is left if anything fails).
        episodes: number of episodes.
        seed: test-set seed (0: the fixed held-out set).
        gate: the estimator and threshold rule; default the task's
            (:meth:`aril.tasks.Task.default_gate`: ``dae_rollout`` T=5 at Table 1's k).
        calibration: held-out expert states, for a gate whose rule is calibrated on them.
        monitor: a monitor of ``bundle`` built by the caller instead of ``gate``, e.g.
            ``Monitor.from_parts(bundle, estimator, None)`` for a trace with no threshold.
        width, height: camera frame size (even); the trace panel adds a third of the
            height below it.
        fps: frames per second of the video.
        alarm_hold_s, end_hold_s: how long the alarm and the outcome stay on screen.
        progress: a progress bar on stderr.

    A GIF keeps its frames in memory until it is written (0.7 MB a frame at the default
    size, about 45 MB an episode); an MP4 streams them to ffmpeg.

    Returns:
        A JSON-ready summary: ``out``, ``format``, ``size`` ([w, h] of a video frame),
        ``gate``, per-episode records (``episodes``: instance seed, ``policy_steps``,
        ``alarm_step``, ``alarm_reason``, ``expert_steps``, ``solved``, ``solved_by``,
        ``policy_alone_solved``, ``peak_uncertainty`` (of the monitored states),
        ``frames``, ``hold_frames``), their totals ``frames``
        (one per state shown) and ``hold_frames`` (extra frame times of the holds),
        ``seconds`` (per part of the work), ``frames_per_s`` (over the whole call, set-up
        included) and ``ms_per_frame`` (render, compose, encode). An MP4 holds ``frames +
        hold_frames`` frames; a GIF holds ``frames`` frames, the held ones longer.

    Raises:
        ValueError: an unknown video extension, an unwritable path, bad sizes or counts,
            or a gate that does not fit the bundle (:func:`aril.render.make_monitor`).
    """
    path = Path(out)
    fmt = video_format(path)
    if not isinstance(episodes, int) or isinstance(episodes, bool) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    if not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if not (isinstance(fps, int | float) and 0 < fps <= 60):
        raise ValueError(f"fps must be in (0, 60], got {fps!r}")
    check_size(width, height)
    t_start = time.perf_counter()
    clock = Clock()
    holds_of = {"alarm": max(0, round(alarm_hold_s * fps)), "end": max(0, round(end_hold_s * fps))}
    seeds = instance_seeds(seed, episodes, TEST_STREAM)
    expert = make_expert(bundle.task)
    records: list[dict[str, Any]] = []
    panel_h = panel_height(height)
    with atomic_target(path) as tmp:  # first: an unwritable path fails before any work
        with clock("gate"):
            monitor = make_monitor(bundle, gate, calibration, monitor)
        env = make_render_env(bundle.task, width, height)
        sink = None
        try:
            sink = VideoSink(tmp, fmt, fps)
            panel = TracePanel(width, panel_h)
            label = gate_label(monitor)
            with tqdm(total=episodes, desc="render", unit="episode", disable=not progress) as bar:
                for i, inst_seed in enumerate(seeds):
                    ep = run_episode(env, monitor, expert, inst_seed, clock)
                    with clock("compose"):
                        thr = monitor.threshold
                        panel.prepare(
                            ep.scores,
                            ep.alarm,
                            None if thr is None else thr.value,
                            max(env.task.max_steps, ep.steps),
                            label,
                        )
                    holds = _write_episode(
                        sink, panel, ep, f"episode {i + 1}/{episodes}", holds_of, clock
                    )
                    records.append(_episode_record(ep, holds))
                    bar.update(1)
            with clock("encode"):
                sink.close()
        except BaseException:
            if sink is not None:
                sink.abort()
            raise
        finally:
            env.close()
    total = time.perf_counter() - t_start
    frames = sum(r["frames"] for r in records)
    holds = sum(r["hold_frames"] for r in records)
    seconds = {k: round(v, 3) for k, v in clock.seconds.items()}
    seconds["total"] = round(total, 3)
    return {
        "out": str(path),
        "format": fmt,
        "task": bundle.task,
        "seed": seed,
        "fps": fps,
        "size": [width, height + panel_h],
        "gate": gate_summary(monitor),
        "episodes": records,
        "frames": frames,
        "hold_frames": holds,
        "duration_s": round((frames + holds) / fps, 3),
        "seconds": seconds,
        "frames_per_s": round(frames / total, 2) if total > 0 else None,
        "ms_per_frame": {
            part: round(1000 * clock.seconds.get(part, 0.0) / max(frames, 1), 2)
            for part in ("render", "compose", "encode")
        },
    }


def _write_episode(
    sink: VideoSink,
    panel: TracePanel,
    ep: Episode,
    right: str,
    holds_of: dict[str, int],
    clock: Clock,
) -> int:
    """Compose and write the frames of one episode; returns the hold frames it added."""
    outcome = ep.outcome()
    holds = 0
    for t, (cam, actor) in enumerate(zip(ep.frames, ep.actors, strict=True)):
        with clock("compose"):
            img = compose(
                cam,
                panel.frame(t),
                caption(actor, t, ep.alarm),
                right=right,
                bottom=outcome if actor == "end" else None,
            )
        hold = holds_of.get(actor, 0)
        holds += hold
        with clock("encode"):
            sink.add(img, 1 + hold)
    ep.frames = []  # the camera frames of a written episode are not needed again
    return holds


def _episode_record(ep: Episode, holds: int) -> dict[str, Any]:
    solved_by = None if not ep.solved else ("policy" if ep.alarm is None else "expert")
    return {
        "instance_seed": ep.instance_seed,
        "policy_steps": ep.policy_steps,
        "alarm_step": ep.alarm,
        "alarm_reason": ep.reason,
        "expert_steps": ep.steps - ep.policy_steps,
        "solved": ep.solved,
        "solved_by": solved_by,
        "policy_alone_solved": ep.policy_alone_solved,
        "peak_uncertainty": _peak(ep.scores[: ep.policy_steps + 1]),
        "frames": len(ep.actors),
        "hold_frames": holds,
    }


def _peak(scores: Sequence[float]) -> float | None:
    u = np.asarray(scores, dtype=np.float64)
    u = u[np.isfinite(u)]
    return float(u.max()) if u.size else None
