"""``aril gates``: does the gate matter? Active learning with today's DAE gates, control
gates that use no uncertainty, and the peers' gates, all paired with PL on every seed.

Every gate runs Algorithm 1 at Table 1's N, gamma, mu, attempt cap, seeds and test set
(:attr:`aril.tasks.TaskSizes.table1`), on every task of the preset. The methods (names are
stable: records are filed under them):

====================  =======================================================================
method                gate (and setting it runs at)
====================  =======================================================================
``pl``                none: Table 1's ``pl`` job, one per budget N the gates use
``dae``               Table 1's ``al_dae`` job: DAE error > k x train mean (k = 1.5 / 1.1)
``dae_rollout``       Table 1's ``al_rollout5`` job: 5-step imagined rollout, k = 6 / 1.1
``hazard``            ``al_rollout5``'s setting; every step of an attempt is taken over with
                      the probability that a ``dae_rollout`` attempt of the same seed still
                      running at that step alarmed there (its empirical hazard): the
                      control that matches the source's takeover steps *and* rate
``random``            ``al_rollout5``'s setting; each attempt is taken over at a step drawn
                      from the alarm steps of ``dae_rollout``'s attempts on the same seed
``random_rate``       as ``random``, but an attempt is taken over at all only with the
                      share of ``dae_rollout``'s attempts that alarmed. An attempt that
                      ends before its drawn step has none, so it alarms less, and earlier,
                      than its source (``hazard`` corrects both)
``step5/10/15``       ``al_rollout5``'s setting; take over at step t of every attempt
``ensemble``          ``al_rollout5``'s setting; ensemble (B = 5) variance above
                      ThriftyDAgger's threshold (the 0.99 quantile on a held-out 10%)
``mc_dropout``        the same rule on MC-dropout spread (K = 5)
``thrifty_dae``       the same rule on the DAE error (the DAE skips the held-out 10%)
``thrifty_dae_rollout``  the same rule on the 5-step imagined-rollout DAE error
``thrifty_rnd``       the same rule on random network distillation's error
``rate_dae``          the DAE error above the threshold at which half of the previous
                      round's attempts would have alarmed (``attempt_rate``, rate 0.5)
``thrifty_risk``      ThriftyDAgger's switch: the DAE error *or* the risk 1 - Q(s, pi(s))
                      above its own 0.99 held-out quantile (``novelty_or``)
``thrifty_ponr``      the DAE error or the predicted chance that the expert can no longer
                      finish, each above its 0.99 held-out quantile (``novelty_or``)
``dae_scalar``        ``al_dae`` with the authors' whole-state scalar normalisation (of
                      every network's input: the policy's too)
``dae_scalar_gate``   ``al_dae`` with that normalisation in the gate only: a DAE trained
                      and scored on scalar-normalised states (:mod:`aril.gate.scalar_dae`)
``uncapped``          ``al_rollout5`` with the attempt cap raised to a safety bound
                      (:data:`UNCAPPED_ATTEMPTS` per demonstration a round needs)
====================  =======================================================================

``pl``, ``dae`` and ``dae_rollout`` are not jobs of this experiment: they *are* Table 1's
``pl``, ``al_dae`` and ``al_rollout5`` jobs of the same seed (:data:`TABLE1_METHODS`), and
the grid lists Table 1's own jobs for them. A run that does both experiments in one
directory (``aril reproduce``) so runs them once, and the report pairs the gates with those
records.

The matched controls are not uniform: each job *needs* the same seed's Table 1
``al_rollout5`` job (:attr:`aril.runner.job.Job.needs`), so the runner runs that first and hands
its record over, and the control reads the attempts of that very loop (every attempt's steps
and outcome, :attr:`aril.loop.algorithms.LoopStats.attempts`; an alarm counts whether or not the
expert's demonstration then succeeded, and the cap fallbacks are not attempts) instead of
re-running it. The record holds the source's steps, rate and hazard (``matched_*``) beside
the realised ones (``alarm_takeover_steps``, ``alarm_rate``). Like the fixed-step controls,
a matched control that hits a round's attempt cap demonstrates the attempted instances in a
random order, not by its score (a step index, which would rank them by episode length;
:func:`aril.loop.algorithms.active_learning`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from aril.data.holdout import THRIFTY_HOLDOUT, THRIFTY_TARGET_RATE
from aril.experiments.presets import Preset
from aril.gate.estimators import empirical_hazard
from aril.gate.scalar_dae import ScalarDaeScore
from aril.loop.algorithms import active_learning
from aril.runner.job import Job
from aril.runner.needs import needed_records
from aril.runner.results import (
    evaluate_loop,
    loop_metrics,
    retraining_params,
    setting_from_params,
    train_config,
)
from aril.settings import ALSetting, Gate

EXPERIMENT = "gates"
"""The experiment's name in job ids and record paths."""

