"""Test-set evaluation: success rate and per-episode uncertainty traces.

:func:`evaluate_policy` runs the bundle's policy on held-out test instances, several envs
in lockstep with one batched policy (and estimator) call per control step. An alarm does
*not* stop an episode here: failure prediction needs the true outcome of every episode, so
each episode runs until it is solved or out of time, and its trace records when the monitor
would have stopped it.

Reproducibility: for a fixed ``n_envs`` an evaluation is bitwise repeatable. Changing
``n_envs`` changes the batch shapes of the float32 matrix products, whose last bits then round
differently; contact physics can amplify that into different episodes, so compare results at
one ``n_envs``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from tqdm.auto import tqdm

from aril.data.demos import instance_seeds
from aril.envs import make_env, sample_instance
from aril.gate.monitor import EpisodeTrace, Monitor
from aril.gate.uncertainty import (
    Calibration,
    Estimator,
    Threshold,
    build_gate,
    make_estimator,
    train_score_stats,
)
from aril.settings import Gate
from aril.tasks import get_task

if TYPE_CHECKING:
    from aril.learn.bundle import ModelBundle

TEST_STREAM = "test"
"""Instance-seed stream of test instances (odd seeds: never a training instance)."""


@dataclass
class EvalResult:
    """Outcome of :func:`evaluate_policy`, one entry per episode in instance order."""

    task: str
    """Task name."""
    seed: int
    """Test-set seed (0: the fixed held-out set, :func:`aril.data.demos.held_out_seeds`)."""
    instance_seeds: list[int]
    """Instance seed of each episode."""
    success: np.ndarray
    """Whether each episode was solved, ``(M,)`` bool."""
    steps: np.ndarray
    """Control steps of each episode, ``(M,)`` int."""
    estimator: str | None
    """Key of the estimator that scored the states, if any."""
    threshold: Threshold | None
    """The alarm threshold, if any."""
    traces: list[EpisodeTrace] | None
    """Per-episode monitor traces (``None`` without an estimator)."""
    train_mean: float | None
    """The estimator's mean score on the bundle's training states (a scale for the traces)."""
    seconds: float
    """Wall time of the evaluation."""
    physics_steps: int = 0
    """Control steps simulated, including each instance's gripper-randomising actions."""
    states: list[np.ndarray] | None = None
    """With ``keep_states``: the states the policy acted in, ``(steps_e, state_dim)`` per
    episode (to score them later with other estimators, paired on the same episodes)."""
    actions: list[np.ndarray] | None = None
    """With ``keep_actions``: the actions the policy took, ``(steps_e, 4)`` per episode (to
    replay an episode exactly: physics is deterministic given the instance and actions)."""
    stream: str = TEST_STREAM
    """The instance stream the episodes came from."""

    @property
    def episodes(self) -> int:
        """Number of episodes."""
        return int(self.success.shape[0])

    @property
    def success_rate(self) -> float:
        """Fraction of episodes solved."""
        return float(self.success.mean())

    def to_dict(self, traces: bool = True) -> dict[str, Any]:
        """JSON-ready summary; with ``traces`` also every step's uncertainty and alarm."""
        out: dict[str, Any] = {
            "task": self.task,
            "episodes": self.episodes,
            "seed": self.seed,
            "success_rate": self.success_rate,
            "success": [bool(x) for x in self.success],
            "steps": [int(x) for x in self.steps],
            "instance_seeds": list(self.instance_seeds),
            "estimator": self.estimator,
            "threshold": None if self.threshold is None else self.threshold.to_dict(),
            "seconds": self.seconds,
            "physics_steps": self.physics_steps,
        }
        if self.traces is not None:
            peaks = [t.peak for t in self.traces]
            means = [
                float(np.nanmean(t.uncertainty)) if t.steps else float("nan") for t in self.traces
            ]
            u: dict[str, Any] = {
                "train_mean": self.train_mean,
                "peak": peaks,
                "mean": means,
                "first_alarm": [t.first_alarm for t in self.traces],
                "alarmed": [t.first_alarm is not None for t in self.traces],
            }
            ok = self.success
            for name, sel in (("success", ok), ("failure", ~ok)):
                p = np.asarray(peaks)[sel]
                u[f"mean_peak_{name}"] = float(p.mean()) if p.size else None
            if traces:
                u["traces"] = [t.to_dict() for t in self.traces]
            out["uncertainty"] = u
        return out


