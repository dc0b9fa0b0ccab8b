"""Choose each Meta-World task's PL budget N on the validation stream (never on test).

For every built-in Meta-World task, N in GRID and SEEDS: collect N expert demonstrations
(the ``collect`` stream of that seed), train PL at the task's default config, and score it
on EPISODES instances of the ``validation`` stream. The chosen N is the grid value whose
mean success is nearest TARGET, the middle of the 0.5-0.85 band where PL is clearly short
of the expert, so that active learning has room. Writes
docs/results/validation/metaworld_sizes.json and prints the table.

    python scripts/metaworld_sizes.py [--workers 2]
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


def _one(args: tuple[str, int, int]) -> dict:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from aril import kernels
    from aril.data.demos import collect
    from aril.gate.fitting import fit
    from aril.learn.config import TrainConfig
    from aril.loop.evaluate import evaluate_policy

    task, n, seed = args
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    from aril.tasks.metaworld.tasks import N_DEMOS

    grid = [(t, n, s) for t in N_DEMOS for n in GRID for s in SEEDS]
    ctx = mp.get_context("spawn")
    with ctx.Pool(args.workers) as pool:
        rows = []
        for r in pool.imap_unordered(_one, grid):
            rows.append(r)
            print(
                f"{r['task']:<24} N={r['n_demos']:<3} seed {r['seed']}: "
                f"{r['validation_success']:.2f} ({r['seconds']:.0f} s)",
                file=sys.stderr,
            )
    chosen = {}
    table = {}
    for task in N_DEMOS:
        means = {
            n: statistics.fmean(
                r["validation_success"] for r in rows if r["task"] == task and r["n_demos"] == n
            )
            for n in GRID
        }
        table[task] = means
        chosen[task] = min(GRID, key=lambda n: (abs(means[n] - TARGET), n))
    out = {
        "rule": f"N in {list(GRID)} whose mean validation success over seeds {list(SEEDS)} "
        f"({EPISODES} validation instances each) is nearest {TARGET}; ties to the smaller N",
        "mean_success": table,
        "chosen": chosen,
        "runs": sorted(rows, key=lambda r: (r["task"], r["n_demos"], r["seed"])),
    }
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "metaworld_sizes.json").write_text(json.dumps(out, indent=1) + "\n")
    print("task | " + " | ".join(f"N={n}" for n in GRID) + " | chosen")
    for task, means in table.items():
        print(f"{task} | " + " | ".join(f"{means[n]:.3f}" for n in GRID) + f" | {chosen[task]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
