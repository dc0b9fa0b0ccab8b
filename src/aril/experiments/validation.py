"""Every documented design choice, re-checked on the ``validation`` instance stream.

A default of aril that a docstring justifies with a measurement (the policy's cosine decay,
the stacking recipe, the expert gains, the DAE and dynamics budgets, the pick-and-place input
noise) is a :class:`Check` here: its candidates are trained side by side on the same
demonstrations (``passive`` stream, as PL's, and the same network seed) for several seeds,
and scored on instances of the ``validation`` stream, which is disjoint from the training,
calibration and test streams (:data:`aril.data.demos.STREAMS`). No check ever touches the test set.
Policy checks score test-style success on validation instances; the DAE check scores the
``dae`` estimator on expert demonstrations of validation instances (held-out error) and
against the same with the goal moved 7-15 cm outside the training range (AUROC); the
dynamics check is :func:`aril.learn.train.dynamics_error` on those held-out demonstrations.

At the default sizes the seven checks cost about 55 min of process time on a shared 2-core
machine, 31 of them the 2-cube recipe (36 policies); ``--quick`` runs a tiny version.

:func:`run_checks` writes one JSON record per check and ``summary.md``;
``aril validate-choices [--quick] --out DIR`` runs it. The committed records are in
``docs/results/validation/``.

Verdicts compare the documented default with each alternative, paired on seed:

- ``holds``: the default's mean is at least every alternative's, at every size;
- ``unclear``: an alternative's mean is higher somewhere, but the paired 95% interval of
  the difference includes 0;
- ``fails``: an alternative is better with a paired 95% interval that excludes 0.

This module reports; it never changes a default (the lead decides and re-runs what a change
affects).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from aril.data.demos import (
    VALIDATION_STREAM,
    DemoDataset,
    atomic_write_bytes,
    demonstrate,
    instance_seeds,
)
from aril.envs import make_env, sample_instance
from aril.experiments.metrics import compare_paired, mean_ci
from aril.gate.fitting import fit
from aril.gate.uncertainty import make_estimator, score_all
from aril.learn.config import TrainConfig
from aril.learn.train import dynamics_error
from aril.loop.evaluate import evaluate_policy
from aril.tasks.fetch.experts import PICK_GAIN, STACK_GAIN, pick_and_place_expert, stack2_expert
from aril.tasks.fetch.instances import TaskInstance
from aril.tasks.fetch.layout import GRIPPER_START_XYZ

DEMO_STREAM = "passive"
"""Demonstrations come from PL's stream, so seed ``s`` trains on PL seed ``s``'s instances."""

VERDICTS = ("holds", "unclear", "fails")
"""From best to worst; a check's verdict is the worst over its sizes and metrics."""


@dataclass(frozen=True)
class Candidate:
    """One value of a choice: config overrides, and the expert gain of its demonstrations."""

    name: str
    """Short label, e.g. ``"cosine"``."""
    overrides: dict[str, Any] = field(default_factory=dict)
    """:meth:`TrainConfig.replace` fields on top of the task's defaults."""
    gain: float | None = None
    """Expert gain of the demonstrations (``None``: the task's documented gain)."""


@dataclass(frozen=True)
class Check:
    """A documented choice and the candidates it is checked against."""

    name: str
    """Record name (``OUT/<name>.json``)."""
    task: str
    """Task it is checked on."""
    where: str
    """The code that documents the choice."""
    kind: str
    """``"policy"`` (validation success), ``"dae"`` or ``"dynamics"`` (held-out quality)."""
    default: str
    """Name of the candidate that is today's default."""
    candidates: tuple[Candidate, ...]
    """The default and its alternatives."""
    n_demos: tuple[int, ...]
    """Demonstration budgets N it is checked at."""


_PICK_DECAY = (
    Candidate("cosine", {"policy_lr_decay": True}),
    Candidate("constant", {"policy_lr_decay": False}),
)

