"""The paper's experiments as runner jobs: Table 1, the gamma sweep (Figure 2 left), failure
prediction (section 4.2, Figure 2 right; and under the success-calibrated protocol of
:mod:`aril.experiments.fp_protocol`) and manual AL; and the gates experiment (its grid and job in
:mod:`aril.experiments.gates`).

Each experiment is a job grid (:func:`jobs_for`) over (experiment, task, method, seed) and a
top-level job function (:func:`run_job`). A job reads its sizes from its own ``params`` only,
so every record says exactly what produced it, and changing a preset's sizes changes the
records' params hash instead of silently reusing old results.
"""

from __future__ import annotations

import base64
import dataclasses
import time
from typing import Any

import numpy as np

from aril.data.demos import CALIBRATION_STREAM, collect
from aril.experiments import curves, gate_choice
from aril.experiments import gates as gates_experiment
from aril.experiments.fp_protocol import (
    PREFIXES,
    PROTOCOL_ALPHAS,
    PROTOCOL_HORIZONS,
    PROTOCOL_RULES,
    TARGET_FPR,
    failure_protocol_job,
)
from aril.experiments.metrics import failure_prediction
from aril.experiments.presets import FP_ESTIMATORS, METHODS_TABLE1, Preset, get_preset
from aril.gate.uncertainty import Calibration, alarms, make_estimator, make_threshold
from aril.loop.algorithms import active_learning, manual_active_learning, passive_learning
from aril.loop.evaluate import evaluate_policy
from aril.runner.job import Job
from aril.runner.results import evaluate_loop as _evaluate
from aril.runner.results import loop_metrics as _loop_metrics
from aril.runner.results import retraining_params, setting_from_params, train_config
from aril.runner.twins import twin_record, with_twin
from aril.settings import ALSetting, Gate, dae_gate

EXPERIMENTS = (
    "table1",
    "gamma_sweep",
    "failure_prediction",
    "failure_protocol",
    "manual_al",
    "media",
    "gates",
)
"""The experiments, in the order ``reproduce`` runs them."""

STRIP_FRAMES = 6
"""Frames in the report's picture of a caught failure."""

STRIP_TILE = (288, 216)
"""Camera size (pixels) of one frame of that picture: small enough to keep a record light."""

ALL_EXPERIMENTS = (*EXPERIMENTS, "ablation", "gate_choice", "curves")
"""Every experiment of the runner; the ablations (``aril ablation``), the choice of the
default gate on the validation stream (``aril gate-choice``) and the benchmark's learning
curves (``aril curves``) run on their own."""

ABLATIONS: dict[str, tuple[str, dict[str, Any]]] = {
    # Does 5-step AL win through its alarms or through its cap fallbacks? A 4x larger
    # attempt cap leaves more of the budget to alarms.
    "al_rollout5-cap40": ("al_rollout5", {"attempt_cap": 40}),
    # Is AL without rollouts held back by alarms on the first state (after the random
    # gripper start)? Ignore alarms on an attempt's first state.
    "al_dae-grace1": ("al_dae", {"grace_steps": 1}),
}
"""Ablation methods: (the Table 1 method they change, the setting fields they change). They
run on Table 1's seeds, instances and test set, so the report pairs them with Table 1."""


FP_RULES = ("multiple", "quantile", "quantile_episode")
"""Failure-prediction threshold rules: k x the train-set mean; a per-state and a
per-episode conformal quantile on held-out expert demonstrations."""

TRACES_PER_OUTCOME = 2
"""Failure prediction: uncertainty traces kept per estimator, per true outcome."""


# --- job grids ----------------------------------------------------------------------------------


def _setting_params(s: ALSetting) -> dict[str, Any]:
    """A setting as job params. The paper's DAE gates are stated as (k, horizon), as they
    always were, so that the records of earlier runs keep their params hashes; any other
    gate, and a changed cap or grace, are added.

    The loop's retraining is part of what produced a record (:func:`retraining_params`)."""
    out: dict[str, Any] = {
        "n_demos": s.n_demos, "gamma": s.gamma, "mu": s.mu, **retraining_params(),
    }  # fmt: skip
    if s.gate == dae_gate(s.k or 1.0, s.horizon):
        out.update(k=s.k, horizon=s.horizon)
    else:
        out["gate"] = s.gate.to_dict()
    if s.attempt_cap is not None:
        out["attempt_cap"] = s.attempt_cap
    if s.grace_steps:
        out["grace_steps"] = s.grace_steps
    return out


