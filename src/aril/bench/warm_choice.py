"""How ``TrainConfig.warm_start_fraction`` was chosen: AL with cold and warm-started
retrains, side by side, on the *validation* instance stream (never the test set).

Every candidate runs Table 1's AL settings (paper preset: N, gamma, mu and gate of each
task) on the same seeds, which are not Table 1's, and each final policy is evaluated on the
same validation instances. PL does not retrain, so it is the same under every candidate;
the comparison is AL's validation success and its training time.

Run it (resumable; records under ``OUT/records/warm_choice``)::

    python -m aril.bench.warm_choice --out results/warm-choice

and it prints the table that :attr:`aril.learn.config.TrainConfig.warm_start_fraction` quotes.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from aril.data.demos import VALIDATION_STREAM
from aril.experiments.grids import _setting_params
from aril.experiments.metrics import mean_ci
from aril.experiments.presets import PAPER
from aril.learn.config import TrainConfig
from aril.loop.algorithms import active_learning
from aril.loop.evaluate import evaluate_policy
from aril.runner.job import Job
from aril.runner.records import load_records
from aril.runner.results import setting_from_params
from aril.runner.run import run_jobs
from aril.settings import ALSetting

CANDIDATES: dict[str, tuple[tuple[float, bool], ...]] = {
    "pick_and_place": (
        (0.0, False),
        (0.1, True),
        (0.25, True),
        (0.5, True),
        (0.1, False),
        (0.25, False),
    ),
    "stack2": ((0.0, False), (0.25, True), (0.25, False)),
}
"""(warm-start fraction, warm final training) tried per task. 0 is the cold loop of
before; the first round of candidates also warm-started the final training, the second
keeps it cold."""

SEEDS = {"pick_and_place": range(100, 104), "stack2": range(100, 102)}
"""Experiment seeds (not Table 1's 0-24). Two cubes cost 6-20 times more per run (N = 200
to 300, 3000 policy steps): two seeds of its no-rollout setting, one of its 5-step one."""

ROLLOUT_SEEDS = {"stack2": 1}
"""Fewer seeds of a task's 5-step setting: the 2-cube one retrains 21 times (6 minutes a cold
run on a busy machine)."""

VALIDATION_EPISODES = {"pick_and_place": 200, "stack2": 100}
"""Validation instances each final policy is evaluated on (the same set for every job)."""


def grid(tasks: Sequence[str] = tuple(CANDIDATES)) -> list[Job]:
    """Every (task, Table 1 AL method, fraction, seed) job."""
    jobs = []
    for task in tasks:
        sizes = PAPER.sizes(task)
        for method, setting in sizes.table1.items():
            for f, warm_final in CANDIDATES[task]:
                seeds = SEEDS[task]
                if setting.horizon > 0:
                    seeds = seeds[: ROLLOUT_SEEDS.get(task, len(seeds))]
                for seed in seeds:
                    params = {
                        **_setting_params(setting),
                        "warm_start_fraction": f,
                        "m_validation": VALIDATION_EPISODES[task],
                    }
                    name = f"{method}-warm{f:g}"
                    if f > 0 and not warm_final:
                        # Stated only here: the first round's records (final warm) predate it.
                        params["warm_start_final"] = False
                        name += "-coldfinal"
                    jobs.append(Job("warm_choice", task, name, seed, params))
    return jobs


def run_job(job: Job) -> dict[str, Any]:
    """One AL run with the job's warm-start fraction, evaluated on validation instances."""
    p = job.params
    setting: ALSetting = setting_from_params(job.params)
    f = p["warm_start_fraction"]
    cfg = TrainConfig.for_task(
        job.task,
        seed=job.seed,
        warm_start_fraction=f,
        warm_start_final=p.get("warm_start_final", f > 0),
    )
    t0 = time.perf_counter()
    res = active_learning(job.task, setting, job.seed, cfg)
    ev = evaluate_policy(res.bundle, job.task, p["m_validation"], stream=VALIDATION_STREAM)
    return {
        "metrics": {
            "validation_success": ev.success_rate,
            "instances_tried": res.stats.instances_tried,
            "expert_steps": res.stats.expert_steps,
            "retrains": res.stats.retrains,
        },
        "config": {"train": cfg.to_dict(), "params": dict(p)},
        "timings": {
            "train_s": res.stats.train_s,
            "loop_s": res.stats.seconds,
            "job_s": time.perf_counter() - t0,
        },
    }


