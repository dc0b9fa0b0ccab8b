"""``aril tune-gate``: choose a gate's constant for one task, on that task's validation stream.

For a user who will pay for tuning. The gate family (``--gate``, default the paper's 5-step
gate) runs active learning at the task's Table 1 ``al_rollout5`` setting (its N, gamma, mu
and attempt cap; ``--budget`` changes N) once per value of one rule parameter (``--values``)
and seed; PL runs at the same N and seeds. Every final policy is scored on validation
instances (never test). The choice is the value with the largest mean paired gain in
validation success over PL; the table, the choice and what it cost are printed (``--json``
for a machine). Records go to ``--out``, so a second call resumes and a larger grid reuses
the values already run.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

from aril.cli import gate_spec, non_negative_int, positive_int, print_json, task_name

EXPERIMENT = "tune_gate"
"""The experiment name of its jobs and records."""

DEFAULT_VALUES: dict[str, tuple[str, tuple[float, ...]]] = {
    "multiple": ("k", (1.1, 1.5, 2.0, 3.0, 6.0)),
    "thrifty": ("target_rate", (0.005, 0.01, 0.02, 0.05)),
    "attempt_rate": ("rate", (0.25, 0.5, 0.75)),
    "quantile": ("alpha", (0.01, 0.05, 0.1)),
    "quantile_episode": ("alpha", (0.01, 0.05, 0.1)),
}
"""Per rule: the parameter tuned and its default grid."""


def _values(text: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got {text!r}"
        ) from None
    if not vals:
        raise argparse.ArgumentTypeError(f"expected at least one value, got {text!r}")
    return vals


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``aril tune-gate``."""
    p = sub.add_parser(
        "tune-gate",
        help="choose a gate's constant for one task from a small grid, by AL success on the "
        "task's validation stream",
    )
    p.add_argument("--task", type=task_name, required=True, help="the task to tune for")
    p.add_argument(
        "--gate",
        type=gate_spec,
        default=gate_spec("dae_rollout:horizon=5/multiple:k=6"),
        metavar="SPEC",
        help="the gate family, ESTIMATOR[:k=v]/RULE[:k=v] (default: the paper's 5-step gate, "
        "dae_rollout:horizon=5/multiple:k=6); the tuned parameter's value in it is ignored",
    )
    p.add_argument("--param", help="the rule parameter to tune (default: the rule's own)")
    p.add_argument(
        "--values",
        type=_values,
        help="comma-separated values to try (default per rule: multiple k 1.1,1.5,2,3,6; "
        "thrifty target_rate 0.005,0.01,0.02,0.05; attempt_rate rate 0.25,0.5,0.75)",
    )
    p.add_argument("--seeds", type=positive_int, default=2, help="seeds per value (default 2)")
    p.add_argument(
        "--budget",
        type=positive_int,
        default=None,
        help="N, the demonstrations (default: Table 1's)",
    )
    p.add_argument("--preset", default="paper", help="whose Table 1 setting (default paper)")
    p.add_argument(
        "--episodes",
        type=positive_int,
        default=100,
        help="validation instances per run (default 100)",
    )
    p.add_argument("--workers", type=positive_int, default=None, help="parallel jobs")
    p.add_argument("--out", default=None, help="records go here (default results/tune-TASK)")
    p.add_argument("--dry-run", action="store_true", help="say what would run and its cost")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--first-seed", type=non_negative_int, default=0, help="first seed (default 0)")
    p.set_defaults(handler=main)


def tune_jobs(args: argparse.Namespace) -> tuple[list[Any], str, dict[float, str]]:
    """The jobs, the tuned parameter, and each value's method name."""
    # lazy: the job grid loads the tasks and the runner; `aril --help` needs neither
    from aril.data.demos import VALIDATION_STREAM  # lazy: loads the task registry
    from aril.experiments.gates import setting_params  # lazy: loads torch
    from aril.experiments.presets import get_preset  # lazy: loads the task registry
    from aril.runner.job import Job  # lazy: as above
    from aril.runner.results import retraining_params  # lazy: loads torch
    from aril.settings import ALSetting  # lazy: with the grid it builds

    gate = args.gate
    param, grid = DEFAULT_VALUES.get(gate.rule, (None, ()))
    param = args.param or param
    if param is None:
        raise ValueError(
            f"rule {gate.rule!r} has no default parameter to tune; give --param and --values"
        )
    values = args.values or grid
    if not values:
        raise ValueError(f"no values to try for {param!r}; give --values")
    sizes = get_preset(args.preset).sizes(args.task)
    if "al_rollout5" not in sizes.table1:
        raise ValueError(f"task {args.task!r} states no al_rollout5 setting in {args.preset!r}")
    base = sizes.table1["al_rollout5"]
    n = args.budget or base.n_demos
    common = {
        "preset": args.preset, "train": {}, "m_test": args.episodes,
        "eval_stream": VALIDATION_STREAM, **retraining_params(),
    }  # fmt: skip
    names = {v: f"{param}={v:g}" for v in values}
    jobs = []
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        jobs.append(Job(EXPERIMENT, args.task, "pl", seed, {**common, "n_demos": n}))
        for v in values:
            g = dataclasses.replace(gate, rule_params={**gate.rule_params, param: v})
            s = ALSetting(n, base.gamma, base.mu, g, attempt_cap=base.attempt_cap)
            params = {**common, **setting_params(s)}
            jobs.append(Job(EXPERIMENT, args.task, names[v].replace("=", "-"), seed, params))
    return jobs, param, names


