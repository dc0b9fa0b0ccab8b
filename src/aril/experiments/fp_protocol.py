"""Failure prediction under the field's current protocol (FAIL-Detect, FIPER): thresholds
calibrated on the policy's own successful rollouts, length-fair metrics, and the lead time
of an alarm before the episode's point of no return.

The section 4.2 protocol (:func:`aril.experiments.grids._failure_job`) calibrates on expert
demonstrations and scores an episode by "any alarm" and by the AUROC of its peak score. A
success ends at about 17 steps and a failure runs to 50, so both reward length. This
protocol:

* calibrates on the policy's own successful rollouts on :data:`POLICY_CALIBRATION_STREAM`
  (disjoint from training, validation and test instances): the ``success_max`` and
  ``success_band`` rules of :mod:`aril.gate.thresholds`, at alpha 0.05 and 0.1;
* reports TPR, TNR, balanced accuracy and F1 (failure positive), the realised false-alarm
  rate on the test successes (to set beside alpha), AUROC on fixed-length prefixes
  (:func:`prefix_aurocs`), TPR at a 5% episode-level false-positive rate
  (:func:`tpr_at_fpr`) and the mean steps to the alarm;
* measures the **point of no return** of every failed episode (:func:`point_of_no_return`):
  the first step from which the scripted expert, taking over from that step's simulator
  state with the steps the episode has left, can no longer solve the task. An alarm at
  or after it is *late*; the lead time of a timely alarm is the point of no return minus
  the alarm step.

``time_only`` (the step index) is the baseline every score must beat: with ``success_max``
its threshold is the conformal quantile of the successes' lengths.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from aril.data.demos import POLICY_CALIBRATION_STREAM, demonstrate
from aril.envs import make_env, sample_instance
from aril.experiments.metrics import auroc
from aril.gate.uncertainty import Calibration, make_estimator, make_threshold, score_episode
from aril.learn.config import TrainConfig
from aril.loop.algorithms import passive_learning
from aril.loop.evaluate import EvalResult, evaluate_policy
from aril.runner.job import Job
from aril.tasks import make_expert

PROTOCOL_RULES = ("success_max", "success_band")
"""The success-calibrated threshold rules of the protocol."""

PROTOCOL_ALPHAS = (0.05, 0.1)
"""Their target false-alarm rates (FAIL-Detect's and FIPER's)."""

PREFIXES = (5, 10, 15, 20)
"""Prefix lengths t of the prefix AUROC."""

TARGET_FPR = 0.05
"""The episode-level false-positive rate at which the TPR is read."""

PROTOCOL_HORIZONS = (0, 5)
"""The DAE's rollout horizons in this protocol: the current state, and Table 3's 5 steps."""

BASELINE_ESTIMATORS: dict[str, tuple[str, dict[str, Any]]] = {
    "mc_dropout": ("mc_dropout", {}),
    "ensemble": ("ensemble", {}),
    "rnd": ("rnd", {}),
    "time_only": ("time_only", {}),
}
"""The estimators beside the DAE, by report name."""


def protocol_estimators(horizons: Sequence[int]) -> dict[str, tuple[str, dict[str, Any]]]:
    """Report name -> (estimator, params): ``dae_T<h>`` for each horizon, then the baselines."""
    out: dict[str, tuple[str, dict[str, Any]]] = {}
    for h in horizons:
        out[f"dae_T{h}"] = ("dae", {}) if h == 0 else ("dae_rollout", {"horizon": int(h)})
    return {**out, **BASELINE_ESTIMATORS}


def rule_key(rule: str, alpha: float) -> str:
    """The record key of one rule at one alpha, e.g. ``success_max@0.05``."""
    return f"{rule}@{alpha:g}"


# --- point of no return ------------------------------------------------------------------


def bisect_no_return(solvable: Callable[[int], bool], n_steps: int) -> tuple[int, int]:
    """The first step ``t`` in ``[0, n_steps]`` with ``not solvable(t)``, by bisection.

    Assumes monotonicity: once the expert can no longer recover the episode, it cannot from
    any later step either (solvable on ``[0, p)``, not on ``[p, n_steps]``), and that
    ``n_steps`` itself is not solvable (no steps left). :func:`monotone_violations` checks
    the assumption on whole episodes.

    Returns:
        ``(p, probes)``: the point of no return and the calls of ``solvable`` it took
        (about ``log2(n_steps) + 1``).
    """
    if not isinstance(n_steps, int | np.integer) or n_steps < 0:
        raise ValueError(f"n_steps must be an integer >= 0, got {n_steps!r}")
    probes = 1
    if not solvable(0):
        return 0, probes
    lo, hi = 0, int(n_steps)  # solvable(lo), not solvable(hi)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        probes += 1
        if solvable(mid):
            lo = mid
        else:
            hi = mid
    return hi, probes


def monotone_violations(solvable: Callable[[int], bool], n_steps: int, p: int) -> int:
    """Steps ``t < n_steps`` where ``solvable(t)`` disagrees with a point of no return at
    ``p`` (solvable before it, not from it on): 0 if the monotone assumption holds."""
    return sum(bool(solvable(t)) != (t < p) for t in range(n_steps))


class Takeover:
    """Replays a recorded episode and lets the scripted expert take over from any step.

    The episode is replayed once from its instance with its recorded actions (physics is
    deterministic), keeping a simulator snapshot at every step; :meth:`solvable` restores
    one and runs the expert with the steps the episode has left.
    """

    def __init__(self, task: str) -> None:
        self.task = task
        self.env = make_env(task)
        self.expert = make_expert(task)
        self.snapshots: list[Any] = []
        self.mismatches = 0
        """Replayed states that differed from the recorded ones (should stay 0)."""
        self.expert_steps = 0

    def load(self, instance_seed: int, actions: np.ndarray, states: np.ndarray) -> int:
        """Replay one episode (``actions`` and the ``states`` it was recorded in); returns
        its number of steps."""
        env = self.env
        env.reset(options={"instance": sample_instance(self.task, instance_seed)})
        self.snapshots = []
        for t, a in enumerate(actions):
            if not np.array_equal(env.flat_state(), states[t]):
                self.mismatches += 1
            self.snapshots.append(env.snapshot())
            env.advance(a)
        self.snapshots.append(env.snapshot())
        return len(actions)

    def solvable(self, t: int, budget: int | None = None) -> bool:
        """Whether the expert, taking over at step ``t``, solves the task within ``budget``
        steps (default: the steps the episode has left, ``max_steps - t``)."""
        env = self.env
        env.restore(self.snapshots[t])
        left = env.max_steps - t if budget is None else int(budget)
        if env.is_success():
            return True
        if left <= 0:
            return False
        traj = demonstrate(env, self.expert, source="active", max_steps=left)
        if traj is None:
            return True
        self.expert_steps += len(traj)
        return bool(traj.success)

    def close(self) -> None:
        """Release the env."""
        self.env.close()


def points_of_no_return(
    ev: EvalResult, checks: int = 0, progress: bool = False
) -> tuple[list[int | None], dict[str, Any]]:
    """The point of no return of every failed episode of ``ev`` (``None`` for successes).

    ``ev`` needs its states and actions (``evaluate_policy(keep_states=True,
    keep_actions=True)``). On the first ``checks`` failed episodes every step is probed, to
    check the monotone assumption of :func:`bisect_no_return`.

    Returns:
        The points, and a summary: failed episodes, mean point, probes, replay mismatches,
        monotonicity checks and violations, and the fraction of points from which the
        expert with a *full* fresh budget would still have solved the task (a point that
        is one of time, not of physics).
    """
    if ev.states is None or ev.actions is None:
        raise ValueError("points_of_no_return needs evaluate_policy(keep_states, keep_actions)")
    out: list[int | None] = [None] * ev.episodes
    to = Takeover(ev.task)
    probes = checked = violations = 0
    full_budget: list[bool] = []
    failed = [i for i in range(ev.episodes) if not ev.success[i]]
    try:
        for i in tqdm(failed, desc="point of no return", disable=not progress):
            n = to.load(ev.instance_seeds[i], ev.actions[i], ev.states[i])
            p, k = bisect_no_return(to.solvable, n)
            out[i], probes = p, probes + k
            if checked < checks:
                violations += monotone_violations(to.solvable, n, p)
                checked += 1
            if p < n:
                full_budget.append(to.solvable(p, budget=to.env.max_steps))
    finally:
        to.close()
    pts = [out[i] for i in failed]
    summary = {
        "failed": len(failed),
        "mean_step": float(np.mean(pts)) if pts else None,
        "probes": probes,
        "expert_steps": to.expert_steps,
        "replay_mismatches": to.mismatches,
        "monotone_checked_episodes": checked,
        "monotone_violations": violations,
        "recoverable_with_full_budget": float(np.mean(full_budget)) if full_budget else None,
    }
    return out, summary


# --- metrics -----------------------------------------------------------------------------


def prefix_scores(scores: Sequence[np.ndarray], t: int) -> np.ndarray:
    """Each episode's max score over its first ``t`` steps; an episode that ended before
    ``t`` keeps the max of all its steps."""
    if not isinstance(t, int | np.integer) or t < 1:
        raise ValueError(f"a prefix needs t >= 1 steps, got {t!r}")
    return np.array([float(np.max(np.asarray(u)[:t])) for u in scores])


def prefix_aurocs(
    scores: Sequence[np.ndarray], failed: np.ndarray, prefixes: Sequence[int] = PREFIXES
) -> tuple[dict[str, float | None], dict[str, int]]:
    """AUROC of the first-``t``-steps max score as a predictor of failure, for each ``t``.

    With every episode at least ``t`` steps long, each sees the same number of steps, so
    that length cannot leak in (a score of the step index alone gets 0.5). An episode
    shorter than ``t`` (a success solved before ``t``) keeps its full max; how many did is
    returned too, since through them some length can leak back (``time_only``'s prefix
    AUROC shows how much).

    Returns:
        ``{str(t): auroc}`` (None where undefined or a score is not finite) and
        ``{str(t): episodes shorter than t}``.
    """
    f = np.asarray(failed, dtype=bool)
    au: dict[str, float | None] = {}
    short: dict[str, int] = {}
    for t in prefixes:
        s = prefix_scores(scores, t)
        au[str(t)] = auroc(s, f) if np.all(np.isfinite(s)) else None
        short[str(t)] = int(sum(len(u) < t for u in scores))
    return au, short


def tpr_at_fpr(peaks: np.ndarray, failed: np.ndarray, fpr: float = TARGET_FPR) -> float | None:
    """The fraction of failed episodes whose peak score is above the threshold at which at
    most a fraction ``fpr`` of the successful ones are (the ROC curve read at ``fpr``).

    The threshold is set on the test episodes themselves, so this is an oracle operating
    point that compares scores, not a deployable rule. None without both outcomes.
    """
    if not 0.0 <= fpr < 1.0:
        raise ValueError(f"fpr must be in [0, 1), got {fpr!r}")
    p = np.asarray(peaks, dtype=np.float64)
    f = np.asarray(failed, dtype=bool)
    ok, bad = np.sort(p[~f]), p[f]
    if ok.size == 0 or bad.size == 0:
        return None
    allowed = int(np.floor(fpr * ok.size + 1e-9))
    thr = ok[ok.size - allowed - 1]  # at most `allowed` successes strictly above it
    return float(np.mean(bad > thr))


def protocol_metrics(
    alarm_steps: Sequence[int | None], failed: np.ndarray, no_return: Sequence[int | None]
) -> dict[str, Any]:
    """The protocol's metrics of one rule's first alarms (``None``: no alarm).

    Failure is the positive class. ``false_alarm_rate`` is the fraction of successful
    episodes that alarmed (set it beside alpha). Of the failed episodes that alarmed, an
    alarm at or after the point of no return is late; the lead time of the others is the
    point minus the alarm step. ``caught_in_time`` is the fraction of all failures with a
    timely alarm.
    """
    f = np.asarray(failed, dtype=bool)
    if len(alarm_steps) != f.size or len(no_return) != f.size:
        raise ValueError(
            f"need one alarm step and one point of no return per episode: "
            f"{len(alarm_steps)}, {len(no_return)} for {f.size} episodes"
        )
    alarmed = np.array([a is not None for a in alarm_steps], dtype=bool)
    tp, fn = int(np.sum(f & alarmed)), int(np.sum(f & ~alarmed))
    fp, tn = int(np.sum(~f & alarmed)), int(np.sum(~f & ~alarmed))
    n_fail, n_ok = tp + fn, fp + tn
    tpr = tp / n_fail if n_fail else None
    tnr = tn / n_ok if n_ok else None
    steps = [int(a) for a, x in zip(alarm_steps, f, strict=True) if x and a is not None]
    leads, late, timely = [], 0, 0
    for a, x, p in zip(alarm_steps, f, no_return, strict=True):
        if not x or a is None or p is None:
            continue
        if a >= p:
            late += 1
        else:
            timely += 1
            leads.append(p - a)
    return {
        "tp": tp,
        "fp": fp,
        "tn": tn,
        "fn": fn,
        "tpr": tpr,
        "tnr": tnr,
        "balanced_accuracy": (tpr + tnr) / 2 if tpr is not None and tnr is not None else None,
        "precision": tp / (tp + fp) if tp + fp else None,
        "f1": 2 * tp / (2 * tp + fp + fn) if 2 * tp + fp + fn else None,
        "false_alarm_rate": fp / n_ok if n_ok else None,
        "mean_steps_to_alarm": float(np.mean(steps)) if steps else None,
        "mean_lead_time": float(np.mean(leads)) if leads else None,
        "timely_alarms": timely,
        "late_alarms": late,
        "caught_in_time": timely / n_fail if n_fail else None,
    }


def first_alarm(threshold: Any, scores: np.ndarray) -> int | None:
    """The step of an episode's first alarm under ``threshold`` (constant or per step)."""
    over = np.flatnonzero(threshold.episode_alarms(scores))
    return int(over[0]) if over.size else None