def summarize(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (task, method, fraction): mean validation success [95% CI], the mean paired
    difference to the cold run of the same seed, and the mean training time."""
    by: dict[tuple[str, str, float, str], dict[int, dict[str, Any]]] = {}
    for r in records:
        j = r["job"]
        base = j["method"].rsplit("-warm", 1)[0]
        f = j["params"]["warm_start_fraction"]
        final = "warm" if f > 0 and j["params"].get("warm_start_final", True) else "cold"
        by.setdefault((j["task"], base, f, final), {})[j["seed"]] = r
    rows = []
    for (task, method, f, final), recs in sorted(by.items()):
        cold = by.get((task, method, 0.0, "cold"), {})
        succ = [recs[s]["metrics"]["validation_success"] for s in sorted(recs)]
        diffs = [
            recs[s]["metrics"]["validation_success"] - cold[s]["metrics"]["validation_success"]
            for s in sorted(recs)
            if s in cold
        ]
        ci = mean_ci(succ)
        dci = mean_ci(diffs) if len(diffs) > 1 else None
        rows.append(
            {
                "task": task,
                "method": method,
                "fraction": f,
                "final": final,
                "seeds": len(recs),
                "success": ci.mean,
                "success_ci": [ci.low, ci.high],
                "diff_vs_cold": None if dci is None else dci.mean,
                "diff_ci": None if dci is None else [dci.low, dci.high],
                "train_s": float(np.mean([r["timings"]["train_s"] for r in recs.values()])),
            }
        )
    return rows


def _interval(ci: list[float | None]) -> str:
    return "" if ci[0] is None else f"[{ci[0]:.3f}, {ci[1]:.3f}]"


def format_rows(rows: list[dict[str, Any]]) -> str:
    """The summary as a markdown table."""
    out = [
        "| task | method | warm fraction | final training | seeds "
        "| validation success [95% CI] | minus cold [95% CI] | train s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        d = (
            "-"
            if r["diff_vs_cold"] is None
            else (f"{r['diff_vs_cold']:+.3f} [{r['diff_ci'][0]:+.3f}, {r['diff_ci'][1]:+.3f}]")
        )
        out.append(
            f"| {r['task']} | {r['method']} | {r['fraction']:g} | {r['final']} | {r['seeds']} | "
            f"{r['success']:.3f} {_interval(r['success_ci'])} | {d} | "
            f"{r['train_s']:.1f} |"
        )
    return "\n".join(out)


def table1_differences(records: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Table 1's AL - PL test-success differences, paired by seed, per task and method:
    the mean and its 95% t-interval over seeds (each AL method against the PL of its own N)."""
    pl: dict[tuple[str, int, int], float] = {}
    al: dict[tuple[str, str], dict[int, tuple[int, float]]] = {}
    for r in records:
        j = r["job"]
        if j["experiment"] != "table1":
            continue
        n, succ = j["params"]["n_demos"], r["metrics"]["test_success"]
        if j["method"] == "pl":
            pl[(j["task"], j["seed"], n)] = succ
        else:
            al.setdefault((j["task"], j["method"]), {})[j["seed"]] = (n, succ)
    out = {}
    for (task, method), seeds in sorted(al.items()):
        d = [
            succ - pl[(task, s, n)] for s, (n, succ) in sorted(seeds.items()) if (task, s, n) in pl
        ]
        ci = mean_ci(d)
        out[f"{task}/{method}"] = {
            "seeds": len(d),
            "mean": ci.mean,
            "ci": [ci.low, ci.high],
            "wins": sum(x > 0 for x in d),
            "losses": sum(x < 0 for x in d),
        }
    return out


def _diff(d: dict[str, Any]) -> str:
    lo, hi = d["ci"]
    ci = "" if lo is None else f" [{lo:+.3f}, {hi:+.3f}]"
    return f"{d['mean']:+.3f}{ci} ({d['wins']}-{d['losses']}, {d['seeds']} seeds)"


def compare_table1(old_dir: str, new_dir: str) -> str:
    """Whether each new AL - PL mean difference lies inside the old run's paired interval."""
    old = table1_differences(load_records(old_dir, "table1"))
    new = table1_differences(load_records(new_dir, "table1"))
    lines = [
        "| task/method | old AL - PL [95% CI] (W-L) | new AL - PL [95% CI] (W-L) "
        "| new inside old |",
        "|---|---|---|---|",
    ]
    for key in sorted(set(old) & set(new)):
        o, n = old[key], new[key]
        inside = o["ci"][0] is not None and o["ci"][0] <= n["mean"] <= o["ci"][1]
        lines.append(f"| {key} | {_diff(o)} | {_diff(n)} | {'yes' if inside else 'NO'} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", help="run directory (resumable)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--tasks", nargs="+", default=list(CANDIDATES), choices=list(CANDIDATES))
    ap.add_argument(
        "--compare",
        nargs=2,
        metavar=("OLD", "NEW"),
        help="instead, compare Table 1's paired AL - PL differences of two run directories",
    )
    args = ap.parse_args(argv)
    if args.compare:
        print(compare_table1(*args.compare))
        return 0
    if not args.out:
        ap.error("--out is required")
    # The longest jobs (the largest budgets N) first, so that the two workers finish together.
    jobs = sorted(grid(args.tasks), key=lambda j: -j.params["n_demos"])
    run_jobs(jobs, run_job, args.out, workers=args.workers)
    print(format_rows(summarize(load_records(args.out, "warm_choice"))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
