"""``aril bench``: the pieces at tiny sizes, and the ``--quick --json`` command end to end.

Only that the measurements run and report sane, positive numbers is checked here; the
performance targets are measured with ``aril bench`` itself, never in timed tests.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from aril import bench
from aril.cli import main
from aril.config import TrainConfig
from aril.data import collect
from aril.runner import Job, load_records, run_jobs
from aril.tasks import TASKS
from aril.train import fit

sys.path.insert(0, str(Path(__file__).parent))  # spawned workers get it too
import runner_jobs

FIELDS = (
    "bench",
    "env_step_us",
    "physics_step_us",
    "env_overhead_ratio",
    "monitor_us",
    "monitor_ratio",
    "retrain_s",
    "table1_seed_s",
    "physics_floor_ratio",
    "sweep_floor_ratio",
    "eval_step_ratio",
    "peak_rss_mib",
)


def test_summarize():
    s = bench.summarize([3.0, 1.0, 2.0, 10.0])
    assert s["median"] == 2.5 and s["min"] == 1.0 and s["max"] == 10.0 and s["n"] == 4
    assert s["q1"] <= s["median"] <= s["q3"]


@pytest.mark.parametrize("task", ["pick_and_place", "mw_push"])
def test_env_and_physics_timings_are_measured(task):
    """Every family times its own env (Task.step_timer): Fetch and Meta-World."""
    r = bench.measure_env(task, trials=1, steps=5)
    env, phys, lean = (r[k]["median"] for k in ("env_step_us", "physics_step_us", "lean_step_us"))
    # Timings only: how they compare is the benchmark's to report, not a test's to assert
    # (a loaded machine reorders them).
    assert phys > 0 and env > 0 and lean > 0
    assert r["physics_step_us"]["n"] == r["env_step_us"]["n"] == 1


def test_monitor_and_eval_measurements():
    cfg = TrainConfig.for_task(
        "pick_and_place",
        policy_steps=30,
        dae_steps=30,
        dynamics_steps=30,
        train_mc_dropout=True,
        train_ensemble=True,
    )
    b = fit(collect("pick_and_place", 4, seed=0), cfg)
    mon = bench.measure_monitor(b, trials=1, calls=5)
    assert set(bench.ESTIMATORS) <= set(mon)
    for key in bench.ESTIMATORS:
        assert mon[key]["monitor_us"]["median"] > 0 and mon[key]["score_us"]["median"] > 0
    ratio, details = bench.measure_eval(b, physics_us=500.0, trials=1, episodes=3)
    assert ratio["median"] > 0
    assert details["physics_us_per_step"]["median"] > 0
    assert details["monitor_us_per_step"]["median"] > 0


def test_probe_restores_what_it_wrapped():
    import mujoco

    from aril.monitor import Monitor

    before = (mujoco.mj_step, mujoco.mj_forward, Monitor.step_batch)
    with bench._Probe.standard() as probe:
        assert mujoco.mj_step is not before[0]
    assert (mujoco.mj_step, mujoco.mj_forward, Monitor.step_batch) == before
    assert set(probe.seconds) == {"physics", "mj_forward", "inference"}


def test_targets_and_table():
    result = {
        "bench": bench.machine_info() | {"mode": "quick", "seconds": 1.0},
        "env_step_us": {"pick_and_place": 900.0},
        "physics_step_us": {"pick_and_place": 600.0},
        "env_overhead_ratio": {"pick_and_place": 1.5},
        "monitor_us": {k: 30.0 for k in bench.ESTIMATORS} | {"dae_rollout": 90.0},
        "monitor_ratio": {k: 0.03 for k in bench.ESTIMATORS} | {"dae_rollout": 0.1},
        "retrain_s": 3.5,
        "eval_step_ratio": 1.1,
        "table1_seed_s": None,
        "physics_floor_ratio": None,
        "sweep_floor_ratio": 1.7,
        "peak_rss_mib": 700.0,
    }
    t = bench.check_targets(result)
    assert t["sweep_floor_ratio"] == {"limit": "<= 1.6", "value": 1.7, "met": False}
    assert t["monitor_ratio.dae"]["met"] is True
    assert t["retrain_s"]["met"] is False
    assert t["physics_floor_ratio"]["met"] is None
    assert t["monitor_us.dae_rollout < monitor_us.ensemble"]["met"] is False
    result["targets"] = t
    table = bench.format_table(result)
    assert "monitor_ratio[dae]" in table and "NOT met" in table and "not measured" in table


@pytest.mark.slow
def test_bench_quick_json(capsys):
    assert main(["bench", "--quick", "--json", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1  # one JSON object, on one line
    r = json.loads(out)
    for f in FIELDS:
        assert f in r, f
    assert r["bench"]["mode"] == "quick"
    assert r["table1_seed_s"] is None and r["physics_floor_ratio"] is None  # skipped
    assert r["sweep_floor_ratio"] is None
    for group in ("env_step_us", "physics_step_us", "env_overhead_ratio"):
        assert set(r[group]) == set(TASKS)  # every family's tasks, Meta-World's too
    assert set(r["monitor_us"]) == set(r["monitor_ratio"]) == set(bench.ESTIMATORS)
    numbers = [
        *r["env_step_us"].values(),
        *r["physics_step_us"].values(),
        *r["env_overhead_ratio"].values(),
        *r["monitor_us"].values(),
        *r["monitor_ratio"].values(),
        r["retrain_s"],
        r["eval_step_ratio"],
        r["peak_rss_mib"],
    ]
    assert all(isinstance(x, float) and np.isfinite(x) and x > 0 for x in numbers), numbers
    assert r["details"]["retrain_data"]["transitions"] >= bench.RETRAIN_TRANSITIONS


def test_bench_from_records(tmp_path, capsys):
    # Two finished jobs of a real run; the ratio is their wall time over their physics.
    jobs = [Job("table1", "pick_and_place", "pl", s, {"sleep": 0.05}) for s in range(2)]
    run_jobs(jobs, runner_jobs.with_physics, tmp_path, workers=1, progress=False)
    assert main(["bench", "--from-records", str(tmp_path), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    us = r["physics_step_us"]["pick_and_place"]
    assert 50 < us < 20_000
    wall = sum(rec["timings"]["runner_wall_s"] for rec in _records(tmp_path))
    assert r["sweep_floor_ratio"] == pytest.approx(wall / (2 * 1000 * us * 1e-6))
    assert r["jobs"] == 2 and r["skipped"] == []
    assert main(["bench", "--from-records", str(tmp_path / "none")]) == 2
    assert "no records under" in capsys.readouterr().err


def _records(out):
    return load_records(out)