def evaluate_policy(
    bundle: ModelBundle,
    task: str,
    episodes: int,
    seed: int = 0,
    estimator: Estimator | str | None = None,
    threshold: Threshold | None = None,
    n_envs: int = 8,
    gate: Gate | None = None,
    calibration: Calibration | None = None,
    progress: bool = False,
    keep_states: bool = False,
    keep_actions: bool = False,
    stream: str = TEST_STREAM,
) -> EvalResult:
    """Run the bundle's policy on ``episodes`` test instances (or another stream's).

    Args:
        bundle: the trained model (must be for ``task``).
        task: task name.
        episodes: number of test instances M.
        seed: test-set seed: 0 is the fixed held-out set (``held_out_seeds(M)``); another
            value draws a different set from the same test stream (odd instance seeds, never
            a training instance), e.g. for repeated measurements.
        estimator: an estimator (or a registry name) to score every visited state.
        threshold: alarm threshold for the traces (needs ``estimator``).
        gate: instead of ``estimator`` and ``threshold``, a gate to build them from.
        calibration: held-out expert states for a calibrated ``gate`` rule.
        n_envs: envs stepped in lockstep.
        progress: show a progress bar on stderr.
        keep_states: keep every visited state in :attr:`EvalResult.states`.
        keep_actions: keep every action taken in :attr:`EvalResult.actions`.
        stream: the instance stream (:data:`aril.data.demos.STREAMS`) to draw the instances from:
            the test set by default; ``"validation"`` for design choices
            (:mod:`aril.experiments.validation`), which must never be made on the test set; the
            failure-prediction protocol runs the policy on its own calibration stream.

    Raises:
        ValueError: bundle for another task, non-positive ``episodes`` or ``n_envs``,
            negative ``seed``, a threshold without an estimator, or an unknown stream.
    """
    get_task(task)
    if bundle.task != task:
        raise ValueError(f"the model bundle is for task {bundle.task!r}, not {task!r}")
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    if not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if n_envs < 1:
        raise ValueError(f"n_envs must be >= 1, got {n_envs}")
    if gate is not None:
        if estimator is not None or threshold is not None:
            raise ValueError("give a gate, or an estimator and a threshold, not both")
        estimator, threshold = build_gate(gate, bundle, calibration)
    if isinstance(estimator, str):
        estimator = make_estimator(estimator, bundle)
    if threshold is not None and estimator is None:
        raise ValueError("a threshold needs an estimator")
    t0 = time.perf_counter()
    seeds = instance_seeds(seed, episodes, stream)
    n = min(n_envs, episodes)
    envs = _borrow_envs(task, n)
    monitor = Monitor.from_parts(bundle, estimator, threshold)
    monitor.reset(batch_size=n)
    success = np.zeros(episodes, dtype=bool)
    steps = np.zeros(episodes, dtype=np.int64)
    traces: list[EpisodeTrace | None] = [None] * episodes
    kept: list[np.ndarray | None] = [None] * episodes
    kept_actions: list[np.ndarray | None] = [None] * episodes
    slot_states: list[list[np.ndarray]] = [[] for _ in range(n)]
    slot_actions: list[list[np.ndarray]] = [[] for _ in range(n)]
    slot_episode = [-1] * n
    current: list[np.ndarray] = [np.empty(0)] * n  # each slot's current flat state
    next_episode = 0
    physics_steps = 0

    def start(slot: int) -> bool:
        nonlocal next_episode, physics_steps
        if next_episode >= episodes:
            slot_episode[slot] = -1
            return False
        e = next_episode
        next_episode += 1
        inst = sample_instance(task, seeds[e])
        envs[slot].reset(options={"instance": inst})
        current[slot] = envs[slot].flat_state()
        physics_steps += inst.pre_steps
        slot_episode[slot] = e
        slot_states[slot] = []
        slot_actions[slot] = []
        return True

    active = [k for k in range(n) if start(k)]
    bar = None
    if progress:
        bar = tqdm(total=episodes, desc=f"evaluate {task}", unit="ep", dynamic_ncols=True)
    try:
        while active:
            states = np.stack([current[k] for k in active])
            actions, _, _ = monitor.step_batch(states, rows=active)
            physics_steps += len(active)
            still = []
            for j, k in enumerate(active):
                if keep_states:
                    slot_states[k].append(current[k])
                if keep_actions:
                    slot_actions[k].append(np.array(actions[j], dtype=np.float64))
                # The lean step: the flat state it returns is the next step's input.
                current[k], solved, out_of_time = envs[k].advance(actions[j])
                if solved or out_of_time:
                    e = slot_episode[k]
                    success[e] = solved
                    steps[e] = envs[k].steps
                    traces[e] = monitor.restart(k)
                    if keep_states:
                        kept[e] = np.array(slot_states[k])
                    if keep_actions:
                        kept_actions[e] = np.array(slot_actions[k])
                    if bar is not None:
                        bar.update(1)
                    if start(k):
                        still.append(k)
                else:
                    still.append(k)
            active = still
    finally:
        if bar is not None:
            bar.close()
        _return_envs(task, envs)
    return EvalResult(
        task=task,
        seed=seed,
        instance_seeds=seeds,
        success=success,
        steps=steps,
        estimator=None if estimator is None else estimator.key,
        threshold=threshold,
        traces=None if estimator is None else [t for t in traces if t is not None],
        train_mean=None if estimator is None else train_score_stats(bundle, estimator)["mean"],
        seconds=time.perf_counter() - t0,
        physics_steps=physics_steps,
        states=[x for x in kept if x is not None] if keep_states else None,
        actions=[x for x in kept_actions if x is not None] if keep_actions else None,
        stream=stream,
    )


_ENV_POOL: dict[str, list] = {}
"""Idle evaluation envs per task, kept for the next evaluation in this process.

Building a Fetch env costs ~30 ms, a few percent of a 300-episode evaluation, and an
evaluation of the loops runs after every experiment. Reuse changes nothing: every episode
starts with ``reset(options={"instance": ...})``, which resets all of MuJoCo's data
(``mj_resetData``) before setting the instance."""


def _borrow_envs(task: str, n: int) -> list:
    pool = _ENV_POOL.setdefault(task, [])
    got = [pool.pop() for _ in range(min(n, len(pool)))]
    return got + [make_env(task) for _ in range(n - len(got))]


def _return_envs(task: str, envs: list) -> None:
    _ENV_POOL.setdefault(task, []).extend(envs)


__all__ = ["TEST_STREAM", "EvalResult", "evaluate_policy"]