FIXED_STEPS = (5, 10, 15)
"""Steps t of the fixed-step controls (``step5``, ``step10``, ``step15``)."""

UNCAPPED_ATTEMPTS = 200
"""The uncapped run's safety bound: attempts per demonstration a round still needs before
it falls back to full demonstrations (Table 1 allows 10). With mu = 5 a round may try up to
1000 instances; the bound exists only so that a gate that never alarms cannot loop forever."""

ATTEMPT_RATE = 0.5
"""The ``rate_dae`` candidate's target: the share of attempts that alarm."""

CANDIDATES: dict[str, Gate] = {
    "ensemble": Gate("ensemble", {}, "thrifty", {"target_rate": THRIFTY_TARGET_RATE}),
    "mc_dropout": Gate("mc_dropout", {}, "thrifty", {"target_rate": THRIFTY_TARGET_RATE}),
    "thrifty_dae": Gate("dae", {}, "thrifty", {"target_rate": THRIFTY_TARGET_RATE}),
    "thrifty_dae_rollout": Gate(
        "dae_rollout", {"horizon": 5}, "thrifty", {"target_rate": THRIFTY_TARGET_RATE}
    ),
    "thrifty_rnd": Gate("rnd", {}, "thrifty", {"target_rate": THRIFTY_TARGET_RATE}),
    "rate_dae": Gate("dae", {}, "attempt_rate", {"rate": ATTEMPT_RATE}),
    "thrifty_risk": Gate(
        "novelty_or", {"signal": "risk", "novelty": "dae"}, "fixed", {"value": 1.0}
    ),
    "thrifty_ponr": Gate(
        "novelty_or", {"signal": "ponr", "novelty": "dae"}, "fixed", {"value": 1.0}
    ),
}
"""The gates with no task constant that compete for the default
(:mod:`aril.experiments.gate_choice`),
each run at Table 1's ``al_rollout5`` setting: ThriftyDAgger's rule on five estimators, a
rule that targets an alarm rate per attempt, and ThriftyDAgger's novelty-or-risk switch and
its point-of-no-return sibling (the DAE's novelty or an outcome signal learnt in the loop,
each over its own held-out threshold: :mod:`aril.gate.outcome`). Their held-out data come
from inside the loop (:meth:`aril.loop.algorithms._Learner.calibration`)."""

DEFAULT_METHOD = "thrifty_rnd"
"""The candidate frozen as :data:`aril.settings.DEFAULT_GATE` (``aril gate-choice``)."""

GATES = (
    "dae",
    "dae_rollout",
    "hazard",
    "random",
    "random_rate",
    *(f"step{t}" for t in FIXED_STEPS),
    *CANDIDATES,
    "dae_scalar",
    "dae_scalar_gate",
    "uncapped",
)
"""Every AL method of the experiment, in report order (PL is ``pl``)."""

CONTROL = "hazard"
"""The control every gate is also paired with."""

MATCHED = ("hazard", "random", "random_rate")
"""The controls matched to the same seed's ``dae_rollout`` loop: per-step hazard; steps;
steps and rate."""

SOURCE = "dae_rollout"
"""The gate the matched controls are matched to (Table 1's ``al_rollout5``)."""

TABLE1_METHODS = {"pl": "pl", "dae": "al_dae", "dae_rollout": "al_rollout5"}
"""The methods that are Table 1's jobs (gates name: Table 1 name). The grid takes Table 1's
job of the same seed for them; they are never run as ``gates`` jobs."""


