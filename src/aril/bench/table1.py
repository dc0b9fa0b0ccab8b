"""``table1_seed_s``, ``physics_floor_ratio``, ``sweep_floor_ratio``,
``compute_floor_ratio``, ``sweep_compute_floor_ratio`` and ``peak_rss_mib``: the first seeds
of 1-cube Table 1; seed 0's wall time split into physics, inference, training and the rest,
and the floor ratios of all of them (:mod:`aril.bench.sweep`). The compute floor ratios add
the training arithmetic floor of the jobs' retrains to the physics floor
(:mod:`aril.bench.compute_floor`; its GEMMs are timed in this process once the workers are
done)."""

from __future__ import annotations

import tempfile
import time
from typing import Any

from aril.bench.compute_floor import GemmTimer, records_training_floor
from aril.bench.sweep import sweep_cost
from aril.bench.timing import TASK, Probe, peak_rss_mib
from aril.experiments.grids import jobs_for, run_job
from aril.experiments.presets import PAPER
from aril.runner.job import Job
from aril.runner.run import run_jobs


def table1_probe_job(job: Job) -> dict[str, Any]:
    """A Table 1 job (:func:`aril.experiments.grids.run_job`) with the time breakdown added.

    Runs in a runner worker; its record's ``timings`` gain ``physics_s`` (inside
    ``mj_step``), ``mj_forward_s``, ``inference_s`` (inside the monitor) and the worker's
    ``peak_rss_mib`` so far.
    """
    with Probe.standard() as probe:
        t = time.perf_counter()
        out = dict(run_job(job))
        wall = time.perf_counter() - t
    timings = dict(out.get("timings", {}))
    timings.update(
        probe_wall_s=wall,
        physics_s=probe.seconds["physics"],
        mj_forward_s=probe.seconds["mj_forward"],
        inference_s=probe.seconds["inference"],
        monitor_steps=probe.calls["inference"],
        peak_rss_mib=peak_rss_mib(),
    )
    out["timings"] = timings
    return out


SWEEP_SEEDS = 3
"""Seeds of the bench's Table 1 sweep (``sweep_floor_ratio``): 9 jobs, seed 0 among them."""


def measure_table1_seed(
    physics_us: float,
    workers: int = 2,
    seeds: int = SWEEP_SEEDS,
    timer: GemmTimer | None = None,
) -> dict[str, Any]:
    """Seeds ``0 .. seeds-1`` of 1-cube Table 1 at the paper preset on ``workers`` workers.

    Args:
        physics_us: ``physics_step_us`` of the task, measured in the same invocation.
        workers: worker processes.
        seeds: seeds of the sweep.
        timer: GEMM times (shared with the retrain's compute floor, whose shapes recur).

    Returns:
        Seed 0's breakdown: per-job seconds, their sum (``wall``), physics, inference,
        training, other, physics steps, the physics floor ratio, the training floor of its
        retrains and the compute floor ratio, peak RSS and the jobs' test success; and
        ``sweep``: the floor ratios of every job of every seed
        (:func:`aril.bench.sweep.sweep_cost`).
    """
    jobs = [j for j in jobs_for("table1", PAPER, (TASK,)) if j.seed < seeds]
    with tempfile.TemporaryDirectory(prefix="aril-bench-") as tmp:
        t = time.perf_counter()
        records = run_jobs(jobs, table1_probe_job, tmp, workers=workers, progress=False)
        elapsed = time.perf_counter() - t
    floors = records_training_floor(records, timer or GemmTimer())
    train_floor = [None if f is None else f["training_floor_s"] for f in floors]
    sweep = sweep_cost(records, {TASK: physics_us}, train_floor)
    sweep.update(seeds=seeds, elapsed_s=elapsed)
    per_job = {}
    for r, f in ((r, f) for r, f in zip(records, floors, strict=True) if r["job"]["seed"] == 0):
        tm = r["timings"]
        per_job[r["job"]["method"]] = {
            "wall_s": tm["probe_wall_s"],
            "physics_s": tm["physics_s"],
            "inference_s": tm["inference_s"],
            "training_s": tm["train_s"],
            "training_floor_s": None if f is None else f["training_floor_s"],
            "training_floor_by_net": None if f is None else f["by_net"],
            "mj_forward_s": tm["mj_forward_s"],
            "eval_s": tm["eval_s"],
            "physics_steps": tm["physics_steps"],
            "monitor_steps": tm["monitor_steps"],
            "retrains": r["metrics"].get("retrains"),
            "test_success": r["metrics"].get("test_success"),
            "peak_rss_mib": tm["peak_rss_mib"],
        }
    tot = {k: sum(v[k] for v in per_job.values()) for k in ("wall_s", "physics_s", "inference_s")}
    training = sum(v["training_s"] for v in per_job.values())
    steps = sum(v["physics_steps"] for v in per_job.values())
    floor = steps * physics_us * 1e-6
    train_floor_s = sum(v["training_floor_s"] or 0.0 for v in per_job.values())
    return {
        "wall": tot["wall_s"],
        "physics": tot["physics_s"],
        "inference": tot["inference_s"],
        "training": training,
        "other": tot["wall_s"] - tot["physics_s"] - tot["inference_s"] - training,
        "mj_forward": sum(v["mj_forward_s"] for v in per_job.values()),
        "physics_steps": steps,
        "physics_floor_s": floor,
        "physics_floor_ratio": tot["wall_s"] / floor,
        "training_floor_s": train_floor_s,
        "compute_floor_s": floor + train_floor_s,
        "compute_floor_ratio": tot["wall_s"] / (floor + train_floor_s),
        "wall_over_own_physics": tot["wall_s"] / tot["physics_s"],
        "workers": workers,
        "sweep": sweep,
        "peak_rss_mib": max(v["peak_rss_mib"] for v in per_job.values()),
        "jobs": per_job,
    }