CHECKS: tuple[Check, ...] = (
    # First the choices that Table 1 depends on.
    Check(
        "policy_lr_decay",
        "pick_and_place",
        "aril.learn.config.TrainConfig.policy_lr_decay",
        "policy",
        "cosine",
        _PICK_DECAY,
        (30, 60),
    ),
    Check(
        "stack2_recipe",
        "stack2",
        "aril.tasks.stack2 train_defaults (policy_input_noise, policy_steps)",
        "policy",
        "noise0.3_3000",
        (
            Candidate("noise0.3_3000", {"policy_input_noise": 0.3, "policy_steps": 3000}),
            Candidate("noise0.3_1000", {"policy_input_noise": 0.3, "policy_steps": 1000}),
            Candidate("plain_3000", {"policy_input_noise": 0.0, "policy_steps": 3000}),
            Candidate("plain_1000", {"policy_input_noise": 0.0, "policy_steps": 1000}),
        ),
        (100, 200, 300),
    ),
    Check(
        "stack2_expert_gain",
        "stack2",
        "aril.tasks.fetch.experts.STACK_GAIN",
        "policy",
        f"gain{STACK_GAIN:g}",
        (Candidate(f"gain{STACK_GAIN:g}"), Candidate(f"gain{PICK_GAIN:g}", gain=PICK_GAIN)),
        (200,),
    ),
    Check(
        "pick_expert_gain",
        "pick_and_place",
        "aril.tasks.fetch.experts.PICK_GAIN",
        "policy",
        f"gain{PICK_GAIN:g}",
        (Candidate(f"gain{PICK_GAIN:g}"), Candidate(f"gain{STACK_GAIN:g}", gain=STACK_GAIN)),
        (60,),
    ),
    Check(
        "pick_input_noise",
        "pick_and_place",
        "aril.learn.config.TrainConfig.policy_input_noise",
        "policy",
        "noise0",
        (
            Candidate("noise0", {"policy_input_noise": 0.0}),
            Candidate("noise0.3", {"policy_input_noise": 0.3}),
        ),
        (60,),
    ),
    Check(
        "dae_budget",
        "pick_and_place",
        "aril.learn.config.TrainConfig.dae_batch (dae_steps, dae_lr)",
        "dae",
        "600x1024_lr1e-2",
        (
            Candidate("600x1024_lr1e-2", {"dae_steps": 600, "dae_batch": 1024, "dae_lr": 1e-2}),
            Candidate("1000x512_lr3e-3", {"dae_steps": 1000, "dae_batch": 512, "dae_lr": 3e-3}),
        ),
        (60, 330),
    ),
    Check(
        "dynamics_lr_decay",
        "pick_and_place",
        "aril.learn.config.TrainConfig.dynamics_lr_decay",
        "dynamics",
        "constant",
        (
            Candidate("constant", {"dynamics_lr_decay": False}),
            Candidate("cosine", {"dynamics_lr_decay": True}),
        ),
        (60,),
    ),
)
"""Every check, in the order :func:`run_checks` runs them."""

SIZES: dict[str, dict[str, int]] = {
    # seeds, validation instances (policy checks) and held-out demonstrations (dae, dynamics)
    "default": {
        "pick_and_place_seeds": 5,
        "stack2_seeds": 3,
        "pick_and_place_instances": 100,
        "stack2_instances": 60,
        "heldout_demos": 50,
        "shifted_demos": 20,
    },
    "quick": {
        "pick_and_place_seeds": 1,
        "stack2_seeds": 1,
        "pick_and_place_instances": 4,
        "stack2_instances": 2,
        "heldout_demos": 4,
        "shifted_demos": 3,
    },
}
"""Run sizes; ``quick`` is for tests (it also divides every N by 10, see :func:`_n_for`)."""

_EXPERTS: dict[str, Callable[..., np.ndarray]] = {
    "pick_and_place": pick_and_place_expert,
    "stack2": stack2_expert,
}


def get_check(name: str) -> Check:
    """The check called ``name``; an unknown name gets an error listing the valid ones."""
    for c in CHECKS:
        if c.name == name:
            return c
    raise ValueError(f"unknown check {name!r}; valid checks: {', '.join(c.name for c in CHECKS)}")


