"""Running monitored episodes to render: the render env, the monitor of a gate, an episode
with the expert's takeover, and the search for a caught failure.

An episode is run under :class:`aril.gate.monitor.Monitor`; at the first alarm the scripted
expert (:func:`aril.tasks.make_expert`) finishes it, as it would in active learning (with
its full step budget counted from the takeover, as :func:`aril.data.demos.demonstrate` gives it).
The episode is also run on from a snapshot of the alarm state with the policy alone,
without the expert and without drawing it, so that the video can say whether the alarm
caught a failure.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from aril.data.demos import instance_seeds
from aril.envs import make_env, sample_instance
from aril.gate.monitor import Monitor
from aril.loop.evaluate import TEST_STREAM
from aril.render.frames import FAILED_RGB, SOLVED_RGB, Caption
from aril.settings import Gate
from aril.tasks import get_task

if TYPE_CHECKING:
    from aril.gate.uncertainty import Calibration
    from aril.learn.bundle import ModelBundle

CAMERA = {"distance": 1.5, "azimuth": 145.0, "elevation": -22.0, "lookat": (1.3, 0.75, 0.6)}
"""The free camera: closer than gymnasium-robotics' default (2.5 m away), which leaves the
cube a few pixels wide; this one frames the table top, the gripper and the goal region."""


def make_monitor(
    bundle: ModelBundle,
    gate: Gate | None = None,
    calibration: Calibration | None = None,
    monitor: Monitor | None = None,
) -> Monitor:
    """The monitor a rendering runs: ``monitor`` as given (built by the caller, e.g. with
    :meth:`Monitor.from_parts`), else ``Monitor(bundle, gate, calibration)`` with ``gate``
    defaulting to the task's (:meth:`aril.tasks.Task.default_gate`).

    Raises:
        ValueError: both a monitor and a gate or calibration, a monitor of another bundle,
            or a gate that does not fit the bundle (e.g. a baseline it lacks, or a
            calibrated rule without ``calibration``).
    """
    if monitor is not None:
        if gate is not None or calibration is not None:
            raise ValueError("give a gate (and its calibration) or a monitor, not both")
        if monitor.bundle is not bundle:
            raise ValueError("the monitor runs another bundle than the one given")
        return monitor
    if gate is None:
        gate = get_task(bundle.task).default_gate()
    return Monitor(bundle, gate, calibration)


def gate_summary(monitor: Monitor) -> dict[str, Any]:
    """The gate of a summary: the estimator's key and the threshold (JSON-ready)."""
    thr = monitor.threshold
    return {
        "estimator": monitor.estimator.key if monitor.estimator is not None else None,
        "threshold": None if thr is None else thr.to_dict(),
    }


def make_render_env(task: str, width: int, height: int) -> Any:
    """A task env that renders RGB frames off-screen, from the task's own camera if it
    states one (:attr:`aril.tasks.Task.camera`), else from :data:`CAMERA`."""
    # MuJoCo picks its GL platform when the first renderer is built; without a display only
    # EGL works, so default to it (an explicit MUJOCO_GL wins).
    os.environ.setdefault("MUJOCO_GL", "egl")
    env = make_env(task, render_mode="rgb_array", width=width, height=height)
    cam = dict(get_task(task).camera or CAMERA)
    cam["lookat"] = np.array(cam["lookat"], dtype=np.float64)
    env.configure_camera(cam)
    return env


