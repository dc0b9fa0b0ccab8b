"""Write tests/data/pinned_deterministic.json: the pins of the deterministic kernel mode.

Run as ``ARIL_DETERMINISTIC=1 python scripts/pin_deterministic.py [--smoke]`` (the mode
must be on before numpy and torch load; ``--smoke`` re-pins only the smoke jobs, in
seconds). It records the SHA-256 of the tiny pinned fit of ``tests/test_fit.py``, the
smoke-preset Table 1 seed-0 PL and 5-step AL jobs of ``pick_and_place`` (the fast suite's
pins), and the quick-preset seed-0 jobs (PL; both AL methods with warm retrains as in
today's grid, and with cold retrains: the slow suite's), the same jobs
``tests/data/pinned_quick_table1_seed0.json`` pins for the default kernels of the Intel
machine that made it. Under the mode these are meant to be the same on every x86-64 CPU.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import aril  # first of aril: fixes the kernels before numpy and torch load
from aril.experiments.grids import jobs_for, run_job
from aril.experiments.presets import QUICK, SMOKE
from aril.runner.job import Job

ROOT = Path(__file__).resolve().parent.parent


def main() -> int:
    if not aril.kernels.active():
        print("set ARIL_DETERMINISTIC=1 first", file=sys.stderr)
        return 2
    sys.path.insert(0, str(ROOT / "tests"))
    import test_fit  # the pinned tiny fit lives with its test

    out = ROOT / "tests" / "data" / "pinned_deterministic.json"
    smoke_only = "--smoke" in sys.argv[1:]
    pins: dict = json.loads(out.read_text()) if smoke_only else {}
    pins["machine"] = aril.kernels.machine_info()
    pins["weights_sha256"] = test_fit.weights_sha256()
    # The smoke jobs (a few seconds each) are the fast suite's pins; the quick ones the slow.
    todo = [
        (f"smoke_{j.method}", j)
        for j in jobs_for("table1", SMOKE, ("pick_and_place",))
        if j.seed == 0 and j.method in ("pl", "al_rollout5")
    ]
    if not smoke_only:
        jobs = {j.method: j for j in jobs_for("table1", QUICK, ("pick_and_place",)) if j.seed == 0}
        todo.append(("pl", jobs["pl"]))
        for method in ("al_rollout5", "al_dae"):
            job = jobs[method]
            cold = {k: v for k, v in job.params.items() if k != "warm_start_fraction"}
            todo += [
                (f"{method}_warm", job),
                (method, Job(job.experiment, job.task, method, 0, cold)),
            ]
    for key, job in todo:
        t0 = time.perf_counter()
        rec = run_job(job)
        m = dict(rec["metrics"])
        pins[key] = {
            "params": job.params,
            "test_successes": m.pop("test_successes"),
            "metrics": m,
            "s": time.perf_counter() - t0,
        }
        print(f"{key}: {pins[key]['s']:.1f} s", file=sys.stderr)
    out.write_text(json.dumps(pins, indent=1) + "\n")
    print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