def _n_for(n: int, quick: bool) -> int:
    return max(2, n // 10) if quick else n


def _seed_iter(seed: int, stream: str) -> Iterator[int]:
    # The same endless sequence as aril.loop.algorithms' instance streams (prefix of
    # instance_seeds).
    n = 4096
    start = 0
    while True:
        seeds = instance_seeds(seed, n, stream)
        yield from seeds[start:]
        start, n = n, 2 * n


class _Cache:
    """Demonstrations and results shared by checks of one run (e.g. PL's default recipe)."""

    def __init__(self) -> None:
        self.demos: dict[tuple[str, int, float | None], dict[str, Any]] = {}
        self.results: dict[str, Any] = {}

    def demos_for(self, task: str, seed: int, gain: float | None, n: int) -> DemoDataset:
        """The first ``n`` successful demonstrations of ``seed`` (collected once)."""
        key = (task, seed, gain)
        got = self.demos.setdefault(
            key, {"trajs": [], "failed": 0, "seeds": _seed_iter(seed, DEMO_STREAM)}
        )
        expert = _EXPERTS[task] if gain is None else partial(_EXPERTS[task], gain=gain)
        env = None
        while len(got["trajs"]) < n:
            env = env or make_env(task)
            env.reset(options={"instance": sample_instance(task, next(got["seeds"]))})
            tr = demonstrate(env, expert, source="passive")
            if tr is None or not tr.success:
                got["failed"] += 1
                if got["failed"] > 10 + 2 * n:
                    raise RuntimeError(f"the {task} expert (gain {gain}) keeps failing")
                continue
            got["trajs"].append(tr)
        return DemoDataset(task, got["trajs"][:n], {})


def _policy_metrics(
    check: Check, cand: Candidate, n: int, seed: int, m: int, cache: _Cache
) -> dict[str, float]:
    ds = cache.demos_for(check.task, seed, cand.gain, n)
    cfg = TrainConfig.for_task(check.task, seed=seed, **cand.overrides)
    key = json.dumps([check.task, n, seed, m, cand.gain, cfg.to_dict()], sort_keys=True)
    if key not in cache.results:
        bundle = fit(ds, cfg, with_dynamics=False)
        ev = evaluate_policy(bundle, check.task, m, seed=0, stream=VALIDATION_STREAM)
        got = cache.demos[(check.task, seed, cand.gain)]
        cache.results[key] = {
            # expert_failures: failed expert demonstrations discarded so far for this seed
            # and gain (while collecting up to the largest N asked for yet).
            "success": ev.success_rate,
            "demo_steps": float(np.mean([len(t) for t in ds.trajectories])),
            "expert_failures": got["failed"],
        }
    return cache.results[key]


def _expert_states(task: str, instances: Sequence[TaskInstance]) -> np.ndarray:
    env, expert = make_env(task), _EXPERTS[task]
    out = []
    for inst in instances:
        env.reset(options={"instance": inst})
        tr = demonstrate(env, expert)
        if tr is not None:
            out.append(tr.states)
    return np.concatenate(out)


def _heldout(task: str, sizes: dict[str, int], cache: _Cache) -> dict[str, Any]:
    """Held-out expert demonstrations on validation instances, and goal-shifted states."""
    if "heldout" not in cache.results:
        seeds = instance_seeds(
            0, sizes["heldout_demos"] + sizes["shifted_demos"], VALIDATION_STREAM
        )
        base = [sample_instance(task, s) for s in seeds]
        held = base[: sizes["heldout_demos"]]
        env, trajs = make_env(task), []
        for inst in held:
            env.reset(options={"instance": inst})
            tr = demonstrate(env, _EXPERTS[task])
            if tr is not None and tr.success:
                trajs.append(tr)
        rng = np.random.default_rng(0)
        shifted = []
        for b in base[sizes["heldout_demos"] :]:
            # The goal 0.22-0.30 m from the gripper start along y: 7-15 cm outside the
            # training range, still on the table (as in tests/test_uncertainty.py).
            goal = b.goal.copy()
            goal[1] = GRIPPER_START_XYZ[1] + rng.choice([-1.0, 1.0]) * rng.uniform(0.22, 0.30)
            shifted.append(TaskInstance(task, b.cube_xy, goal, b.gripper_actions))
        cache.results["heldout"] = {
            "trajs": trajs,
            "states": np.concatenate([t.states for t in trajs]),
            "shifted": _expert_states(task, shifted),
        }
    return cache.results["heldout"]


def _auroc(neg: np.ndarray, pos: np.ndarray) -> float:
    # P(shifted score > held-out score), ties half (Mann-Whitney U / (n_neg n_pos)).
    neg = np.sort(neg)
    lo = np.searchsorted(neg, pos, side="left")
    hi = np.searchsorted(neg, pos, side="right")
    return float(np.mean((lo + hi) / 2.0) / len(neg))


def _dae_metrics(
    check: Check, cand: Candidate, n: int, seed: int, sizes: dict[str, int], cache: _Cache
) -> dict[str, float]:
    ds = cache.demos_for(check.task, seed, cand.gain, n)
    # The DAE's weights come from their own seed stream, so a 1-step policy changes none of
    # them; it only saves the policy's training time.
    cfg = TrainConfig.for_task(check.task, seed=seed, policy_steps=1, **cand.overrides)
    bundle = fit(ds, cfg, with_dynamics=False)
    ho = _heldout(check.task, sizes, cache)
    est = make_estimator("dae", bundle)
    held = score_all(est, ho["states"])
    return {
        "heldout_error": float(np.mean(held)),
        "goal_shift_auroc": _auroc(held, score_all(est, ho["shifted"])),
        "train_seconds": float(bundle.info["seconds"]["dae"]),
    }


def _dynamics_metrics(
    check: Check, cand: Candidate, n: int, seed: int, sizes: dict[str, int], cache: _Cache
) -> dict[str, float]:
    ds = cache.demos_for(check.task, seed, cand.gain, n)
    cfg = TrainConfig.for_task(check.task, seed=seed, policy_steps=1, dae_steps=1, **cand.overrides)
    bundle = fit(ds, cfg, with_dynamics=True)
    err = dynamics_error(bundle, _heldout(check.task, sizes, cache)["trajs"], horizons=(1, 5))
    return {"one_step_mse": err[1]["model_mse"], "five_step_mse": err[5]["model_mse"]}


METRICS: dict[str, dict[str, int]] = {
    "policy": {"success": +1},
    "dae": {"heldout_error": -1, "goal_shift_auroc": +1},
    "dynamics": {"one_step_mse": -1, "five_step_mse": -1},
}
"""Each kind's metrics and their direction (+1: higher is better)."""


def _verdict(default: list[float], alt: list[float], sign: int) -> tuple[str, dict[str, Any]]:
    d = sign * (np.asarray(alt) - np.asarray(default))  # > 0: the alternative is better
    ci = mean_ci(d)
    pc = compare_paired(sign * np.asarray(default), sign * np.asarray(alt))
    stats = {
        "default_wins": pc.wins,
        "default_losses": pc.losses,
        "ties": pc.ties,
        "alt_minus_default": float(np.mean(np.asarray(alt) - np.asarray(default))),
        "ci95": None if ci.low is None else sorted([sign * ci.low, sign * ci.high]),
    }
    if ci.mean <= 0:
        return "holds", stats
    if ci.low is not None and ci.low > 0:
        return "fails", stats
    return "unclear", stats


def run_check(
    check: Check, quick: bool = False, cache: _Cache | None = None, progress: bool = True
) -> dict[str, Any]:
    """Run one check; returns its JSON-ready record."""
    cache = cache or _Cache()
    sizes = SIZES["quick" if quick else "default"]
    seeds = list(range(sizes[f"{check.task}_seeds"]))
    m = sizes[f"{check.task}_instances"]
    ns = [_n_for(n, quick) for n in check.n_demos]
    metrics = METRICS[check.kind]
    t0 = time.perf_counter()
    per: dict[str, dict[str, dict[str, list[float]]]] = {}
    total = len(ns) * len(seeds) * len(check.candidates)
    with tqdm(
        total=total,
        desc=f"validate {check.name}",
        unit="fit",
        disable=not progress,
        dynamic_ncols=True,
    ) as bar:
        for n in ns:
            per[str(n)] = {c.name: {k: [] for k in metrics} for c in check.candidates}
            for seed in seeds:
                for cand in check.candidates:
                    if check.kind == "policy":
                        got = _policy_metrics(check, cand, n, seed, m, cache)
                    elif check.kind == "dae":
                        got = _dae_metrics(check, cand, n, seed, sizes, cache)
                    else:
                        got = _dynamics_metrics(check, cand, n, seed, sizes, cache)
                    for k in metrics:
                        per[str(n)][cand.name][k].append(got[k])
                    for k, v in got.items():
                        if k not in metrics:
                            per[str(n)][cand.name].setdefault(k, []).append(v)
                    bar.update(1)
    comparisons: dict[str, Any] = {}
    verdict = "holds"
    for n in per:
        comparisons[n] = {}
        for cand in check.candidates:
            if cand.name == check.default:
                continue
            comparisons[n][cand.name] = {}
            for k, sign in metrics.items():
                v, stats = _verdict(per[n][check.default][k], per[n][cand.name][k], sign)
                stats["verdict"] = v
                comparisons[n][cand.name][k] = stats
                verdict = max(verdict, v, key=VERDICTS.index)
    return {
        "check": check.name,
        "task": check.task,
        "where": check.where,
        "kind": check.kind,
        "default": check.default,
        "candidates": [
            {"name": c.name, "overrides": c.overrides, "gain": c.gain} for c in check.candidates
        ],
        "n_demos": ns,
        "seeds": seeds,
        "stream": VALIDATION_STREAM,
        "validation_instances": m if check.kind == "policy" else None,
        "heldout_demos": None if check.kind == "policy" else sizes["heldout_demos"],
        "metrics": {k: ("higher" if s > 0 else "lower") + " is better" for k, s in metrics.items()},
        "results": {
            n: {
                c: {k: {"per_seed": v, "mean": float(np.mean(v))} for k, v in d.items()}
                for c, d in per[n].items()
            }
            for n in per
        },
        "comparisons": comparisons,
        "verdict": verdict,
        "quick": quick,
        "seconds": time.perf_counter() - t0,
    }


def summary_markdown(records: Sequence[dict[str, Any]]) -> str:
    """One table row per (check, N, candidate) with its mean metrics, and each verdict."""
    lines = [
        "# Design choices re-checked on the validation stream",
        "",
        "Produced by `aril validate-choices`. Means over seeds; each alternative is paired with "
        "the default on seed (W-L counts the seeds on which the default was better/worse; "
        "diff is alternative - default with its paired 95% interval).",
        "",
        "| check | task | N | candidate | " + "metric | mean | W-L vs default | diff [95% CI] |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in records:
        for n, cands in r["results"].items():
            for c, ms in cands.items():
                for k in r["metrics"]:
                    if c == r["default"]:
                        wl, diff = "(default)", ""
                    else:
                        s = r["comparisons"][n][c][k]
                        wl = f"{s['default_wins']}-{s['default_losses']}"
                        ci = s["ci95"]
                        diff = f"{s['alt_minus_default']:+.3f}" + (
                            "" if ci is None else f" [{ci[0]:+.3f}, {ci[1]:+.3f}]"
                        )
                    cells = [r["check"], r["task"], n, c, k, f"{ms[k]['mean']:.3f}", wl, diff]
                    lines.append("| " + " | ".join(map(str, cells)) + " |")
    lines += [
        "",
        "| check | where | default | seeds | verdict |",
        "| --- | --- | --- | --- | --- |",
    ]
    for r in records:
        cells = [r["check"], f"`{r['where']}`", r["default"], len(r["seeds"]), r["verdict"]]
        lines.append("| " + " | ".join(map(str, cells)) + " |")
    return "\n".join(lines) + "\n"


def run_checks(
    out: str | Path, names: Sequence[str] | None = None, quick: bool = False, progress: bool = True
) -> list[dict[str, Any]]:
    """Run the named checks (default: all, in :data:`CHECKS` order) into ``out``.

    Each check's record is written to ``out/<name>.json`` as soon as it is done; the
    summary covers every record in ``out`` (so checks run one at a time add up).
    """
    checks = list(CHECKS) if not names else [get_check(n) for n in names]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cache = _Cache()
    records = []
    for c in checks:
        rec = run_check(c, quick, cache, progress)
        atomic_write_bytes(out / f"{c.name}.json", (json.dumps(rec, indent=1) + "\n").encode())
        records.append(rec)
    write_summary(out)
    return records


def write_summary(out: str | Path) -> Path:
    """``out/summary.md`` from every check record in ``out`` (in :data:`CHECKS` order)."""
    out = Path(out)
    recs = [
        json.loads((out / f"{c.name}.json").read_text())
        for c in CHECKS
        if (out / f"{c.name}.json").exists()
    ]
    path = out / "summary.md"
    atomic_write_bytes(path, summary_markdown(recs).encode())
    return path


__all__ = [
    "CHECKS",
    "SIZES",
    "VALIDATION_STREAM",
    "VERDICTS",
    "Candidate",
    "Check",
    "get_check",
    "run_check",
    "run_checks",
    "summary_markdown",
    "write_summary",
]
