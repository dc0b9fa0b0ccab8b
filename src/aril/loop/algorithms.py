"""The learning loops: passive, autonomous active (Algorithm 1) and manual active learning.

Every loop spends exactly the same demonstration budget N and returns the final dataset, the
networks trained on all of it, and what the expert really paid (:class:`LoopStats`).

The paired design: for one seed, every loop draws its passive demonstrations from the same
instance stream, so the first N(1 - gamma) passive demonstrations of AL are the first ones of
PL; every loop trains with the same network seed; and every loop is evaluated on the same
fixed held-out test set (:func:`aril.data.demos.held_out_seeds`), disjoint from all training
instances.
"""

from __future__ import annotations

import math
import time
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from aril.data.demos import DemoDataset, Trajectory, demonstrate, instance_seeds
from aril.data.holdout import baseline_rows
from aril.envs import make_env, sample_instance
from aril.gate.fitting import fit
from aril.gate.monitor import Monitor
from aril.gate.uncertainty import (
    CALIBRATED_RULES,
    Calibration,
    Estimator,
    NoveltyOrScore,
    OutcomeLog,
    Threshold,
    build_gate,
    fit_outcomes,
    gate_training,
    is_alarm,
    is_temporal,
    make_estimator,
    signals_of,
)
from aril.learn.bundle import ModelBundle
from aril.learn.config import TrainConfig
from aril.settings import ALSetting, Gate, dae_gate
from aril.tasks import get_task, make_expert

PASSIVE_STREAM = "passive"
"""Instance stream of full passive demonstrations (shared by PL and AL for one seed)."""

ACTIVE_STREAM = "active"
"""Instance stream of the instances the agent attempts in autonomous AL."""

MANUAL_STREAM = "manual"
"""Instance stream of the instances the simulated expert proposes in manual AL."""

ATTEMPTS_PER_DEMO = 10
"""Autonomous AL: attempts allowed per demonstration a round still needs before the round's
cap is hit (then the most uncertain instance attempted is demonstrated in full)."""

PROPOSALS_PER_DEMO = 20
"""Manual AL: proposals allowed per demonstration before the most uncertain one is taken."""