@dataclass(frozen=True)
class Scope:
    """Which tasks, seeds and methods a preset runs (``None``: the preset's own)."""

    tasks: tuple[str, ...] | None = None
    """Tasks; default the preset's Table 1 tasks."""
    seeds: int | None = None
    """Seeds per task; default the task's Table 1 seeds."""
    methods: tuple[str, ...] = GATES
    """AL methods (PL runs at every budget they use)."""
    uncapped_tasks: tuple[str, ...] | None = None
    """The tasks ``uncapped`` runs on; ``None``: every task."""


SCOPES: dict[str, Scope] = {
    # The uncapped run is of 1-cube 5-step AL; on 2 cubes it would be the grid's costliest
    # job (up to 1000 attempts a round) twelve times over.
    "paper": Scope(uncapped_tasks=("pick_and_place",)),
    # Part of `make reproduce`, so it must stay small: one 1-cube seed of today's gates, the
    # hazard-matched control (it reads dae_rollout's Table 1 record), the gate-only scalar
    # normalisation and one fixed-step control.
    "quick": Scope(
        tasks=("pick_and_place",),
        seeds=1,
        methods=("dae", "dae_scalar_gate", "dae_rollout", "hazard", "step10"),
    ),
    # The smoke run is part of `make test` (inside its 5 minutes): every gate, on 1 cube.
    "smoke": Scope(tasks=("pick_and_place",)),
}
"""Per preset: the ``paper`` preset runs every gate on Table 1's tasks and seeds (25 seeds
on 1 cube, 12 on 2 cubes), ``uncapped`` on 1 cube only; ``smoke`` every gate on 1 cube; a
preset not listed runs every gate on every task at its own sizes."""


def default_tasks(preset: Preset) -> tuple[str, ...]:
    """The tasks the gates run on by default at ``preset``."""
    scope = SCOPES.get(preset.name, Scope())
    return tuple(scope.tasks or preset.tasks)


def thrifty_gate(estimator: str) -> Gate:
    """``estimator`` (``ensemble`` or ``mc_dropout``) with ThriftyDAgger's rule."""
    return Gate(estimator, {}, "thrifty", {"target_rate": THRIFTY_TARGET_RATE})


def candidate_variant(method: str, rollout: ALSetting) -> tuple[ALSetting, dict[str, Any]]:
    """A candidate gate (:data:`CANDIDATES`) at ``rollout``'s N, gamma, mu and cap, and its
    training-config changes (ThriftyDAgger's hold-out, and the DAE's with a DAE gate)."""
    gate = CANDIDATES[method]
    train: dict[str, Any] = {}
    if gate.rule == "thrifty" and gate.estimator in ("ensemble", "mc_dropout"):
        train = {"baseline_holdout": THRIFTY_HOLDOUT}  # as their records always stated
    return dataclasses.replace(rollout, gate=gate), train


def _variant(method: str, sz_table1: dict[str, ALSetting]) -> tuple[ALSetting, dict[str, Any]]:
    """The setting of ``method`` and its training-config changes."""
    dae, rollout = sz_table1["al_dae"], sz_table1["al_rollout5"]
    if method == "dae":
        return dae, {}
    if method == "dae_rollout":
        return rollout, {}
    if method in MATCHED:
        # The gate is built when the job runs, from the matched dae_rollout loop.
        return rollout, {}
    if method.startswith("step"):
        t = int(method.removeprefix("step"))
        return dataclasses.replace(rollout, gate=Gate("time_only", {}, "at_step", {"t": t})), {}
    if method in CANDIDATES:
        return candidate_variant(method, rollout)
    if method == "dae_scalar":
        return dae, {"state_norm": "scalar"}
    if method == "dae_scalar_gate":
        # Importing aril.gate.scalar_dae registered this estimator.
        gate = Gate(ScalarDaeScore.name, {}, "multiple", dict(dae.gate.rule_params))
        return dataclasses.replace(dae, gate=gate), {}
    if method == "uncapped":
        return dataclasses.replace(rollout, attempt_cap=UNCAPPED_ATTEMPTS), {}
    raise ValueError(f"unknown gates method {method!r}; valid: pl, {', '.join(GATES)}")


def setting_params(s: ALSetting) -> dict[str, Any]:
    """An AL setting as job params, its gate written out (the gates' and the gate choice's
    jobs; :func:`aril.experiments.grids._setting_params` writes the paper's gates as k and T)."""
    out: dict[str, Any] = {
        "n_demos": s.n_demos, "gamma": s.gamma, "mu": s.mu, "gate": s.gate.to_dict(),
    }  # fmt: skip
    if s.attempt_cap is not None:
        out["attempt_cap"] = s.attempt_cap
    if s.grace_steps:
        out["grace_steps"] = s.grace_steps
    # As for every AL job (aril.experiments.grids._setting_params): the loop's retraining.
    out.update(retraining_params())
    return out


