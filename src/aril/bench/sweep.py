"""``sweep_floor_ratio``: a whole sweep's wall time over the physics it ran.

For a set of finished job records (a bench's own small Table 1 grid, or any run directory
with ``aril bench --from-records DIR``), the ratio is

    sum of the jobs' wall times / sum over tasks of (physics steps x physics_step_us[task])

the same reading as ``physics_floor_ratio`` of one seed, over every job. ``physics_step_us``
is measured in the same invocation, per task found in the records (:mod:`aril.bench.env`).
For ``--from-records`` it is measured in CPU time (``time.thread_time``): the run being read
happened earlier, under whatever load it had, and the CPU time of ``mj_step`` is what a
busy machine inflates least (under a load of 9-11 on this 2-core VM, wall-clock timing read
8047 us and CPU time 994 us for a step that takes 484 us on a quiet machine: a shared VM's
CPU time is inflated too). The result states the load average; read it on a quiet machine.

A job's wall time is the runner's ``runner_wall_s`` (the job function's whole call in its
worker), else the job's own ``job_s``; its physics steps are its record's
``timings.physics_steps``. Records without both are listed as skipped, never guessed.

``sweep_compute_floor_ratio`` adds the training arithmetic floor of the jobs' retrains to
the denominator (:mod:`aril.bench.compute_floor`: GEMM time at each network's shapes,
measured now, the retrains' data sizes estimated from the records):

    sum of the jobs' wall times / (physics floor + training floor)

so that a sweep dominated by training is not read as overhead. ``sweep_floor_ratio`` stays
beside it. For ``--from-records`` the GEMMs are timed in CPU time too.
"""

from __future__ import annotations

import os
import time
from collections import defaultdict
from collections.abc import Sequence
from typing import Any

from aril.bench.compute_floor import GemmTimer, records_training_floor
from aril.bench.env import measure_env
from aril.runner.plan import job_seconds
from aril.runner.records import load_records
from aril.tasks import get_task


def record_cost(record: dict[str, Any]) -> tuple[float, int] | None:
    """``(wall seconds, physics steps)`` of one record, or ``None`` if it lacks either."""
    wall = job_seconds(record)
    steps = (record.get("timings") or {}).get("physics_steps")
    if wall is None or not isinstance(steps, int) or steps <= 0:
        return None
    return wall, int(steps)


def sweep_cost(
    records: list[dict[str, Any]],
    physics_us: dict[str, float],
    training_floor_s: Sequence[float | None] | None = None,
) -> dict[str, Any]:
    """The floor ratio of ``records`` given ``physics_step_us`` per task.

    Args:
        records: finished job records.
        physics_us: ``physics_step_us`` per task.
        training_floor_s: the training floor of each record (in the order of ``records``;
            ``None``: unknown, counted as 0 and listed), for the compute floor ratio.

    Returns:
        ``sweep_floor_ratio``, ``wall_s``, ``physics_floor_s``, ``jobs``, ``skipped`` (job
        ids without a cost), and the same three figures ``by_experiment``; with
        ``training_floor_s`` also ``sweep_compute_floor_ratio``, the total
        ``training_floor_s``, ``training_floor_unknown`` (job ids) and each experiment's
        ``compute_floor_ratio``.

    Raises:
        ValueError: no record has a cost, or a task has none in ``physics_us``.
    """
    tot = {"wall": 0.0, "floor": 0.0, "train": 0.0, "jobs": 0, "steps": 0}
    by_exp: dict[str, dict[str, float]] = defaultdict(
        lambda: {"wall": 0.0, "floor": 0.0, "train": 0.0}
    )
    skipped, unknown = [], []
    for i, r in enumerate(records):
        cost = record_cost(r)
        if cost is None:
            skipped.append(r.get("job_id", "?"))
            continue
        task = r["job"]["task"]
        if task not in physics_us:
            raise ValueError(f"no physics_step_us for task {task!r} of {r.get('job_id')}")
        wall, steps = cost
        floor = steps * physics_us[task] * 1e-6
        train = training_floor_s[i] if training_floor_s is not None else 0.0
        if train is None:
            unknown.append(r.get("job_id", "?"))
            train = 0.0
        tot["wall"] += wall
        tot["floor"] += floor
        tot["train"] += train
        tot["jobs"] += 1
        tot["steps"] += steps
        e = by_exp[r["job"]["experiment"]]
        e["wall"] += wall
        e["floor"] += floor
        e["train"] += train
    if tot["jobs"] == 0:
        raise ValueError("no record has both a wall time and physics steps")
    out = {
        "sweep_floor_ratio": tot["wall"] / tot["floor"],
        "wall_s": tot["wall"],
        "physics_floor_s": tot["floor"],
        "physics_steps": tot["steps"],
        "jobs": tot["jobs"],
        "skipped": skipped,
        "by_experiment": {
            k: {"wall_s": v["wall"], "physics_floor_s": v["floor"], "ratio": v["wall"] / v["floor"]}
            for k, v in sorted(by_exp.items())
        },
    }
    if training_floor_s is not None:
        out["training_floor_s"] = tot["train"]
        out["sweep_compute_floor_ratio"] = tot["wall"] / (tot["floor"] + tot["train"])
        out["training_floor_unknown"] = unknown
        for k, v in by_exp.items():
            e = out["by_experiment"][k]
            e.update(
                training_floor_s=v["train"],
                compute_floor_ratio=v["wall"] / (v["floor"] + v["train"]),
            )
    return out


def training_floors(
    records: list[dict[str, Any]], timer: GemmTimer | None = None
) -> list[float | None]:
    """The training floor of each record (:func:`aril.bench.compute_floor.
    records_training_floor`), in order; ``None`` where a record's training cannot be read."""
    floors = records_training_floor(records, timer or GemmTimer())
    return [None if f is None else f["training_floor_s"] for f in floors]


def physics_us_for(tasks: list[str], trials: int = 5, steps: int = 50) -> dict[str, float]:
    """Median ``physics_step_us`` of each task, measured now in CPU time (:func:`measure_env`)."""
    return {
        t: measure_env(t, trials, steps, clock=time.thread_time)["physics_step_us"]["median"]
        for t in tasks
    }


def from_records(out_dir: str | os.PathLike, trials: int = 5) -> dict[str, Any]:
    """``aril bench --from-records DIR``: the sweep floor ratio of a finished run.

    Raises:
        ValueError: ``out_dir`` has no records, or a record's task is not registered.
    """
    records = load_records(out_dir)
    if not records:
        raise ValueError(f"no records under {os.fspath(out_dir)}/records")
    tasks = sorted({r["job"]["task"] for r in records})
    for t in tasks:
        get_task(t)  # an unknown task (a plug-in not loaded) fails here, by name
    load = os.getloadavg()[0]
    phys = physics_us_for(tasks, trials)
    out = sweep_cost(records, phys, training_floors(records, GemmTimer(clock=time.thread_time)))
    out["physics_step_us"] = phys
    out["load_avg_1m"] = load
    out["cores"] = os.cpu_count()
    out["out_dir"] = os.fspath(out_dir)
    return out


__all__ = ["from_records", "physics_us_for", "record_cost", "sweep_cost", "training_floors"]