def _method_name(base: str, s: ALSetting) -> str:
    """``base``, or ``base_rollout{T}`` for a setting whose estimator imagines T steps."""
    return base if s.horizon == 0 else f"{base}_rollout{s.horizon}"


def jobs_for(
    experiment: str,
    preset: Preset,
    tasks: tuple[str, ...] | None = None,
    methods: tuple[str, ...] | None = None,
) -> list[Job]:
    """The job grid of ``experiment`` at ``preset``'s sizes.

    Args:
        experiment: one of :data:`ALL_EXPERIMENTS`.
        preset: sizes and seed counts.
        tasks: run on these tasks instead of the preset's default ones for the experiment.
        methods: ``gates`` only: run these gates instead of the preset's (PL at every
            budget they use, and the Table 1 jobs a matched control reads, come with them).

    Raises:
        ValueError: an unknown experiment, or a task without sizes for the preset.
    """
    if experiment not in ALL_EXPERIMENTS:
        raise ValueError(f"unknown experiment {experiment!r}; valid: {', '.join(ALL_EXPERIMENTS)}")
    default = {
        "gamma_sweep": preset.gamma_tasks,
        "manual_al": preset.manual_tasks,
        "ablation": preset.ablation_tasks,
        "gates": gates_experiment.default_tasks(preset),
        "gate_choice": gate_choice.CHOICE_TASKS,
        "curves": curves.default_tasks(preset),
        "table1": (*preset.tasks, *preset.table1_extra_tasks),
    }
    tasks = tuple(tasks or default.get(experiment, preset.tasks))
    if methods is not None and experiment != "gates":
        raise ValueError(f"only the gates take a method list, not {experiment!r}")
    base = {"preset": preset.name, "train": dict(preset.train_overrides)}
    if experiment == "gates":
        return [j for task in tasks for j in _gates_grid(preset, task, base, methods)]
    grid = _GRIDS[experiment]
    return [job for task in tasks for job in grid(preset, task, base)]


def _table1_grid(preset: Preset, task: str, base: dict[str, Any]) -> list[Job]:
    sz = preset.sizes(task)
    m = sz.test_instances
    jobs: list[Job] = []
    for seed in range(sz.table1_seeds):
        pl_budgets: list[int] = []
        for method in METHODS_TABLE1[1:]:
            s = sz.table1[method]
            jobs.append(
                Job("table1", task, method, seed, {**base, **_setting_params(s), "m_test": m})
            )
            if s.n_demos not in pl_budgets:
                pl_budgets.append(s.n_demos)
        # One PL per budget: on 2 cubes the 5-step comparison uses N = 200, not 300.
        for n in pl_budgets:
            jobs.append(Job("table1", task, "pl", seed, {**base, "n_demos": n, "m_test": m}))
    return jobs


def _gamma_grid(preset: Preset, task: str, base: dict[str, Any]) -> list[Job]:
    sz = preset.sizes(task)
    seeds, settings = sz.gamma
    m = sz.test_instances
    # A point that is a Table 1 job (gamma 0: PL; Table 1's gamma) reads its record.
    table1 = _table1_grid(preset, task, base)
    jobs: list[Job] = []
    for s in settings:
        for g in preset.gammas:
            params = {**base, **_setting_params(s), "gamma": float(g), "m_test": m}
            for seed in range(seeds):
                job = Job("gamma_sweep", task, _method_name(f"gamma{g:g}", s), seed, params)
                jobs += [j for j in with_twin(job, table1) if j not in jobs]
    return jobs


def _failure_grid(preset: Preset, task: str, base: dict[str, Any]) -> list[Job]:
    sz = preset.sizes(task)
    params = {
        **base,
        "n_demos": sz.fp_demos,
        "m_test": sz.test_instances,
        "k": sz.fp_multiple,
        "alpha": preset.fp_alpha,
        "calibration_demos": preset.fp_calibration_demos,
        "horizons": list(preset.fp_horizons),
        "rules": list(FP_RULES),
    }
    return [Job("failure_prediction", task, "all", seed, params) for seed in range(sz.fp_seeds)]


MONOTONE_CHECKS = 2
"""Failed test episodes per seed whose every step is probed, to check the point of no
return's monotone assumption."""


