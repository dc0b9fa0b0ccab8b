"""Dummy job functions for the runner tests, importable by worker processes and Ray tasks.

The tests put this directory on ``sys.path`` (and ``PYTHONPATH`` for Ray workers). Run as a
script it starts a run of sleeping jobs, for the kill-and-resume and Ctrl-C tests::

    python tests/runner_jobs.py OUT_DIR N_JOBS SLEEP_S WORKERS
"""

from __future__ import annotations

import os
import sys
import time
from typing import Any

from aril.runner.job import Job
from aril.runner.run import run_jobs


def sleepy(job: Job) -> dict[str, Any]:
    """Sleep ``params["sleep"]`` seconds, then return metrics derived from the seed."""
    t0 = time.perf_counter()
    time.sleep(float(job.params.get("sleep", 0.0)))
    log = job.params.get("log")
    if log:
        # One line per execution, appended atomically (O_APPEND, one short write), so a test
        # can count how often each job really ran.
        fd = os.open(log, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, f"{job.job_id}\n".encode())
        finally:
            os.close(fd)
    return {
        "metrics": {
            "value": job.seed * 2 + 1,
            "square": float(job.seed) ** 2,
            "method": job.method,
        },
        "config": {"sleep": job.params.get("sleep", 0.0)},
        "timings": {"sleep_s": time.perf_counter() - t0},
    }


def flaky(job: Job) -> dict[str, Any]:
    """Like :func:`sleepy`, but raise for the seeds in ``params["fail"]`` and kill the worker
    process outright for the seeds in ``params["crash"]``."""
    if job.seed in job.params.get("fail", []):
        raise ValueError(f"seed {job.seed} is set to fail\nsecond line of the message")
    if job.seed in job.params.get("crash", []):
        os._exit(7)
    return sleepy(job)


def with_physics(job: Job) -> dict[str, Any]:
    """Like :func:`sleepy`, and say it ran 1000 physics steps (``aril bench --from-records``)."""
    out = sleepy(job)
    out["timings"]["physics_steps"] = 1000
    return out


def reader(job: Job) -> dict[str, Any]:
    """Sum the ``value`` metrics of the jobs it needs (:func:`aril.runner.needs.needed_records`),
    after sleeping ``params["sleep"]``; a job with no needs is a :func:`flaky` one."""
    from aril.runner.needs import needed_records

    if not job.needs:
        return flaky(job)
    time.sleep(float(job.params.get("sleep", 0.0)))
    recs = needed_records(job)
    return {
        "metrics": {
            "value": sum(r["metrics"]["value"] for r in recs),
            "read": [r["job_id"] for r in recs],
            "finished": [r["finished_at"] for r in recs],
        }
    }


def echo(job: Job) -> dict[str, Any]:
    """Return ``params["metrics"]`` as the metrics (synthetic records for the report tests)."""
    return {"metrics": job.params["metrics"], "timings": {"fake_s": 1.0}}


def threads(job: Job) -> dict[str, Any]:
    """Report the worker's thread settings, importing torch only now (as a job would)."""
    import torch

    from aril.runner.run import THREAD_ENV_VARS

    return {
        "metrics": {
            "env": {k: os.environ.get(k) for k in THREAD_ENV_VARS},
            "torch_threads": torch.get_num_threads(),
        }
    }


def sleepy_jobs(n: int, sleep: float, log: str | None = None) -> list[Job]:
    """``n`` jobs of :func:`sleepy`."""
    params: dict[str, Any] = {"sleep": sleep}
    if log:
        params["log"] = log
    return [Job("dummy", "task", "sleep", seed, params) for seed in range(n)]


if __name__ == "__main__":
    import runner_jobs  # by its module name, so the workers import the same functions

    out, n, sleep, workers = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
    log = sys.argv[5] if len(sys.argv) > 5 else None
    try:
        run_jobs(
            runner_jobs.sleepy_jobs(n, sleep, log),
            runner_jobs.sleepy,
            out,
            workers=workers,
            progress=False,
        )
    except KeyboardInterrupt:
        sys.exit(130)
