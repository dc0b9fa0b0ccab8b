"""Choose a task's PL budget N on the validation stream (never on test), for any task.

The rule of the Meta-World tasks (``scripts/metaworld_sizes.py``): for N in the grid and
each seed, collect N expert demonstrations (the ``collect`` stream of that seed), train PL
at the task's default config and score it on EPISODES instances of the ``validation``
stream. The chosen N is the grid value whose mean success is nearest TARGET (0.675), the
middle of the 0.5-0.85 band where PL is clearly short of the expert, so that active
learning has room; ties go to the smaller N. Writes ``docs/results/validation/
sizes_<task>.json`` per task and prints the table. A plug-in task is loaded with
``--plugin``::

    python scripts/task_sizes.py gym_reacher --plugin examples/reacher_task.py
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import statistics
import sys
import time
from pathlib import Path

GRID = (1, 2, 3, 5, 10, 20, 40)
SEEDS = (0, 1)
EPISODES = 50
TARGET = 0.675
OUT = Path(__file__).resolve().parents[1] / "docs" / "results" / "validation"


def _one(args: tuple[str, int, int, tuple[str, ...]]) -> dict:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from aril import kernels
    from aril.data.demos import collect
    from aril.gate.fitting import fit
    from aril.learn.config import TrainConfig
    from aril.loop.evaluate import evaluate_policy
    from aril.tasks import load_plugin

    task, n, seed, plugins = args
    for p in plugins:
        load_plugin(p)
    t0 = time.perf_counter()
    ds = collect(task, n, seed=seed)
    bundle = fit(ds, TrainConfig.for_task(task, seed=seed))
    ev = evaluate_policy(bundle, task, EPISODES, seed=seed, stream="validation")
    return {
        "task": task,
        "n_demos": n,
        "seed": seed,
        "validation_success": ev.success_rate,
        "transitions": ds.n_transitions,
        "seconds": time.perf_counter() - t0,
        "machine": kernels.machine_info(),
    }


def measure(
    tasks: list[str], grid: list[int], plugins: tuple[str, ...] = (), workers: int = 2
) -> list[dict]:
    """PL's validation runs of ``tasks`` at every N of ``grid`` and seed, one row a run."""
    jobs = [(t, n, s, plugins) for t in tasks for n in grid for s in SEEDS]
    rows = []
    with mp.get_context("spawn").Pool(workers) as pool:
        for r in pool.imap_unordered(_one, jobs):
            rows.append(r)
            print(
                f"{r['task']:<24} N={r['n_demos']:<3} seed {r['seed']}: "
                f"{r['validation_success']:.2f} ({r['seconds']:.0f} s)",
                file=sys.stderr,
            )
    return rows


def choose(rows: list[dict], task: str, grid: list[int]) -> tuple[dict[int, float], int]:
    """``task``'s mean validation success at each N, and the N the rule chooses."""
    means = {
        n: statistics.fmean(
            r["validation_success"] for r in rows if r["task"] == task and r["n_demos"] == n
        )
        for n in grid
    }
    return means, min(grid, key=lambda n: (abs(means[n] - TARGET), n))


def rule(grid: list[int]) -> str:
    """The rule in words, as the size files record it."""
    return (
        f"N in {grid} whose mean validation success over seeds {list(SEEDS)} "
        f"({EPISODES} validation instances each) is nearest {TARGET}; ties to the smaller N"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("tasks", nargs="+", help="task names")
    ap.add_argument("--plugin", action="append", default=[], help="a plug-in task file")
    ap.add_argument("--grid", type=int, nargs="+", default=list(GRID), help="the Ns tried")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    plugins = tuple(str(Path(p).resolve()) for p in args.plugin)
    grid = sorted(set(args.grid))
    rows = measure(args.tasks, grid, plugins, args.workers)
    OUT.mkdir(parents=True, exist_ok=True)
    print("task | " + " | ".join(f"N={n}" for n in grid) + " | chosen")
    for task in args.tasks:
        means, chosen = choose(rows, task, grid)
        out = {
            "rule": rule(grid),
            "command": "python scripts/task_sizes.py " + " ".join(sys.argv[1:]),
            "mean_success": means,
            "chosen": chosen,
            "runs": sorted(
                (r for r in rows if r["task"] == task), key=lambda r: (r["n_demos"], r["seed"])
            ),
        }
        (OUT / f"sizes_{task}.json").write_text(json.dumps(out, indent=1) + "\n")
        print(f"{task} | " + " | ".join(f"{means[n]:.3f}" for n in grid) + f" | {chosen}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