def _failure_protocol_grid(preset: Preset, task: str, base: dict[str, Any]) -> list[Job]:
    # The section 4.2 job's demonstrations, network seeds and test instances, so that both
    # protocols see the same episodes (aril.experiments.fp_protocol).
    sz = preset.sizes(task)
    params = {
        **base,
        "n_demos": sz.fp_demos,
        "m_test": sz.test_instances,
        "calibration_rollouts": preset.fp_policy_calibration,
        "horizons": list(PROTOCOL_HORIZONS),
        "rules": list(PROTOCOL_RULES),
        "alphas": list(PROTOCOL_ALPHAS),
        "prefixes": list(PREFIXES),
        "target_fpr": TARGET_FPR,
        "monotone_checks": MONOTONE_CHECKS,
    }
    return [Job("failure_protocol", task, "all", seed, params) for seed in range(sz.fp_seeds)]


def _manual_grid(preset: Preset, task: str, base: dict[str, Any]) -> list[Job]:
    sz = preset.sizes(task)
    seeds, settings = sz.manual
    m = sz.test_instances
    variants = [(_method_name("manual_al", s), s) for s in settings]
    table1 = _table1_grid(preset, task, base)  # manual AL's PL reads Table 1's, where it has it
    jobs: list[Job] = []
    for seed in range(seeds):
        budgets: list[int] = []
        for method, s in variants:
            params = {**base, **_setting_params(s), "m_test": m}
            jobs.append(Job("manual_al", task, method, seed, params))
            if s.n_demos not in budgets:
                budgets.append(s.n_demos)
        for n in budgets:
            pl = Job("manual_al", task, "pl", seed, {**base, "n_demos": n, "m_test": m})
            jobs += [j for j in with_twin(pl, table1) if j not in jobs]
    return jobs


def _ablation_grid(preset: Preset, task: str, base: dict[str, Any]) -> list[Job]:
    sz = preset.sizes(task)
    jobs: list[Job] = []
    for method, (of, changes) in ABLATIONS.items():
        s = dataclasses.replace(sz.table1[of], **changes)
        params = {**base, **_setting_params(s), "m_test": sz.test_instances, "ablation_of": of}
        jobs += [Job("ablation", task, method, seed, params) for seed in range(sz.table1_seeds)]
    return jobs


def _media_grid(preset: Preset, task: str, base: dict[str, Any]) -> list[Job]:
    sz = preset.sizes(task)
    if sz.fp_seeds < 1:
        return []
    # The policy of failure prediction's seed 0 (same demonstrations, same network seed),
    # watched by its 5-step DAE gate at the failure-prediction threshold.
    params = {
        **base,
        "n_demos": sz.fp_demos,
        "m_test": sz.test_instances,
        "gate": Gate("dae_rollout", {"horizon": 5}, "multiple", {"k": sz.fp_multiple}).to_dict(),
        "frames": STRIP_FRAMES,
        "tile": list(STRIP_TILE),
    }
    return [Job("media", task, "failure_strip", 0, params)]


def _gates_grid(
    preset: Preset, task: str, base: dict[str, Any], methods: tuple[str, ...] | None = None
) -> list[Job]:
    # PL, dae and dae_rollout of the gates are Table 1's jobs (gates_experiment.TABLE1_METHODS).
    return gates_experiment.grid(preset, task, base, _table1_grid(preset, task, base), methods)


_GRIDS = {
    "table1": _table1_grid,
    "gamma_sweep": _gamma_grid,
    "failure_prediction": _failure_grid,
    "failure_protocol": _failure_protocol_grid,
    "manual_al": _manual_grid,
    "ablation": _ablation_grid,
    "media": _media_grid,
    "gates": _gates_grid,
    "gate_choice": gate_choice.grid,
    "curves": curves.grid,
}


def all_jobs(
    preset: Preset | str,
    experiments: tuple[str, ...] = EXPERIMENTS,
    tasks: tuple[str, ...] | None = None,
    methods: tuple[str, ...] | None = None,
) -> list[Job]:
    """Every job of ``experiments`` at ``preset`` (on ``tasks``, and the gates' ``methods``,
    as :func:`jobs_for`), each once: the gates list Table 1's jobs for PL, ``dae`` and
    ``dae_rollout`` (:data:`aril.experiments.gates.TABLE1_METHODS`)."""
    p = get_preset(preset) if isinstance(preset, str) else preset
    jobs: dict[tuple[str, str], Job] = {}
    for e in experiments:
        for j in jobs_for(e, p, tasks, methods if e == "gates" else None):
            jobs.setdefault((j.job_id, j.params_hash), j)
    return list(jobs.values())


