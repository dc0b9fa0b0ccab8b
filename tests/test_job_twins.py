"""Twins (:mod:`aril.runner.twins`): a gamma-sweep or manual-AL job that is a Table 1 job reads
that job's record, and the record equals what running the job itself gives."""

from __future__ import annotations

import dataclasses

import pytest

from aril.experiments.grids import jobs_for, run_job
from aril.experiments.presets import PAPER, get_preset
from aril.runner.job import Job
from aril.runner.records import load_records
from aril.runner.run import run_jobs
from aril.runner.twins import TWIN_FIELDS, table1_twin

SMOKE = get_preset("smoke")
OWN = {"gamma", "horizon", "warm_retrains", "proposals"}
"""A twin's own fields (the reports read ``gamma``, ``horizon`` and ``proposals``)."""


def _alone(job: Job) -> Job:
    """``job`` as it ran before twins: the same params, no needs."""
    return dataclasses.replace(job, needs=())


@pytest.fixture(scope="module")
def smoke_twins(tmp_path_factory):
    """The smoke gamma sweep and manual AL through the runner, and each twin run alone."""
    jobs = {j.key: j for e in ("gamma_sweep", "manual_al") for j in jobs_for(e, SMOKE)}
    twins = [j for j in jobs.values() if j.needs]
    assert {j.method for j in twins} == {"gamma0", "gamma0_rollout5", "pl"}
    out = tmp_path_factory.mktemp("twins")
    run_jobs([j for j in jobs.values() if j.needs or j.experiment == "table1"], run_job, out,
             workers=1, progress=False)  # fmt: skip
    records = {(r["job"]["experiment"], r["job"]["method"]): r for r in load_records(out)}
    alone = {(j.experiment, j.method): run_job(_alone(j)) for j in twins}
    return records, alone


def test_a_twin_record_is_what_running_the_job_gives(smoke_twins):
    records, alone = smoke_twins
    for key, own in alone.items():
        twin = records[key]
        assert twin["config"]["twin_of"].startswith("table1/pick_and_place/pl/seed-000@")
        m_twin, m_own = twin["metrics"], own["metrics"]
        assert m_twin["test_successes"] == m_own["test_successes"]
        for k in set(m_own) | set(m_twin):
            if k in TWIN_FIELDS and key[1] != "pl":
                assert k not in m_twin  # PL's train-set statistics are not the gate's
                continue
            assert m_twin.get(k) == m_own.get(k), (key, k)
        assert twin["config"]["train"] == own["config"]["train"]
        assert twin["timings"]["physics_steps"] == 0 < own["timings"]["physics_steps"]


def test_twins_at_the_paper_preset():
    gamma = jobs_for("gamma_sweep", PAPER)
    t1 = [j for j in gamma if j.experiment == "table1"]
    for j in gamma:
        if j.experiment != "gamma_sweep":
            continue
        g = j.params["gamma"]
        assert bool(j.needs) == (g in (0.0, 0.5)), j.job_id
        if g == 0.5:  # the same params as Table 1's job: al_dae or al_rollout5
            (src,) = [t for t in t1 if t.key == j.needs[0]]
            assert src.params == j.params
            assert src.method == ("al_rollout5" if j.params["horizon"] else "al_dae")
    # No twin where the params differ: another test size is another job.
    odd = dataclasses.replace(gamma[-1], needs=())
    odd = Job(odd.experiment, odd.task, odd.method, odd.seed, {**odd.params, "m_test": 7})
    assert table1_twin(odd, t1) is None


def test_the_dry_run_costs_twins_nothing(tmp_path):
    from aril.runner.plan import plan_run

    jobs = jobs_for("gamma_sweep", PAPER)
    plan = plan_run(jobs, tmp_path)
    assert plan.twins == 13 * 2 * 2 and plan.unestimated == len(jobs) - plan.twins
    assert "52 copy a Table 1 record (no cost)" in "\n".join(plan.lines(workers=2))
