"""Choose each Meta-World task's PL budget N on the validation stream (never on test).

The rule of ``scripts/task_sizes.py`` on every built-in Meta-World task, over the grid
GRID: for N in the grid and each seed, collect N expert demonstrations, train PL at the
task's default config and score it on the ``validation`` stream; the chosen N is the grid
value whose mean success is nearest 0.675. Writes docs/results/validation/
metaworld_sizes.json (all six tasks in one file) and prints the table.

    python scripts/metaworld_sizes.py [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import sys

from task_sizes import OUT, choose, measure, rule

GRID = (1, 2, 3, 5, 10, 20, 40)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    from aril.tasks.metaworld.tasks import N_DEMOS

    grid = list(GRID)
    rows = measure(list(N_DEMOS), grid, workers=args.workers)
    table, chosen = {}, {}
    for task in N_DEMOS:
        table[task], chosen[task] = choose(rows, task, grid)
    out = {
        "rule": rule(grid),
        "mean_success": table,
        "chosen": chosen,
        "runs": sorted(rows, key=lambda r: (r["task"], r["n_demos"], r["seed"])),
    }
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "metaworld_sizes.json").write_text(json.dumps(out, indent=1) + "\n")
    print("task | " + " | ".join(f"N={n}" for n in grid) + " | chosen")
    for task, means in table.items():
        print(f"{task} | " + " | ".join(f"{means[n]:.3f}" for n in grid) + f" | {chosen[task]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
