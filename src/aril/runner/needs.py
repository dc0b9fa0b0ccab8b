"""Job dependencies: a job may name the jobs whose records it reads
(:attr:`aril.runner.job.Job.needs`).

The runner orders a grid so that every job runs after the jobs it needs
(:func:`dependency_order`), hands their records to the job's process (locally and on Ray),
and a job function reads them with :func:`needed_records`. A job whose need failed fails
with one line naming it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from aril.runner.job import Job


_INPUTS: dict[str, dict[str, Any]] = {}
"""The records of the running job's :attr:`Job.needs` (set by :func:`aril.runner.run._execute`)."""


def needed_records(job: Job) -> list[dict[str, Any]]:
    """The records of ``job.needs``, in that order: call it from inside a job function.

    Raises:
        ValueError: a record is missing: the job was not started by
            :func:`aril.runner.run.run_jobs`.
    """
    missing = [k for k in job.needs if k not in _INPUTS]
    if missing:
        raise ValueError(
            f"job {job.job_id} needs the record of {missing[0]}, which the runner did not "
            "hand over; run it with aril.runner.run.run_jobs in a grid that has that job"
        )
    return [_INPUTS[k] for k in job.needs]


def dependency_order(jobs: list[Job]) -> list[int]:
    """Job indices with every job after the jobs it needs (otherwise in grid order).

    Raises:
        ValueError: a job needs one that is not in the grid, or the needs form a cycle.
    """
    index = {j.key: i for i, j in enumerate(jobs)}
    for j in jobs:
        for k in j.needs:
            if k not in index:
                raise ValueError(
                    f"job {j.job_id} needs {k}, which is not in the grid; add that job"
                )
    order: list[int] = []
    state = [0] * len(jobs)  # 0 new, 1 on the path, 2 placed
    for start in range(len(jobs)):
        stack = [(start, iter(jobs[start].needs))]
        if state[start]:
            continue
        state[start] = 1
        while stack:
            i, it = stack[-1]
            k = next(it, None)
            if k is None:
                stack.pop()
                state[i] = 2
                order.append(i)
                continue
            d = index[k]
            if state[d] == 1:
                raise ValueError(f"jobs {jobs[i].job_id} and {jobs[d].job_id} need each other")
            if state[d] == 0:
                state[d] = 1
                stack.append((d, iter(jobs[d].needs)))
    return order


__all__ = ["dependency_order", "needed_records"]