# --- job functions -----------------------------------------------------------------------------


def run_job(job: Job) -> dict[str, Any]:
    """Run one job (the runner's ``fn``); dispatches on ``job.experiment``."""
    try:
        fn = _JOB_FUNCTIONS[job.experiment]
    except KeyError:
        raise ValueError(f"unknown experiment {job.experiment!r}") from None
    t0 = time.perf_counter()
    out = fn(job)
    out.setdefault("timings", {})["job_s"] = time.perf_counter() - t0
    return out


def _table1_job(job: Job) -> dict[str, Any]:
    cfg = train_config(job)
    if job.method == "pl":
        # Only the policy is evaluated: the dynamics model would be trained for nothing.
        res = passive_learning(job.task, job.params["n_demos"], job.seed, cfg, with_dynamics=False)
    elif job.method in METHODS_TABLE1[1:] or job.experiment == "ablation":
        res = active_learning(job.task, setting_from_params(job.params), job.seed, cfg)
    else:
        raise ValueError(f"unknown table1 method {job.method!r}")
    return _evaluate(job, res, _loop_metrics(res))


def _gamma_job(job: Job) -> dict[str, Any]:
    if job.needs:  # a twin of a Table 1 job (aril.runner.twins)
        p = job.params
        return twin_record(job, {"gamma": float(p["gamma"]), "horizon": int(p["horizon"])})
    res = active_learning(job.task, setting_from_params(job.params), job.seed, train_config(job))
    metrics = _loop_metrics(res)
    metrics["gamma"] = float(job.params["gamma"])
    metrics["horizon"] = int(job.params["horizon"])
    return _evaluate(job, res, metrics)


def _manual_job(job: Job) -> dict[str, Any]:
    cfg = train_config(job)
    if job.needs:  # a twin of a Table 1 job (aril.runner.twins)
        return twin_record(job, {"proposals": 0})
    if job.method == "pl":
        res = passive_learning(job.task, job.params["n_demos"], job.seed, cfg, with_dynamics=False)
    elif job.method == "manual_al" or job.method.startswith("manual_al_rollout"):
        res = manual_active_learning(job.task, setting_from_params(job.params), job.seed, cfg)
    else:
        raise ValueError(f"unknown manual_al method {job.method!r}")
    metrics = _loop_metrics(res)
    metrics["proposals"] = res.stats.instances_tried - res.stats.passive_demos
    return _evaluate(job, res, metrics)


def _fp_estimators(horizons: list[int]) -> dict[str, tuple[str, dict[str, Any]]]:
    out: dict[str, tuple[str, dict[str, Any]]] = {}
    for t in horizons:
        out[f"dae_T{t}"] = ("dae", {}) if t == 0 else ("dae_rollout", {"horizon": t})
    out["mc_dropout"] = ("mc_dropout", {})
    out["ensemble"] = ("ensemble", {})
    return out