def summarize(records: list[dict[str, Any]], names: dict[float, str]) -> dict[str, Any]:
    """The table (one row per value, paired with PL), the choice and the cost."""
    from aril.experiments.metrics import compare_paired  # lazy: only a finished run is summarised
    from aril.experiments.paired import paired_t_interval  # lazy: as above
    from aril.runner.plan import job_seconds  # lazy: loads the runner

    by: dict[str, dict[int, dict[str, Any]]] = {}
    cost = 0.0
    for r in records:
        by.setdefault(r["job"]["method"], {})[r["job"]["seed"]] = r["metrics"]
        cost += job_seconds(r) or 0.0
    pl = by.get("pl", {})
    rows = []
    for v, name in names.items():
        mine = by.get(name.replace("=", "-"), {})
        seeds = sorted(set(mine) & set(pl))
        if not seeds:
            continue
        a = [mine[s]["test_success"] for s in seeds]
        b = [pl[s]["test_success"] for s in seeds]
        d = paired_t_interval(a, b)
        c = compare_paired(a, b)
        rows.append({
            "value": v, "seeds": len(seeds), "validation_success": sum(a) / len(a),
            "gain_over_pl": d.mean, "low": d.low, "high": d.high, "wins": c.wins,
            "losses": c.losses,
            "labelled_steps": sum(mine[s]["labelled_steps"] for s in seeds) / len(seeds),
        })  # fmt: skip
    pl_rate = sum(x["test_success"] for x in pl.values()) / len(pl) if pl else None
    best = max(rows, key=lambda r: r["gain_over_pl"])["value"] if rows else None
    return {"rows": rows, "pl_validation_success": pl_rate, "choice": best, "job_s": cost}


def main(args: argparse.Namespace) -> int:
    from aril.experiments.grids import run_job  # lazy: loads torch and the envs
    from aril.runner.plan import plan_run  # lazy: loads the runner
    from aril.runner.run import default_workers, run_jobs  # lazy: as above

    try:
        jobs, param, names = tune_jobs(args)
    except ValueError as e:
        print(f"aril tune-gate: {e}", file=sys.stderr)
        return 2
    out = Path(args.out or f"results/tune-{args.task}")
    print(
        f"aril tune-gate: {len(jobs)} jobs ({args.task}, {args.gate.estimator}/{args.gate.rule}, "
        f"{param} in {', '.join(f'{v:g}' for v in names)}, {args.seeds} seeds) -> {out}",
        file=sys.stderr,
    )
    if args.dry_run:
        print("\n".join(plan_run(jobs, out).lines(args.workers or default_workers())))
        return 0
    t0 = time.perf_counter()
    records = run_jobs(jobs, run_job, out, workers=args.workers, progress=not args.no_progress)
    res = summarize(records, names)
    res.update(
        task=args.task, param=param, gate=args.gate.to_dict(), wall_s=time.perf_counter() - t0
    )
    if args.json:
        print_json(res)
        return 0
    pl = res["pl_validation_success"]
    print(f"{args.task}: PL validation success {pl:.3f}; {args.gate.estimator}/{args.gate.rule}")
    print(f"{param:>12} | seeds | validation success | gain over PL [95% CI] | W-L | labelled")
    for r in res["rows"]:
        print(
            f"{r['value']:>12g} | {r['seeds']:>5} | {r['validation_success']:>18.3f} | "
            f"{r['gain_over_pl']:+.3f} [{r['low']:+.3f}, {r['high']:+.3f}] | "
            f"{r['wins']}-{r['losses']} | {r['labelled_steps']:.0f}"
        )
    print(
        f"choice: {param} = {res['choice']:g} (largest mean gain over PL); cost: "
        f"{res['job_s'] / 60:.1f} min of job time, {res['wall_s'] / 60:.1f} min of wall time"
    )
    return 0


__all__ = ["DEFAULT_VALUES", "EXPERIMENT", "main", "register", "summarize", "tune_jobs"]