@dataclass
class LoopStats:
    """What a loop cost and what happened in it."""

    demos: int = 0
    """Demonstrations in the final dataset (the budget N)."""
    passive_demos: int = 0
    """Full demonstrations on freshly sampled instances."""
    active_demos: int = 0
    """Demonstrations gathered actively (takeovers, or accepted proposals in manual AL)."""
    expert_steps: int = 0
    """Every step the expert executed, including failed demonstrations."""
    labelled_steps: int = 0
    """Expert steps in the final dataset."""
    instances_tried: int = 0
    """Instances the agent attempted (autonomous AL) or scored (manual AL), plus passive."""
    no_alarm_solved: int = 0
    """Autonomous AL: attempts the agent solved without an alarm (no demonstration)."""
    no_alarm_failed: int = 0
    """Autonomous AL: attempts the agent failed without ever raising an alarm."""
    cap_hits: int = 0
    """Rounds (autonomous AL) or demonstrations (manual AL) where the attempt cap was hit."""
    fallback_demos: int = 0
    """Demonstrations taken because the cap was hit: the most uncertain instance tried."""
    failed_expert_demos: int = 0
    """Expert demonstrations that failed and were discarded."""
    rejected: int = 0
    """Manual AL: proposals rejected as familiar."""
    takeover_steps: list[int] = field(default_factory=list)
    """Autonomous AL: the episode step of each takeover (0 = alarm on the first state)."""
    attempts: list[tuple[int, str]] = field(default_factory=list)
    """Autonomous AL: every attempt, in order, as ``(steps, outcome)``: ``"alarm"`` (taken
    over on the state after ``steps`` steps, whether or not the expert's demonstration
    then succeeded), ``"solved"`` or ``"failed"`` (ended after ``steps`` steps with no
    alarm). Cap fallbacks are not attempts. What a hazard-matched control is drawn from
    (:func:`aril.gate.estimators.empirical_hazard`)."""
    thresholds: list[float] = field(default_factory=list)
    """The alarm threshold after each (re)training."""
    outcome_fits: list[dict[str, Any]] = field(default_factory=list)
    """An outcome signal's gate (:mod:`aril.gate.outcome`): its classifiers' rows, positives
    and losses, and the log they learnt from, at each retrain."""
    signal_alarms: int = 0
    """A ``novelty_or`` gate: alarms where the outcome signal passed its threshold (the
    others were novelty's alone)."""
    retrains: int = 0
    """Trainings of the networks (the initial one included)."""
    warm_retrains: int = 0
    """Of those, trainings that started from the previous round's networks
    (``TrainConfig.warm_start_fraction``)."""
    train_s: float = 0.0
    """Seconds spent training."""
    physics_steps: int = 0
    """Control steps simulated (each is 20 MuJoCo substeps), all envs of the loop."""
    seconds: float = 0.0
    """Wall time of the loop."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return dict(self.__dict__)


@dataclass
class LoopResult:
    """The outcome of a learning loop."""

    dataset: DemoDataset
    """All demonstrations gathered (exactly the budget)."""
    bundle: ModelBundle
    """Networks trained on the whole dataset."""
    stats: LoopStats
    """Costs and counts."""


class _Learner:
    """Dataset, networks, estimator and threshold, retrained together."""

    def __init__(
        self,
        task: str,
        config: TrainConfig,
        gate: Gate,
        stats: LoopStats,
        with_dynamics: bool,
        grace_steps: int = 0,
    ) -> None:
        self.task = task
        self.with_dynamics = with_dynamics
        self.config = config
        self.gate = gate
        self.stats = stats
        self.dataset = DemoDataset(task, [], {})
        self.bundle: ModelBundle | None = None
        self.estimator: Estimator | None = None
        self.threshold: Threshold | None = None
        self.grace_steps = grace_steps
        """Autonomous AL: alarms before this step of an attempt are ignored."""
        self.rollouts: list[tuple[np.ndarray, str]] | None = (
            [] if gate.rule in CALIBRATED_RULES else None
        )
        """A calibrated rule's data from the round since the last retrain: each attempt's
        visited states (up to its alarm) and its outcome; ``None`` when the rule needs none."""
        self.signals = signals_of(gate.estimator, dict(gate.params))
        """The outcome signals the gate learns (:mod:`aril.gate.outcome`); none for most."""
        self.outcomes: OutcomeLog | None = OutcomeLog() if self.signals else None
        """What the outcome signals learn from, beyond the dataset, over the whole loop;
        ``None`` when the gate has none."""

    def add(self, traj: Trajectory) -> None:
        self.dataset.add(traj)
        self.stats.demos += 1
        self.stats.labelled_steps += len(traj)
        if traj.source == "passive":
            self.stats.passive_demos += 1
        else:
            self.stats.active_demos += 1

    def retrain(self, final: bool = False) -> None:
        """Train on the whole dataset so far. Between the first and the ``final`` training,
        the previous round's networks are the starting point when the config warm-starts
        (``TrainConfig.warm_start_fraction > 0``); the first and the final one are cold
        (the final one unless ``TrainConfig.warm_start_final``)."""
        t = time.perf_counter()
        init = None if final and not self.config.warm_start_final else self.bundle
        self.bundle = fit(self.dataset, self.config, with_dynamics=self.with_dynamics, init=init)
        # Recomputed from the new train-set scores after every retrain (Algorithm 1); a
        # calibrated rule from data the new networks did not train on.
        cal = self.calibration()
        models: dict[str, Any] = {}
        if self.outcomes is not None:
            trained = fit_outcomes(self.bundle, self.outcomes, self.signals)
            self.stats.outcome_fits.append(trained.info)
            models["outcome"] = trained
        if self.rollouts is not None and cal is None:
            # A success rule before the policy solved anything: nothing is familiar yet.
            self.estimator = make_estimator(
                self.gate.estimator, self.bundle, **self.gate.params, **models
            )
            self.threshold = Threshold(-math.inf, self.gate.rule, self.estimator.key)
        else:
            self.estimator, self.threshold = build_gate(self.gate, self.bundle, cal, models)
        if self.rollouts is not None:
            self.rollouts = []
        self.stats.train_s += time.perf_counter() - t
        self.stats.retrains += 1
        self.stats.warm_retrains += "warm_start" in self.bundle.info
        self.stats.thresholds.append(self.threshold.value)

    def calibration(self) -> Calibration | None:
        """The calibration of a calibrated rule (:data:`aril.gate.uncertainty.CALIBRATED_RULES`)
        at a retrain, from states the networks did not train on:

        - ``attempt_rate``: the attempts of the round just ended (``policy_attempts``);
        - ``success_max`` / ``success_band``: the ones of them the policy solved; ``None``
          when it solved none (then every state alarms, as before any training);
        - otherwise, and before the first round: the training states held out from the
          scoring networks (``baseline_holdout``, :func:`aril.data.holdout.baseline_rows`; the
          loop asks for it, :func:`aril.gate.uncertainty.gate_training`), per demonstration.
        """
        if self.rollouts is None:
            return None
        if self.gate.rule == "attempt_rate" and self.rollouts:
            return Calibration.from_episodes([s for s, _ in self.rollouts], "policy_attempts")
        if self.gate.rule.startswith("success_"):
            wins = [s for s, o in self.rollouts if o == "solved"]
            return Calibration.from_episodes(wins) if wins else None
        assert self.bundle is not None
        held = baseline_rows(int(self.bundle.train_states.shape[0]), self.bundle.config)[1]
        if held.size == 0:
            raise ValueError(
                f"threshold rule {self.gate.rule!r} in a learning loop needs training states "
                "held out from the networks; train with baseline_holdout > 0"
            )
        episodes = self.dataset.successful().arrays()["traj_index"]
        return Calibration(self.bundle.train_states[held], np.asarray(episodes)[held])

    def monitor(self) -> Monitor | None:
        """The runtime monitor, or ``None`` before any training (then every state is
        unfamiliar: the agent knows nothing yet)."""
        if self.bundle is None:
            return None
        return Monitor.from_parts(self.bundle, self.estimator, self.threshold)

    def score(self, state: np.ndarray) -> float:
        if self.estimator is None:
            return float("inf")
        return float(self.estimator.score(state.reshape(1, -1))[0])


def _check_budget(n_demos: int, gamma: float, mu: int) -> tuple[int, int]:
    if not isinstance(n_demos, int | np.integer) or n_demos < 1:
        raise ValueError(f"demonstration budget N must be a positive integer, got {n_demos!r}")
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {gamma!r}")
    if not isinstance(mu, int | np.integer) or mu < 1:
        raise ValueError(f"mu (demos between retrains) must be >= 1, got {mu!r}")
    n_active = round(gamma * n_demos)
    return n_demos - n_active, n_active


class _Expert:
    """The expert, its env and its bookkeeping: demonstrations that fail are discarded."""

    def __init__(self, task: str, stats: LoopStats) -> None:
        self.env = make_env(task)
        self.policy = make_expert(task)
        self.stats = stats
        self.task = task
        self.log: OutcomeLog | None = None
        """Where failed demonstrations go for an outcome signal to learn from (or nowhere)."""

    def reset(self, seed: int) -> np.ndarray:
        self.env.reset(options={"instance": sample_instance(self.task, seed)})
        return self.env.flat_state()

    def demonstrate(self, source: str) -> Trajectory | None:
        """The expert finishes the task from the env's current state; ``None`` if it fails."""
        traj = demonstrate(self.env, self.policy, source=source)
        if traj is None:  # already solved: nothing to show
            return None
        self.stats.expert_steps += len(traj)
        if not traj.success:
            self.stats.failed_expert_demos += 1
            if self.log is not None:
                self.log.add_failed_expert(traj)
            return None
        return traj

    def close(self) -> None:
        self.stats.physics_steps += self.env.physics_steps
        self.env.close()