def _failure_job(job: Job) -> dict[str, Any]:
    """Section 4.2: train on N demos, run the policy on M test instances under every
    estimator, note the first alarm, and let each episode finish for its true outcome.

    The policy that acts is the same for every estimator (the bundle's main policy), so the
    episodes are run once and each estimator scores the states the policy visited: exactly
    what an online monitor that never stops the episode would have seen.
    """
    p = job.params
    t0 = time.perf_counter()
    cfg = train_config(job, train_mc_dropout=True, train_ensemble=True)
    res = passive_learning(job.task, p["n_demos"], job.seed, cfg)
    calib = Calibration.from_dataset(
        collect(job.task, p["calibration_demos"], job.seed, stream=CALIBRATION_STREAM)
    )
    ev = evaluate_policy(res.bundle, job.task, p["m_test"], keep_states=True)
    t_eval = time.perf_counter()
    failed = ~ev.success
    estimators: dict[str, Any] = {}
    for method, (name, params) in _fp_estimators(list(p["horizons"])).items():
        if method not in FP_ESTIMATORS:
            continue
        gates = [
            Gate(name, params, "multiple", {"k": p["k"]}),
            Gate(name, params, "quantile", {"alpha": p["alpha"]}),
            Gate(name, params, "quantile_episode", {"alpha": p["alpha"]}),
        ]
        # One estimator scores the episodes and then sets every gate's threshold, in this
        # order: a stochastic estimator (dropout) draws its masks from one stream.
        est = make_estimator(name, res.bundle, **params)
        scores = [est.score(s) for s in ev.states]
        peaks = np.array([float(np.max(u)) for u in scores])
        rules: dict[str, Any] = {}
        for gate in gates:
            thr = make_threshold(gate.rule, res.bundle, est, calib, **gate.rule_params)
            alarm_steps = [_first_above(u, thr.value) for u in scores]
            fp = failure_prediction(alarm_steps, failed, scores=peaks)
            fp.update({"threshold": thr.value, **thr.params})
            if thr.rule != "multiple":
                fp["realised_alpha"] = thr.params["realised_rate"]
            rules[thr.rule] = fp
        estimators[method] = {
            "estimator": name,
            "horizon": params.get("horizon", 0) if name.startswith("dae") else None,
            "n_episodes": ev.episodes,
            "failure_rate": float(failed.mean()),
            "auroc": rules["multiple"].get("auroc"),
            "rules": rules,
            "traces": _traces(scores, ev.success, rules["multiple"]["threshold"]),
        }
    return {
        "metrics": {
            "test_success": ev.success_rate,
            "n_episodes": ev.episodes,
            "failure_rate": float(failed.mean()),
            "n_demos": res.stats.demos,
            "estimators": estimators,
        },
        "config": {"train": cfg.to_dict(), "params": dict(p)},
        "timings": {
            "train_s": res.stats.train_s,
            "eval_s": ev.seconds,
            "score_s": time.perf_counter() - t_eval,
            "total_s": time.perf_counter() - t0,
            "physics_steps": res.stats.physics_steps + int(ev.physics_steps),
        },
    }


def _first_above(u: np.ndarray, threshold: float) -> int | None:
    over = np.flatnonzero(alarms(u, threshold))
    return int(over[0]) if over.size else None


def _traces(scores: list[np.ndarray], success: np.ndarray, threshold: float) -> list[dict]:
    out = []
    for outcome in (True, False):
        idx = [i for i in range(len(scores)) if bool(success[i]) == outcome]
        for i in idx[:TRACES_PER_OUTCOME]:
            out.append(
                {
                    "uncertainty": [float(x) for x in scores[i]],
                    "threshold": float(threshold),
                    "alarm_step": _first_above(scores[i], threshold),
                    "success": bool(success[i]),
                }
            )
    return out


def _media_job(job: Job) -> dict[str, Any]:
    """A picture of a failure the monitor caught, for the report: the first test instance
    that the policy, run on alone, fails, and on which the gate alarmed at step 1 or later.
    The PNG travels in the record (base64), so the report needs nothing but the records."""
    # The renderer (EGL, imageio, Pillow) loads only in the job that draws.
    from aril.render import failure_strip, png_bytes

    p = job.params
    res = passive_learning(job.task, p["n_demos"], job.seed, train_config(job))
    w, h = p["tile"]
    t0 = time.perf_counter()
    try:
        image, info = failure_strip(
            res.bundle,
            seed=0,
            search=p["m_test"],
            n_frames=p["frames"],
            gate=Gate.from_dict(p["gate"]),
            width=w,
            height=h,
        )
        png: str | None = base64.b64encode(png_bytes(image)).decode("ascii")
    except RuntimeError as e:  # no caught failure among the test instances: say so
        info, png = {"none": str(e)}, None
    return {
        "metrics": {"strip_png_b64": png, "strip": info},
        "config": {"train": res.bundle.config.to_dict(), "params": dict(p)},
        "timings": {
            "train_s": res.stats.train_s,
            "render_s": time.perf_counter() - t0,
            "physics_steps": res.stats.physics_steps,
        },
    }


_JOB_FUNCTIONS = {
    "table1": _table1_job,
    "ablation": _table1_job,
    "gamma_sweep": _gamma_job,
    "failure_prediction": _failure_job,
    "failure_protocol": failure_protocol_job,
    "manual_al": _manual_job,
    "media": _media_job,
    "gates": gates_experiment.run,
    "gate_choice": gate_choice.run,
    "curves": curves.run,
    "tune_gate": gate_choice.run,  # aril tune-gate: the same kind of job, one task's grid
}
