"""Ablations of 1-cube autonomous AL at the paper preset, beside the paper run's records.

Each reruns the 25 Table 1 seeds of one AL method on ``pick_and_place`` (same seeds, same
passive demonstrations, same test set) with one knob changed, and pairs every seed with
the paper run's PL and unchanged AL:

- ``--method al_rollout5 --cap 40``: does AL with 5-step rollouts win through its alarms or
  through its cap fallbacks? A round that hits its attempt cap (10 attempts per
  demonstration needed) spends the rest of its budget on the tried instances with the
  highest peak uncertainty; a larger cap leaves more of the budget to alarms.
- ``--method al_dae --grace 1``: is AL without rollouts held back by alarms on the first
  state (after the random gripper start)? Alarms before step ``--grace`` are ignored.

::

    python scripts/ablation.py --method al_rollout5 --cap 40
    python scripts/ablation.py --method al_dae --grace 1

One JSON file per seed is written atomically under ``--out`` (default ``results/ablation``);
a re-run skips finished seeds.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from multiprocessing import get_context
from pathlib import Path

from aril.metrics import compare_paired

TASK = "pick_and_place"


def run_seed(args: tuple[int, str, int, int, str]) -> dict:
    seed, method, cap, grace, out = args
    import torch

    torch.set_num_threads(1)
    from aril.config import TrainConfig
    from aril.data import atomic_write_bytes
    from aril.evaluate import evaluate_policy
    from aril.loops import active_learning
    from aril.presets import PAPER

    path = Path(out) / f"{method}-cap{cap}-grace{grace}-seed{seed:03d}.json"
    if path.exists():
        return json.loads(path.read_text())
    t0 = time.perf_counter()
    setting = PAPER.table1[TASK][method]
    cfg = TrainConfig.for_task(TASK, seed=seed)
    res = active_learning(TASK, setting, seed, cfg, attempts_per_demo=cap, grace_steps=grace)
    ev = evaluate_policy(res.bundle, TASK, PAPER.test_instances[TASK])
    st = res.stats
    rec = {
        "seed": seed,
        "method": method,
        "cap": cap,
        "grace": grace,
        "test_success": ev.success_rate,
        "fallback_demos": st.fallback_demos,
        "cap_hits": st.cap_hits,
        "instances_tried": st.instances_tried,
        "expert_steps": st.expert_steps,
        "no_alarm_failed": st.no_alarm_failed,
        "takeover_steps": list(st.takeover_steps),
        "seconds": time.perf_counter() - t0,
    }
    atomic_write_bytes(path, json.dumps(rec).encode())
    return rec


def paper_success(records: Path, method: str) -> dict[int, float]:
    out = {}
    for f in (records / "records" / "table1" / TASK / method).glob("*.json"):
        r = json.loads(f.read_text())
        out[r["job"]["seed"]] = r["metrics"]["test_success"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", choices=("al_dae", "al_rollout5"), default="al_rollout5")
    ap.add_argument("--cap", type=int, default=10, help="attempts per demonstration needed")
    ap.add_argument("--grace", type=int, default=0, help="ignore alarms before this step")
    ap.add_argument("--seeds", type=int, default=25)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--paper-records", type=Path, default=Path("results/paper"))
    ap.add_argument("--out", type=Path, default=Path("results/ablation"))
    a = ap.parse_args()
    if a.cap < 1 or a.seeds < 1 or a.workers < 1:
        ap.error(f"--cap, --seeds and --workers must be >= 1, got {a.cap}, {a.seeds}, {a.workers}")
    if a.grace < 0:
        ap.error(f"--grace must be >= 0, got {a.grace}")
    a.out.mkdir(parents=True, exist_ok=True)
    jobs = [(s, a.method, a.cap, a.grace, str(a.out)) for s in range(a.seeds)]
    with get_context("spawn").Pool(a.workers) as pool:
        recs = sorted(pool.imap_unordered(run_seed, jobs), key=lambda r: r["seed"])
    base = paper_success(a.paper_records, a.method)
    label = f"cap {a.cap}, grace {a.grace}"
    pl = paper_success(a.paper_records, "pl")
    for r in recs:
        nan = float("nan")
        print(
            f"seed {r['seed']:2d}: {label} {r['test_success']:.3f}"
            f"  paper run {base.get(r['seed'], nan):.3f}  PL {pl.get(r['seed'], nan):.3f}"
            f"  fallbacks {r['fallback_demos']}  tried {r['instances_tried']}"
        )
    mean = statistics.fmean
    print(f"mean success: {label} {mean(r['test_success'] for r in recs):.3f}")
    print(
        f"mean fallbacks {mean(r['fallback_demos'] for r in recs):.2f}, instances tried "
        f"{mean(r['instances_tried'] for r in recs):.1f}, expert steps "
        f"{mean(r['expert_steps'] for r in recs):.0f}"
    )
    for name, other in ((f"the paper run's {a.method}", base), ("PL", pl)):
        paired = [(r["test_success"], other[r["seed"]]) for r in recs if r["seed"] in other]
        if paired:
            pc = compare_paired([x for x, _ in paired], [y for _, y in paired])
            print(f"{label} vs {name}: {pc.cell}, sign-test p={pc.p_value:.3g}")


if __name__ == "__main__":
    main()
