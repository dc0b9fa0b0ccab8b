"""The failure strip: a few frames of a failure the monitor caught, in a grid
(:func:`failure_strip`, :func:`write_failure_strip` for a PNG).

A *caught failure* is a test episode which the policy, run alone to the end (alarms do not
stop it, as in :func:`aril.loop.evaluate.evaluate_policy`), does not solve, and in which the
monitor alarmed. That is a true positive of the paper's failure prediction (section 4.2):
the failure the monitor would have handed over before.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from aril.gate.monitor import Monitor
from aril.render.frames import (
    AFTER_RGB,
    ALARM_RGB,
    FAILED_RGB,
    POLICY_RGB,
    band,
    band_height,
    check_size,
    compose,
    font_size,
    grid,
    panel_height,
)
from aril.render.panel import TracePanel, gate_label
from aril.render.rollouts import (
    find_caught_failure,
    gate_summary,
    make_monitor,
    make_render_env,
)
from aril.render.video import write_png
from aril.settings import Gate

if TYPE_CHECKING:
    from aril.gate.uncertainty import Calibration
    from aril.learn.bundle import ModelBundle


def spread_steps(last: int, must: Sequence[int], n: int) -> list[int]:
    """``n`` steps of ``0 .. last`` including ``must``, the rest spread out (farthest first)."""
    picks = set(must)
    while len(picks) < min(n, last + 1):
        free = [s for s in range(last + 1) if s not in picks]
        picks.add(max(free, key=lambda s: (min(abs(s - p) for p in picks), -s)))
    return sorted(picks)


def failure_strip(
    bundle: ModelBundle,
    *,
    seed: int = 0,
    search: int = 100,
    n_frames: int = 6,
    columns: int | None = 3,
    gate: Gate | None = None,
    calibration: Calibration | None = None,
    monitor: Monitor | None = None,
    width: int = 400,
    height: int = 300,
    min_alarm_step: int = 1,
) -> tuple[np.ndarray, dict[str, Any]]:
    """A picture of a failure the monitor caught: ``n_frames`` frames of it in a grid.

    The episode is the first caught failure (:func:`aril.render.find_caught_failure`) among
    the first ``search`` test instances at ``seed``, under the gate. The frames are its
    first state, the alarm, its last state and others spread between them; each tile shows
    the trace up to its step, with the threshold and the alarm marker, and the part after
    the alarm shaded: what the policy did where the expert would have taken over. A header
    above the grid names the instance, the gate and what happened.

    Args:
        bundle: the trained model.
        seed, search: test-set seed and how many of its instances to try.
        n_frames: frames in the picture (>= 3).
        columns: tiles per row (``None``: one row).
        gate, calibration, monitor: the gate, as for :func:`aril.render.render_rollouts`
            (default the task's).
        width, height: camera size of one tile (even).
        min_alarm_step: the earliest alarm step that counts.

    Returns:
        ``(image (H, W, 3) uint8, info)``; ``info`` has the instance, the alarm step and
        reason, the episode's steps, the steps shown and the episodes tried.

    Raises:
        RuntimeError: no caught failure among the instances tried.
    """
    if not isinstance(n_frames, int) or n_frames < 3:
        raise ValueError(f"n_frames must be an integer >= 3, got {n_frames!r}")
    if columns is not None and (not isinstance(columns, int) or columns < 1):
        raise ValueError(f"columns must be a positive integer or None, got {columns!r}")
    if not isinstance(search, int) or search < 1:
        raise ValueError(f"search must be a positive integer, got {search!r}")
    check_size(width, height)
    monitor = make_monitor(bundle, gate, calibration, monitor)
    env = make_render_env(bundle.task, width, height)
    try:
        found, tried = find_caught_failure(env, monitor, seed, search, min_alarm_step)
        if found is None:
            raise RuntimeError(
                f"no caught failure (policy failed alone, alarm at step >= {min_alarm_step}) "
                f"in the first {search} test instances at seed {seed}"
            )
        shown = spread_steps(found.steps, (0, found.alarm, found.steps), n_frames)
        cams = {}
        for t in shown:
            env.restore(found.snapshots[t])
            cams[t] = env.render()
    finally:
        env.close()
    thr = monitor.threshold
    panel = TracePanel(width, panel_height(height))
    panel.prepare(
        found.scores,
        found.alarm,
        None if thr is None else thr.value,
        max(env.task.max_steps, found.steps),
        gate_label(monitor),
        after="policy alone",
    )
    tiles = []
    for t in shown:
        if t < found.alarm:
            top = ([f"policy  (step {t})"], POLICY_RGB)
        elif t == found.alarm:
            top = ([f"ALARM at step {t}: the expert would take over"], ALARM_RGB)
        else:
            top = ([f"policy alone, past the alarm  (step {t})"], AFTER_RGB)
        bottom = None
        if t == found.steps:
            bottom = ([f"FAILED: out of time at step {t}"], FAILED_RGB)
        tiles.append(compose(cams[t], panel.frame(t), top, bottom=bottom))
    tiled = grid(tiles, columns or len(tiles))
    header = [
        f"{bundle.task}: a failure the monitor caught (test instance {found.index} of the "
        f"test set at seed {seed})",
        f"ALARM at step {found.alarm} ({found.reason}); run on without the expert, the "
        f"policy did not solve the task in {found.steps} steps",
    ]
    size = round(font_size(width) * 1.2)
    head = np.full((band_height(size, len(header)), tiled.shape[1], 3), 255, dtype=np.uint8)
    band(head, header, (40, 40, 40), "top", alpha=1.0, size=size)
    image = np.concatenate([head, tiled], axis=0)
    info = {
        "task": bundle.task,
        "seed": seed,
        "instance_seed": found.instance_seed,
        "test_index": found.index,
        "episodes_tried": tried,
        "alarm_step": found.alarm,
        "alarm_reason": found.reason,
        "steps": found.steps,
        "steps_shown": shown,
        "gate": gate_summary(monitor),
        "size": [int(image.shape[1]), int(image.shape[0])],
    }
    return image, info


def write_failure_strip(bundle: ModelBundle, out: str | os.PathLike, **kwargs: Any) -> dict:
    """:func:`failure_strip` into a PNG file, written atomically; returns its ``info``.

    Raises:
        ValueError: ``out`` is not a ``.png`` or cannot be written.
    """
    path = Path(out)
    if path.suffix.lower() != ".png":
        raise ValueError(f"{path}: a failure strip is a .png file, not {path.suffix or '(none)'!r}")
    image, info = failure_strip(bundle, **kwargs)
    write_png(path, image)
    info["out"] = str(path)
    return info