# --- the job ---------------------------------------------------------------------------------


def failure_protocol_job(job: Job) -> dict[str, Any]:
    """One seed of the protocol: train as the section 4.2 job does (same demonstrations,
    same network seeds, so the same policy and the same test episodes), plus RND; run the
    policy on its calibration stream and on the test instances; find each failed test
    episode's point of no return; score every episode with every estimator and apply every
    success-calibrated rule.
    """
    p = job.params
    t0 = time.perf_counter()
    cfg = TrainConfig.for_task(
        job.task,
        seed=job.seed,
        **p.get("train", {}),
        train_mc_dropout=True,
        train_ensemble=True,
        train_rnd=True,
    )
    res = passive_learning(job.task, p["n_demos"], job.seed, cfg)
    t_train = time.perf_counter()
    bundle = res.bundle
    ev = evaluate_policy(bundle, job.task, p["m_test"], keep_states=True, keep_actions=True)
    cal_ev = evaluate_policy(
        bundle,
        job.task,
        p["calibration_rollouts"],
        seed=job.seed,
        keep_states=True,
        stream=POLICY_CALIBRATION_STREAM,
    )
    t_eval = time.perf_counter()
    good = [s for s, ok in zip(cal_ev.states or [], cal_ev.success, strict=True) if ok]
    calib = Calibration.from_episodes(good) if good else None
    no_return, nr_summary = points_of_no_return(ev, checks=p["monotone_checks"])
    t_nr = time.perf_counter()
    failed = ~ev.success
    estimators: dict[str, Any] = {}
    for method, (name, params) in protocol_estimators(p["horizons"]).items():
        est = make_estimator(name, bundle, **params)
        scores = [score_episode(est, s) for s in ev.states or []]
        peaks = np.array([float(np.max(u)) for u in scores])
        pa, short = prefix_aurocs(scores, failed, p["prefixes"])
        rules: dict[str, Any] = {}
        for rule in p["rules"]:
            for alpha in p["alphas"]:
                if calib is None:
                    rules[rule_key(rule, alpha)] = {"none": "no successful calibration rollout"}
                    continue
                thr = make_threshold(rule, bundle, est, calib, alpha=alpha)
                steps = [first_alarm(thr, u) for u in scores]
                m = protocol_metrics(steps, failed, no_return)
                m.update(
                    threshold=thr.value if np.isfinite(thr.value) else None,
                    calibration_rate=thr.params["realised_rate"],
                    n_calibration=thr.params["n"],
                    alpha=float(alpha),
                )
                rules[rule_key(rule, alpha)] = m
        estimators[method] = {
            "estimator": name,
            "params": dict(params),
            "prefix_auroc": pa,
            "prefix_shorter": short,
            "auroc_peak": auroc(peaks, failed) if np.all(np.isfinite(peaks)) else None,
            "tpr_at_fpr": tpr_at_fpr(peaks, failed, p["target_fpr"]),
            "rules": rules,
        }
    return {
        "metrics": {
            "test_success": ev.success_rate,
            "test_successes": [bool(x) for x in ev.success],
            "n_episodes": ev.episodes,
            "failure_rate": float(failed.mean()),
            "n_demos": res.stats.demos,
            "calibration_rollouts": cal_ev.episodes,
            "calibration_successes": len(good),
            "no_return": nr_summary,
            "no_return_steps": no_return,
            "episode_steps": [int(x) for x in ev.steps],
            "estimators": estimators,
        },
        "config": {"train": cfg.to_dict(), "params": dict(p)},
        "timings": {
            "train_s": res.stats.train_s,
            "eval_s": t_eval - t_train,
            "no_return_s": t_nr - t_eval,
            "score_s": time.perf_counter() - t_nr,
            "total_s": time.perf_counter() - t0,
            "physics_steps": res.stats.physics_steps
            + int(ev.physics_steps)
            + int(cal_ev.physics_steps),
        },
    }


__all__ = [
    "BASELINE_ESTIMATORS",
    "PREFIXES",
    "PROTOCOL_ALPHAS",
    "PROTOCOL_HORIZONS",
    "PROTOCOL_RULES",
    "TARGET_FPR",
    "Takeover",
    "bisect_no_return",
    "failure_protocol_job",
    "first_alarm",
    "monotone_violations",
    "points_of_no_return",
    "prefix_aurocs",
    "prefix_scores",
    "protocol_estimators",
    "protocol_metrics",
    "rule_key",
    "tpr_at_fpr",
]