def grid(
    preset: Preset,
    task: str,
    base: dict[str, Any],
    table1: list[Job],
    methods: tuple[str, ...] | None = None,
) -> list[Job]:
    """The gates jobs of ``task`` at ``preset``: every method of the preset's scope (or of
    ``methods``) and PL at every budget they use, on each seed (seed s pairs with Table 1's
    seed s). ``table1`` is Table 1's grid of the task at ``preset``: PL, ``dae`` and
    ``dae_rollout`` are its jobs, and a matched control brings the ``dae_rollout`` job whose
    record it reads."""
    scope = SCOPES.get(preset.name, Scope())
    if methods is not None:
        bad = [m for m in methods if m not in GATES]
        if bad:
            raise ValueError(f"unknown gates method {bad[0]!r}; valid: {', '.join(GATES)}")
        scope = dataclasses.replace(scope, methods=tuple(methods))
    sz = preset.sizes(task)
    missing = [m for m in ("al_dae", "al_rollout5") if m not in sz.table1]
    if missing:
        raise ValueError(
            f"task {task!r} has no Table 1 setting {', '.join(missing)} in preset "
            f"{preset.name!r}: the gates run at Table 1's settings"
        )
    seeds = sz.table1_seeds if preset.seeds is not None or scope.seeds is None else scope.seeds
    m = sz.test_instances
    jobs: list[Job] = []
    for seed in range(seeds):
        mine = {j.method: j for j in table1 if j.seed == seed and j.method != "pl"}
        budgets: list[int] = []
        for method in scope.methods:
            if method == "uncapped" and task not in (scope.uncapped_tasks or (task,)):
                continue
            s, train = _variant(method, sz.table1)
            if s.n_demos not in budgets:
                budgets.append(s.n_demos)
            if method in TABLE1_METHODS:
                try:
                    t1_job = mine[TABLE1_METHODS[method]]
                except KeyError:
                    raise ValueError(
                        f"the gates' {method!r} is Table 1's {TABLE1_METHODS[method]!r}, which "
                        f"has no seed {seed} for task {task!r} at preset {preset.name!r}"
                    ) from None
                if t1_job not in jobs:  # a matched control may have brought it already
                    jobs.append(t1_job)
                continue
            params = {**base, **setting_params(s), "m_test": m}
            if train:
                params["train"] = {**base["train"], **train}
            needs: tuple[str, ...] = ()
            if method in MATCHED:
                params["matched_to"] = SOURCE
                params["match"] = _MATCH[method]
                source = mine[TABLE1_METHODS[SOURCE]]
                needs = (source.key,)
                if source not in jobs:
                    jobs.append(source)
            jobs.append(Job(EXPERIMENT, task, method, seed, params, needs))
        pl = {j.params["n_demos"]: j for j in table1 if j.seed == seed and j.method == "pl"}
        for n in sorted(budgets):
            if n not in pl:
                raise ValueError(
                    f"the gates need Table 1's PL at N = {n} for task {task!r}, seed {seed}, "
                    f"preset {preset.name!r}; it has N = {sorted(pl)}"
                )
            jobs.append(pl[n])
    return jobs


_MATCH = {"hazard": "hazard", "random": "steps", "random_rate": "steps_and_rate"}
"""What each matched control matches (its job's ``match`` param)."""


def attempt_alarms(attempts: list[list[Any]] | list[tuple[int, str]]) -> list[int]:
    """The steps of the alarms among a loop's ``attempts`` (``(steps, outcome)`` each)."""
    return [int(t) for t, o in attempts if o == "alarm"]


def attempt_alarm_rate(attempts: list[list[Any]] | list[tuple[int, str]]) -> float:
    """The share of ``attempts`` that ended in an alarm (0 with none)."""
    return len(attempt_alarms(attempts)) / len(attempts) if attempts else 0.0