def _passive_demos(expert: _Expert, learner: _Learner, n: int, seeds: Iterator[int]) -> None:
    got = 0
    while got < n:
        expert.reset(next(seeds))
        learner.stats.instances_tried += 1
        traj = expert.demonstrate("passive")
        if traj is not None:
            learner.add(traj)
            got += 1


def _seed_stream(seed: int, stream: str, chunk: int = 4096) -> Iterator[int]:
    """An endless stream of instance seeds (deterministic for ``(seed, stream)``)."""
    n = chunk
    start = 0
    while True:
        seeds = instance_seeds(seed, n, stream)
        yield from seeds[start:]
        start, n = n, 2 * n


def passive_learning(
    task: str,
    n_demos: int,
    seed: int,
    config: TrainConfig | None = None,
    with_dynamics: bool = True,
) -> LoopResult:
    """PL: N full expert demonstrations on fresh instances, then train on them.

    Args:
        task: task name.
        n_demos: the budget N.
        seed: experiment seed (instances and network initialisation).
        config: training config; default :meth:`TrainConfig.for_task` with ``seed``.
        with_dynamics: also train the dynamics model (see :func:`aril.gate.fitting.fit`); ``False``
            when only the policy will be evaluated.
    """
    t0 = time.perf_counter()
    get_task(task)
    _check_budget(n_demos, 0.0, 1)
    config = config or TrainConfig.for_task(task, seed=seed)
    stats = LoopStats()
    # PL needs no gate; it still records the DAE's k=1 threshold (its train-set mean), so
    # that every loop's record has the same fields.
    learner = _Learner(task, config, dae_gate(1.0), stats, with_dynamics)
    expert = _Expert(task, stats)
    try:
        _passive_demos(expert, learner, n_demos, _seed_stream(seed, PASSIVE_STREAM))
    finally:
        expert.close()
    learner.retrain()
    stats.seconds = time.perf_counter() - t0
    return LoopResult(learner.dataset, learner.bundle, stats)  # type: ignore[arg-type]