class Clock:
    """Accumulated wall time per named part of the work."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    @contextmanager
    def __call__(self, part: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[part] = self.seconds.get(part, 0.0) + time.perf_counter() - t0


@dataclass
class Episode:
    """One rendered episode: a camera frame, a score and an actor per state shown."""

    instance_seed: int
    frames: list[np.ndarray] = field(default_factory=list)
    scores: list[float] = field(default_factory=list)
    """Uncertainty of each state (the monitor's before an alarm, the estimator's on the
    expert's states after it; NaN for the final state, which nobody acts in)."""
    actors: list[str] = field(default_factory=list)
    """``policy``, ``alarm`` (the state the monitor alarmed in; the expert acts in it),
    ``expert`` or ``end`` (the final state)."""
    alarm: int | None = None
    reason: str | None = None
    solved: bool = False
    policy_alone_solved: bool | None = None

    @property
    def steps(self) -> int:
        return len(self.actors) - 1

    @property
    def policy_steps(self) -> int:
        return self.steps if self.alarm is None else self.alarm

    def outcome(self) -> Caption:
        """The closing caption: lines of text and a colour."""
        n = self.steps
        if n == 0 and self.solved:
            return ["already solved in its first state"], SOLVED_RGB
        if self.alarm is None:
            if self.solved:
                return [f"SOLVED by the policy at step {n}"], SOLVED_RGB
            return [
                f"FAILED: out of time at step {n}",
                "and the monitor never alarmed (a missed failure)",
            ], FAILED_RGB
        k = n - self.alarm
        if self.policy_alone_solved is None:
            after = ""
        elif self.policy_alone_solved:
            after = "the policy alone would also have solved it (a false alarm)"
        else:
            after = "the policy alone would have failed (a caught failure)"
        if self.solved:
            return [f"SOLVED by the expert in {k} steps after the alarm", after], SOLVED_RGB
        return [f"FAILED: the expert ran out of its {k} steps", after], FAILED_RGB


def run_episode(env: Any, monitor: Monitor, expert: Any, inst_seed: int, clock: Clock) -> Episode:
    """Run one monitored episode with an expert takeover at the first alarm, rendering it."""
    task = env.task
    ep = Episode(inst_seed)

    def show(actor: str, score: float) -> None:
        with clock("render"):
            ep.frames.append(env.render())
        ep.actors.append(actor)
        ep.scores.append(score)

    env.reset(options={"instance": sample_instance(task.name, inst_seed)})
    monitor.reset()
    s = env.flat_state()
    snap = None
    solved = env.is_success()
    while not solved:
        with clock("simulate"):
            action, u, alarm = monitor.step(s)
        if alarm:
            ep.alarm = env.steps
            reasons = monitor.trace.reasons
            ep.reason = reasons[-1][1] if reasons else None
            snap = env.snapshot()
            show("alarm", u)
            break
        show("policy", u)
        with clock("simulate"):
            s, solved, out_of_time = env.advance(action)
        if out_of_time:
            break
    if ep.alarm is not None:
        est = monitor.estimator
        budget = task.max_steps  # counted from the takeover, as aril.data.demos.demonstrate does
        for k in range(budget):
            with clock("simulate"):
                a = np.asarray(expert(s), dtype=np.float64)
                s, solved, _ = env.advance(a)
            if solved or k == budget - 1:
                break
            with clock("simulate"):
                u = _score(est, s)
            show("expert", u)
    show("end", math.nan)
    ep.solved = bool(solved)
    if snap is not None:
        with clock("simulate"):
            ep.policy_alone_solved = _policy_alone(env, monitor.bundle, snap)
    return ep


def _score(est: Any, state: np.ndarray) -> float:
    """The estimator's score of one expert state, for the trace only (NaN if it fails)."""
    if est is None:
        return math.nan
    try:
        return float(est.score(state[None])[0])
    except Exception:  # the drawing must not stop for a score nobody acts on
        return math.nan


def _policy_alone(env: Any, bundle: ModelBundle, snap: Any) -> bool:
    """Whether the policy, run on from ``snap`` without the expert, solves the episode."""
    env.restore(snap)
    s = env.flat_state()
    while True:
        try:
            s, solved, out_of_time = env.advance(bundle.act(s[None])[0])
        except ValueError:  # a non-finite state or action: the policy cannot go on
            return False
        if solved or out_of_time:
            return bool(solved)


@dataclass
class CaughtFailure:
    """A test episode the policy failed alone and the monitor alarmed in."""

    instance_seed: int
    """Its instance seed."""
    index: int
    """Its position in the test set at the search's seed."""
    alarm: int
    """Step of the first alarm."""
    reason: str
    """The monitor's reason for it."""
    scores: list[float]
    """The monitor's score at each step ``0 .. steps - 1``, and NaN for the final state."""
    snapshots: list[Any]
    """A snapshot of every state ``0 .. steps`` (to render any of them afterwards)."""

    @property
    def steps(self) -> int:
        """Steps the policy ran (the episode's length: it ran out of time)."""
        return len(self.snapshots) - 1


def find_caught_failure(
    env: Any,
    monitor: Monitor,
    seed: int = 0,
    search: int = 100,
    min_alarm_step: int = 1,
) -> tuple[CaughtFailure | None, int]:
    """The first caught failure among the first ``search`` test instances at ``seed``.

    A caught failure: the policy, run alone to the end of the episode (alarms do not stop
    it), does not solve the task, and the monitor alarmed at a step ``>= min_alarm_step``
    (default 1: an alarm on the first state shows no failure developing).

    Returns:
        ``(the failure or None, episodes tried)``.
    """
    bundle = monitor.bundle
    for i, inst_seed in enumerate(instance_seeds(seed, search, TEST_STREAM)):
        env.reset(options={"instance": sample_instance(bundle.task, inst_seed)})
        monitor.reset()
        s = env.flat_state()
        snaps = [env.snapshot()]
        solved = env.is_success()
        while not solved:
            a, _, _ = monitor.step(s)
            s, solved, out_of_time = env.advance(a)
            snaps.append(env.snapshot())
            if out_of_time:
                break
        tr = monitor.trace
        first = tr.first_alarm
        if not solved and first is not None and first >= min_alarm_step:
            reason = next((r for st, r in tr.reasons if st == first), "alarm")
            return CaughtFailure(
                inst_seed, i, first, reason, [*tr.uncertainty, math.nan], snaps
            ), i + 1
    return None, search
