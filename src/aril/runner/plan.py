"""What a run would do before it does it: ``aril <experiment> --dry-run``.

Counts the jobs that already have a valid record in the results directory (the runner skips
them) and the jobs left, and estimates the time left from the records already there: each
job left costs the mean job time of the finished jobs of its experiment, task and method.
A job with no such finished job gets no estimate, and the plan says how many those are. A
twin (:mod:`aril.runner.twins`) copies a record and costs nothing.
"""

from __future__ import annotations

import math
import os
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from aril.runner.job import Job
from aril.runner.records import record_path, valid_record_for
from aril.runner.twins import is_twin


def job_seconds(record: dict[str, Any]) -> float | None:
    """A record's wall time: the runner's ``runner_wall_s`` (the job function's whole call in
    its worker), else the job's own ``job_s``; ``None`` if it has neither (or not a finite
    number >= 0). The one reading of it: :mod:`aril.bench.sweep` uses it too."""
    t = record.get("timings") or {}
    for key in ("runner_wall_s", "job_s"):
        v = t.get(key) if isinstance(t, dict) else None
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0:
            return float(v)
    return None


@dataclass
class RunPlan:
    """The jobs of a run, split into done and left, with the time left estimated."""

    done: dict[str, int] = field(default_factory=dict)
    """Per experiment: jobs with a valid record."""
    total: dict[str, int] = field(default_factory=dict)
    """Per experiment: jobs in the grid."""
    left_job_s: float = 0.0
    """Estimated job seconds of the jobs left that have an estimate."""
    unestimated: int = 0
    """Jobs left with no finished job of the same experiment, task and method."""
    twins: int = 0
    """Jobs left that copy a Table 1 record (:mod:`aril.runner.twins`): estimated at 0 s."""

    @property
    def left(self) -> int:
        return sum(self.total.values()) - sum(self.done.values())

    def lines(self, workers: int) -> list[str]:
        """The plan as text, the time left spread over ``workers``."""
        out = [f"  {e}: {self.done[e]} of {self.total[e]} jobs have records" for e in self.total]
        if not self.left:
            out.append("  nothing to run: every job has a record")
            return out
        est = self.left - self.unestimated - self.twins
        text = f"  to run: {self.left} jobs"
        if est:
            hours = self.left_job_s / 3600
            text += (
                f"; {est} of them estimated at {hours:.1f} h of job time, about "
                f"{self.left_job_s / 60 / workers:.0f} min on {workers} worker(s) "
                "(the mean time of the finished jobs of the same experiment, task and method)"
            )
        if self.twins:
            text += f"; {self.twins} copy a Table 1 record (no cost)"
        if self.unestimated:
            text += f"; {self.unestimated} with no finished job to estimate from"
        out.append(text)
        return out


def finished_records(
    jobs: Sequence[Job], out_dir: str | os.PathLike
) -> list[dict[str, Any] | None]:
    """For each job, its valid record under ``out_dir`` (what the runner would skip), or
    ``None`` if it would run. Reads only; takes no lock."""
    return [valid_record_for(record_path(out_dir, j), j) for j in jobs]


def plan_run(jobs: Sequence[Job], out_dir: str | os.PathLike) -> RunPlan:
    """Which of ``jobs`` have records under ``out_dir``, and what the rest should cost."""
    records = finished_records(jobs, out_dir)
    times: dict[tuple[str, str, str], list[float]] = defaultdict(list)
    plan = RunPlan()
    for job, rec in zip(jobs, records, strict=True):
        plan.total[job.experiment] = plan.total.get(job.experiment, 0) + 1
        plan.done.setdefault(job.experiment, 0)
        if rec is not None:
            plan.done[job.experiment] += 1
            t = job_seconds(rec)
            if t is not None:
                times[(job.experiment, job.task, job.method)].append(t)
    for job, rec in zip(jobs, records, strict=True):
        if rec is not None:
            continue
        if is_twin(job):
            plan.twins += 1
            continue
        ts = times.get((job.experiment, job.task, job.method))
        if ts:
            plan.left_job_s += sum(ts) / len(ts)
        else:
            plan.unestimated += 1
    return plan


__all__ = ["RunPlan", "finished_records", "job_seconds", "plan_run"]