def _attempt(
    env,
    monitor: Monitor | None,
    seed: int,
    task: str,
    grace_steps: int = 0,
    keep: list[np.ndarray] | None = None,
    keep_actions: list[np.ndarray] | None = None,
) -> tuple[str, float]:
    """Run the current policy under the monitor on one instance.

    An alarm on a finite score before step ``grace_steps`` is ignored (the score still
    counts towards the peak); a fail-safe alarm (a non-finite state or score) never is.
    Every state the monitor checks is appended to ``keep`` when given, and every action
    taken to ``keep_actions``.

    Returns:
        ``("alarm", peak)`` with the env left at the alarming state, ``("solved", peak)`` or
        ``("failed", peak)``.
    """
    env.reset(options={"instance": sample_instance(task, seed)})
    if monitor is None:
        return "alarm", float("inf")
    monitor.reset()
    state = env.flat_state()
    peak = -np.inf
    step = 0
    while True:
        if keep is not None:
            keep.append(state.copy())
        action, u, alarm = monitor.step(state)
        if np.isfinite(u):
            peak = max(peak, u)
        if alarm and (step >= grace_steps or not np.isfinite(u)):
            return "alarm", peak if np.isfinite(u) else float("inf")
        if keep_actions is not None:
            keep_actions.append(np.array(action, dtype=np.float64))
        state, solved, out_of_time = env.advance(action)
        step += 1
        if solved:
            return "solved", peak
        if out_of_time:
            return "failed", peak


