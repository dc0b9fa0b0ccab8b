"""Jobs of one experiment that another experiment's job already computes: run once, read twice.

Some points of the gamma sweep and of manual AL are Table 1's jobs under another name:

- the gamma sweep at Table 1's gamma (0.5 at the paper's sizes) has the params of Table 1's
  ``al_dae`` or ``al_rollout5`` job of the same seed, exactly;
- the gamma sweep at gamma 0 runs no active round: its loop trains on the N passive
  demonstrations of the train stream, which are PL's, and its policy is PL's (each network
  trains from its own seed stream, so the DAE and dynamics model it adds change no policy
  weight). Its success, labelled steps and instances are PL's at the same N and test size;
- manual AL's PL has the params of Table 1's PL of the same seed, exactly.

Such a job is a *twin*: it needs the Table 1 job (:attr:`aril.runner.job.Job.needs`), the runner
runs that job first, and the twin's record is the Table 1 record's metrics under the twin's
name (:func:`twin_record`), its config's ``twin_of`` naming the source. A gamma-0 twin drops the
source's ``thresholds`` (PL's train-set statistics; the AL loop's gate never acts at gamma
0) and states ``warm_retrains`` 0. ``tests/test_job_twins.py`` checks, at the smoke sizes,
that a twin's record equals the record of running the job itself in every field the
reports read.
"""

from __future__ import annotations

from typing import Any

from aril.runner.job import Job
from aril.runner.needs import needed_records
from aril.runner.results import train_config

TWIN_FIELDS = ("thresholds",)
"""Metrics a gamma-0 twin does not copy from PL's record (see the module docstring)."""


TWIN_EXPERIMENTS = ("gamma_sweep", "manual_al")
"""The experiments whose jobs may be twins."""


def is_twin(job: Job) -> bool:
    """Whether ``job`` is a twin (its record is a copy of the Table 1 job it needs)."""
    return job.experiment in TWIN_EXPERIMENTS and bool(job.needs)


def table1_twin(job: Job, table1: list[Job]) -> Job | None:
    """The Table 1 job of ``table1`` that computes what ``job`` would (see the module
    docstring), or ``None``."""
    same_seed = [t for t in table1 if t.task == job.task and t.seed == job.seed]
    p = job.params
    if job.experiment == "gamma_sweep" and float(p.get("gamma", -1.0)) == 0.0:
        # PL's params (preset, train, N, test size) are the AL job's, less the loop's own.
        return next(
            (t for t in same_seed if t.method == "pl" and t.params.items() <= p.items()), None
        )
    return next((t for t in same_seed if t.params == p), None)


def with_twin(job: Job, table1: list[Job]) -> list[Job]:
    """``[job]``, or ``[its Table 1 twin, job needing it]`` when it has one."""
    twin = table1_twin(job, table1)
    if twin is None:
        return [job]
    return [twin, Job(job.experiment, job.task, job.method, job.seed, job.params, (twin.key,))]


def twin_record(job: Job, extra: dict[str, Any]) -> dict[str, Any]:
    """The record of a twin ``job``: its Table 1 source's metrics with ``extra`` (the twin's
    own fields, e.g. ``gamma``); its own train config and params, and ``twin_of`` (the source's
    job key), as its config; no loop or evaluation time of its own."""
    (src,) = needed_records(job)
    metrics = dict(src["metrics"])
    if src["job"]["method"] == "pl" and job.method != "pl":
        for k in TWIN_FIELDS:
            metrics.pop(k, None)
        metrics["warm_retrains"] = 0
    metrics.update(extra)
    # The twin's own training config (a gamma-0 twin states AL's warm-start fraction, which
    # its loop, with no retrain, never uses).
    config = {"train": train_config(job).to_dict(), "params": dict(job.params)}
    config["twin_of"] = job.needs[0]
    return {
        "metrics": metrics,
        "config": config,
        "timings": {"loop_s": 0.0, "train_s": 0.0, "eval_s": 0.0, "physics_steps": 0},
    }


__all__ = ["TWIN_EXPERIMENTS", "TWIN_FIELDS", "is_twin", "table1_twin", "twin_record", "with_twin"]