def matched_gate(method: str, source: dict[str, Any], seed: int) -> tuple[Gate, dict[str, Any]]:
    """The gate of matched control ``method`` built from its source's record, and what the
    record states about the match.

    Raises:
        ValueError: the source record has no attempt log (written before there was one).
    """
    m = source["metrics"]
    if "attempts" not in m:
        raise ValueError(
            f"the source record {source['job_id']} has no attempt log (it predates them); "
            "delete it, or run in a fresh --out, so that the runner re-runs it"
        )
    attempts = [(int(t), str(o)) for t, o in m["attempts"]]
    steps = attempt_alarms(attempts)
    rate = attempt_alarm_rate(attempts)
    extra: dict[str, Any] = {
        "matched_source": source["job_id"],
        "matched_steps": steps,
        "matched_rate": rate,
        "matched_attempts": len(attempts),
        "matched_fallback_demos": m.get("fallback_demos", 0),
    }
    if method == "hazard":
        hazard = empirical_hazard(attempts) or [0.0]
        extra["matched_hazard"] = hazard
        return Gate("hazard_step", {"hazard": hazard, "seed": seed}, "at_step", {"t": 0}), extra
    # No alarm at all: every attempt at step 0, as a gate that alarms on every first state.
    params: dict[str, Any] = {"steps": steps or [0], "seed": seed}
    if method == "random_rate" and 0 < rate < 1:
        params["rate"] = rate
    return Gate("random_step", params, "at_step", {"t": 0}), extra


def alarm_steps(steps: list[int], fallbacks: int) -> list[int]:
    """The takeover steps of alarms: ``steps`` less the ``fallbacks`` cap-fallback
    demonstrations, which the loop records at step 0."""
    zeros = sum(1 for s in steps if s == 0)
    return [0] * max(0, zeros - fallbacks) + [int(s) for s in steps if s != 0]


def alarm_rate(alarms: int, stats: Any) -> float:
    """The share of a loop's attempts that ended in an alarm takeover: ``alarms`` over those
    plus the attempts that ran out without one (``stats`` is its :class:`LoopStats`)."""
    attempts = alarms + stats.no_alarm_solved + stats.no_alarm_failed
    return alarms / attempts if attempts else 0.0


def run(job: Job) -> dict[str, Any]:
    """Run one gates job (the runner's function for this experiment)."""
    if job.method in TABLE1_METHODS:
        raise ValueError(
            f"gates method {job.method!r} is Table 1's {TABLE1_METHODS[job.method]!r} job; "
            "run that job (the gates grid lists it)"
        )
    own = [g for g in GATES if g not in TABLE1_METHODS]
    if job.method not in own:
        raise ValueError(f"unknown gates method {job.method!r}; valid: {', '.join(own)}")
    return run_method(job, job.method)


def run_method(job: Job, method: str) -> dict[str, Any]:
    """Run ``job`` as AL with gates method ``method`` at the setting its params state (a
    matched control reads the record the job needs), and build its record: what
    :func:`run` does, and what ``aril curves``' jobs do at each budget."""
    p = job.params
    cfg = train_config(job)
    setting = setting_from_params(p)
    extra: dict[str, Any] = {}
    if method in MATCHED:
        (source,) = needed_records(job)
        gate, extra = matched_gate(method, source, job.seed)
        setting = dataclasses.replace(setting, gate=gate)
    res = active_learning(job.task, setting, job.seed, cfg)
    metrics = loop_metrics(res)
    # Every alarm, including those whose expert demonstration then failed.
    metrics["alarm_takeover_steps"] = attempt_alarms(res.stats.attempts)
    metrics["alarm_rate"] = attempt_alarm_rate(res.stats.attempts)
    metrics.update(extra)
    return evaluate_loop(job, res, metrics)


__all__ = [
    "ATTEMPT_RATE",
    "CANDIDATES",
    "CONTROL",
    "DEFAULT_METHOD",
    "EXPERIMENT",
    "FIXED_STEPS",
    "GATES",
    "MATCHED",
    "SCOPES",
    "TABLE1_METHODS",
    "UNCAPPED_ATTEMPTS",
    "Scope",
    "alarm_rate",
    "alarm_steps",
    "attempt_alarm_rate",
    "attempt_alarms",
    "candidate_variant",
    "default_tasks",
    "grid",
    "matched_gate",
    "run",
    "run_method",
    "setting_params",
    "thrifty_gate",
]