def active_learning(
    task: str,
    setting: ALSetting,
    seed: int,
    config: TrainConfig | None = None,
    with_dynamics: bool | None = None,
) -> LoopResult:
    """Autonomous AL, Algorithm 1 of the paper.

    1. N(1 - gamma) passive demonstrations; train policy, dynamics and DAE.
    2. Rounds until gamma N active demonstrations are gathered. In a round, the agent
       attempts fresh instances under the :class:`~aril.gate.monitor.Monitor` of the setting's
       gate. When it alarms, the agent stops, and the expert demonstrates from that exact
       simulator state to the end of the task (``source="active"``, with the takeover
       step). An instance the agent finishes with no alarm yields no demonstration. After mu
       demonstrations, all three networks are retrained and the threshold recomputed.

    A round may attempt at most ``setting.attempt_cap`` (default :data:`ATTEMPTS_PER_DEMO`)
    instances per demonstration it still needs; when that cap is hit, the most uncertain
    instance it attempted is demonstrated in full, so that the budget is always spent
    exactly. A failed expert demonstration is discarded, counted, and replaced by the next
    attempt. Alarms before ``setting.grace_steps`` are ignored (an ablation knob; 0 is the
    paper's algorithm).

    Args:
        task: task name.
        setting: N, gamma, mu, the gate, the attempt cap and the grace steps.
        seed: experiment seed.
        config: training config; default :meth:`TrainConfig.for_task` with ``seed``.
        with_dynamics: train the dynamics model at every retrain; default: only if the
            gate's estimator imagines rollouts. Otherwise it plays no part in the loop, and
            every network has its own seed stream, so leaving it out changes nothing else
            (the final bundle then has no dynamics model).
    """
    return _active_loop(
        task,
        setting,
        seed,
        config,
        ACTIVE_STREAM,
        _active_round,
        setting.attempt_cap or ATTEMPTS_PER_DEMO,
        with_dynamics,
    )


def _active_loop(
    task: str,
    setting: ALSetting,
    seed: int,
    config: TrainConfig | None,
    stream: str,
    round_fn: Callable[[_Expert, _Learner, int, int, Iterator[int]], None],
    cap_per_demo: int,
    with_dynamics: bool | None,
) -> LoopResult:
    """What autonomous and manual AL share: N(1 - gamma) passive demonstrations and a
    training, then rounds of up to mu active demonstrations (``round_fn``), each followed
    by a retrain and a new threshold, until gamma N active demonstrations are in."""
    t0 = time.perf_counter()
    get_task(task)
    n_passive, n_active = _check_budget(setting.n_demos, setting.gamma, setting.mu)
    config = config or TrainConfig.for_task(task, seed=seed)
    needs_dynamics, extra_training = gate_training(setting.gate)
    if extra_training:
        config = config.replace(**extra_training)
    if with_dynamics is None:
        with_dynamics = needs_dynamics
    stats = LoopStats()
    learner = _Learner(task, config, setting.gate, stats, with_dynamics, setting.grace_steps)
    expert = _Expert(task, stats)
    expert.log = learner.outcomes
    try:
        _passive_demos(expert, learner, n_passive, _seed_stream(seed, PASSIVE_STREAM))
        if n_passive:
            learner.retrain()
        seeds = _seed_stream(seed, stream)
        while stats.active_demos < n_active:
            need = min(setting.mu, n_active - stats.active_demos)
            round_fn(expert, learner, need, cap_per_demo, seeds)
            # The training on the whole budget is the loop's result: always cold, as PL's.
            learner.retrain(final=stats.active_demos >= n_active)
    finally:
        expert.close()
    stats.seconds = time.perf_counter() - t0
    return LoopResult(learner.dataset, learner.bundle, stats)  # type: ignore[arg-type]


def _active_round(
    expert: _Expert, learner: _Learner, need: int, attempts_per_demo: int, seeds: Iterator[int]
) -> None:
    stats = learner.stats
    monitor = learner.monitor()
    cap = attempts_per_demo * need
    got = 0
    attempts = 0
    tried: list[tuple[float, int]] = []  # (peak uncertainty, instance seed)
    while got < need:
        if attempts >= cap:
            stats.cap_hits += 1
            # Spend the rest of the round on the instances the agent was least sure of.
            for _, s in _fallback_order(tried, learner):
                if got >= need:
                    break
                expert.reset(s)
                traj = expert.demonstrate("active")
                if traj is not None:
                    learner.add(traj)
                    stats.takeover_steps.append(0)
                    stats.fallback_demos += 1
                    got += 1
            if got < need:  # every fallback failed (or was pre-solved): try fresh ones
                cap += need - got
                tried.clear()
                continue
            break
        s = next(seeds)
        attempts += 1
        stats.instances_tried += 1
        logging = learner.outcomes is not None
        visited: list[np.ndarray] | None = [] if learner.rollouts is not None or logging else None
        acted: list[np.ndarray] | None = [] if logging else None
        outcome, peak = _attempt(
            expert.env, monitor, s, learner.task, learner.grace_steps, visited, acted
        )
        stats.attempts.append((int(expert.env.steps), outcome))
        if visited and learner.rollouts is not None:
            learner.rollouts.append((np.asarray(visited), outcome))
        if learner.outcomes is not None and outcome != "alarm" and acted:
            learner.outcomes.add_attempt(
                np.asarray(visited), np.asarray(acted), outcome == "solved"
            )
        if outcome == "solved":
            stats.no_alarm_solved += 1
            tried.append((peak, s))
            continue
        if outcome == "failed":
            stats.no_alarm_failed += 1
            tried.append((peak, s))
            continue
        step = expert.env.steps
        if isinstance(learner.estimator, NoveltyOrScore):
            parts = learner.estimator.part_scores(expert.env.flat_state().reshape(1, -1))
            stats.signal_alarms += bool(parts[0, 1] > 1.0)
        traj = expert.demonstrate("active")
        if traj is not None:
            learner.add(traj)
            stats.takeover_steps.append(step)
            got += 1


def _fallback_order(tried: list[tuple[float, int]], learner: _Learner) -> list[tuple[float, int]]:
    """The order in which a capped round demonstrates the instances it tried: the most
    uncertain first; for an estimator with no uncertainty (a step index: the fixed-step and
    random controls), at random, so that a control's fallbacks are not ranked by how long
    its attempts ran. The shuffle is seeded by the config's seed and the retrain count."""
    if not is_temporal(learner.estimator):
        return sorted(tried, reverse=True)
    rng = np.random.default_rng(
        [int(learner.config.seed), zlib.crc32(b"fallbacks"), learner.stats.retrains]
    )
    return [tried[i] for i in rng.permutation(len(tried))]


def manual_active_learning(
    task: str,
    setting: ALSetting,
    seed: int,
    config: TrainConfig | None = None,
    with_dynamics: bool | None = None,
) -> LoopResult:
    """Manual AL: the expert proposes instances, the agent accepts the unfamiliar ones.

    After N(1 - gamma) passive demonstrations, a simulated expert proposes fresh instances.
    The agent scores each proposal's initial state with the setting's gate (a rollout gate
    scores its imagined rollout) and accepts it only if the gate alarms; rejected proposals
    are counted. An accepted instance gets a full expert demonstration
    (``source="manual"``). Networks are retrained after every mu demonstrations. After
    ``setting.attempt_cap`` (default :data:`PROPOSALS_PER_DEMO`) rejections in a row, the
    most uncertain of those proposals is accepted.

    Args:
        task: task name.
        setting: N, gamma, mu, the gate and the proposal cap.
        seed: experiment seed.
        config: training config; default :meth:`TrainConfig.for_task` with ``seed``.
        with_dynamics: as for :func:`active_learning`.
    """
    return _active_loop(
        task,
        setting,
        seed,
        config,
        MANUAL_STREAM,
        _manual_round,
        setting.attempt_cap or PROPOSALS_PER_DEMO,
        with_dynamics,
    )


def _manual_round(
    expert: _Expert, learner: _Learner, need: int, proposals_per_demo: int, seeds: Iterator[int]
) -> None:
    stats = learner.stats
    got = 0
    while got < need:
        best: tuple[float, int] | None = None
        accepted = None
        for _ in range(proposals_per_demo):
            s = next(seeds)
            u = learner.score(expert.reset(s))
            stats.instances_tried += 1
            # Accept where the gate would alarm: an unfamiliar proposal.
            if learner.threshold is None or is_alarm(u, learner.threshold.value):
                accepted = s
                break
            stats.rejected += 1
            if best is None or u > best[0]:
                best = (u, s)
        if accepted is None:
            stats.cap_hits += 1
            stats.fallback_demos += 1
            expert.reset(best[1])  # type: ignore[index]
        traj = expert.demonstrate("manual")
        if traj is not None:
            learner.add(traj)
            got += 1


__all__ = [
    "LoopResult",
    "LoopStats",
    "active_learning",
    "manual_active_learning",
    "passive_learning",
]
