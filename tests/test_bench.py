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
from aril.bench import compute_floor as cf
from aril.bench.sweep import sweep_cost
from aril.cli import main
from aril.data.demos import collect
from aril.gate.fitting import fit
from aril.learn.config import TrainConfig
from aril.runner.job import Job
from aril.runner.records import load_records
from aril.runner.run import run_jobs
from aril.tasks import TASKS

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
    "compute_floor_ratio",
    "sweep_compute_floor_ratio",
    "gemm_gflops",
    "training_floor_ratio",
    "eval_step_ratio",
    "peak_rss_mib",
    "camera_frame_ms",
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

    from aril.gate.monitor import Monitor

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
        "compute_floor_ratio": None,
        "sweep_compute_floor_ratio": 1.2,
        "training_floor_ratio": {"policy": 1.9, "dae": 4.0, "dynamics": 1.5},
        "peak_rss_mib": 700.0,
        "camera_frame_ms": {"pick_and_place": 20.0, "mw_reach": 140.0},
    }
    t = bench.check_targets(result)
    assert t["camera_frame_ms.pick_and_place"]["met"] is True
    assert t["camera_frame_ms.mw_reach"] == {"limit": "<= 100", "value": 140.0, "met": False}
    assert t["camera_frame_ms.rs_lift"]["met"] is None
    assert t["sweep_floor_ratio"] == {"limit": "<= 1.6", "value": 1.7, "met": False}
    assert t["sweep_compute_floor_ratio"] == {"limit": "<= 1.3", "value": 1.2, "met": True}
    assert t["compute_floor_ratio"]["met"] is None
    assert t["training_floor_ratio.dae"] == {"limit": "<= 2", "value": 4.0, "met": False}
    assert t["training_floor_ratio.policy"]["met"] is True
    assert t["monitor_ratio.dae"]["met"] is True
    assert t["retrain_s"]["met"] is False
    assert t["physics_floor_ratio"]["met"] is None
    assert t["monitor_us.dae_rollout < monitor_us.ensemble"]["met"] is False
    result["targets"] = t
    floor = {"gemm_gflops": 10.0, "sizes": [31, 8, 8, 31], "batch": 1024, "ratio": 4.0}
    result["details"] = {"compute_floor": {"dae": floor | {"measured_s": 0.7, "floor_s": 0.175}}}
    table = bench.format_table(result)
    assert "monitor_ratio[dae]" in table and "NOT met" in table and "not measured" in table
    assert "gemm_gflops[dae]" in table and "31-8-8-31 x 1024" in table
    assert "training_floor_ratio[dae]" in table
    assert "camera_frame_ms[mw_reach]" in table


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
    assert r["compute_floor_ratio"] is None and r["sweep_compute_floor_ratio"] is None
    assert set(r["gemm_gflops"]) == set(r["training_floor_ratio"]) == {"policy", "dae", "dynamics"}
    for group in ("env_step_us", "physics_step_us", "env_overhead_ratio"):
        assert set(r[group]) == set(TASKS)  # every family's tasks, Meta-World's too
    assert set(r["monitor_us"]) == set(r["monitor_ratio"]) == set(bench.ESTIMATORS)
    assert set(r["camera_frame_ms"]) == set(bench.CAMERA_TASKS)
    assert all(f"camera_frame_ms.{t}" in r["targets"] for t in bench.CAMERA_TASKS)
    numbers = [
        *r["env_step_us"].values(),
        *r["physics_step_us"].values(),
        *r["env_overhead_ratio"].values(),
        *r["monitor_us"].values(),
        *r["monitor_ratio"].values(),
        r["retrain_s"],
        *r["gemm_gflops"].values(),
        *r["training_floor_ratio"].values(),
        r["eval_step_ratio"],
        r["peak_rss_mib"],
        *r["camera_frame_ms"].values(),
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
    # These jobs trained nothing: the training floor adds nothing to the physics floor.
    assert r["training_floor_s"] == 0.0 and r["training_floor_unknown"] == []
    assert r["sweep_compute_floor_ratio"] == pytest.approx(r["sweep_floor_ratio"])
    assert r["jobs"] == 2 and r["skipped"] == []
    assert main(["bench", "--from-records", str(tmp_path / "none")]) == 2
    assert "no records under" in capsys.readouterr().err


def _records(out):
    return load_records(out)


# --- compute floor ---------------------------------------------------------------------------


def test_gemm_flops_of_known_shapes():
    # A policy step, 31-128-128-4 at batch 256: no input grad for the first layer.
    g = cf.layer_gemms(256, [31, 128, 128, 4])
    assert [(x.kind, x.n_in, x.n_out) for x in g] == [
        ("forward", 31, 128),
        ("weight_grad", 31, 128),
        ("forward", 128, 128),
        ("weight_grad", 128, 128),
        ("input_grad", 128, 128),
        ("forward", 128, 4),
        ("weight_grad", 128, 4),
        ("input_grad", 128, 4),
    ]
    assert sum(x.flops for x in g) == 2 * 256 * (2 * 31 * 128 + 3 * 128 * 128 + 3 * 128 * 4)
    assert cf.Gemm("forward", 1024, 31, 8).flops == 2 * 1024 * 31 * 8
    assert cf.Gemm("input_grad", 4, 3, 2, members=5).flops == 5 * 2 * 4 * 3 * 2
    assert [x.kind for x in cf.layer_gemms(8, [3, 4, 5], trainable=False)] == ["forward"] * 2


def test_network_shapes_and_budgets():
    cfg = TrainConfig.for_task("pick_and_place")
    sizes = {n: cf.net_sizes(n, cfg, "pick_and_place") for n in ("policy", "dae", "dynamics")}
    assert sizes["policy"] == [31, *cfg.policy_hidden, 4]
    assert sizes["dae"] == [31, *cfg.dae_hidden, 31]
    assert sizes["dynamics"] == [28 + 4, *cfg.dynamics_hidden, 28]
    assert cf.net_budget("dae", cfg) == (cfg.dae_batch, cfg.dae_steps)
    assert cf.net_budget("dae", cfg, rows=500) == (500, cfg.dae_steps)
    assert cf.net_budget("ensemble", cfg, rows=5000) == (cfg.policy_batch, cfg.policy_steps)
    ens = cf.step_gemms("ensemble", cfg, "pick_and_place", 256)
    pol = cf.step_gemms("policy", cfg, "pick_and_place", 256)
    assert sum(g.flops for g in ens) == cfg.ensemble_size * sum(g.flops for g in pol)
    rnd = cf.step_gemms("rnd", cfg, "pick_and_place", 16)
    n_layers = len(cfg.rnd_hidden) + 1
    assert [g.kind for g in rnd].count("forward") == 2 * n_layers  # target and predictor


def _fast_timer():
    return cf.GemmTimer(repeats=1, min_repeat_s=1e-5)


def test_retrain_floor_fields_and_ratio():
    cfg = TrainConfig.for_task(
        "pick_and_place",
        dae_batch=64,
        policy_batch=32,
        dynamics_batch=32,
        policy_hidden=(16,),
        dynamics_hidden=(16,),
    )
    measured = {"policy": 1.0, "dae": 0.5, "dynamics": 2.0, "total": 4.0}
    out = cf.retrain_floor(cfg, "pick_and_place", 6000, measured, _fast_timer())
    assert set(out) == {"policy", "dae", "dynamics"}  # "total" is no network
    for net, f in out.items():
        assert f["floor_s"] > 0 and f["gemm_gflops"] > 0
        assert f["ratio"] == pytest.approx(measured[net] / f["floor_s"])
        assert f["floor_s"] == pytest.approx(f["steps"] * f["step_floor_us"] * 1e-6)
        assert sum(f["by_kind_us"].values()) == pytest.approx(f["step_floor_us"])
    assert out["dae"]["batch"] == 64 and out["dae"]["steps"] == cfg.dae_steps


def _loop_record(method, horizon, retrains=7, warm=5):
    cfg = TrainConfig.for_task("pick_and_place", warm_start_fraction=0.25)
    p = {"n_demos": 60, "m_test": 10}
    if method != "pl":
        p.update(gamma=0.5, mu=5, k=1.5, horizon=horizon)
    return {
        "job_id": f"table1/pick_and_place/{method}/seed-000",
        "job": {"experiment": "table1", "task": "pick_and_place", "method": method, "params": p},
        "metrics": {
            "retrains": retrains,
            "warm_retrains": warm,
            "n_demos": 60,
            "labelled_steps": 60 * 17,
        },
        "config": {"train": cfg.to_dict()},
        "timings": {"runner_wall_s": 100.0, "physics_steps": 10_000, "train_s": 5.0},
    }


def test_record_trainings_follow_the_loop_schedule():
    al = _loop_record("al_rollout5", 5)
    rows = cf.retrain_rows(al)
    assert rows == [d * 17 for d in (30, 35, 40, 45, 50, 55, 60)]  # N(1-gamma), then mu more
    tr = cf.record_trainings(al)
    assert [n for n, _, _ in tr[:3]] == ["policy", "dae", "dynamics"]  # it imagines rollouts
    assert len(tr) == 7 * 3
    steps = [c.policy_steps for n, c, _ in tr if n == "policy"]
    assert steps == [1000, 250, 250, 250, 250, 250, 1000]  # cold, 5 warm at 0.25, cold
    assert all(r % cf.ROWS_QUANTUM == 0 for _, _, r in tr)
    no_roll = cf.record_trainings(_loop_record("al_dae", 0))
    assert {n for n, _, _ in no_roll} == {"policy", "dae"}
    pl = _loop_record("pl", 0, retrains=1, warm=0)
    assert [n for n, _, _ in cf.record_trainings(pl)] == ["policy", "dae"]
    untrained = {"job": {"task": "pick_and_place", "params": {}}, "timings": {}}
    assert cf.record_trainings(untrained) == []
    # A twin copies its source's metrics (retrains included) but trains nothing itself.
    twin = {**al, "config": {**al["config"], "twin_of": "table1/pick_and_place/al_dae/x@y"}}
    assert cf.record_trainings(twin) == []


def test_sweep_compute_floor_ratio_by_hand():
    recs = [_loop_record("al_dae", 0), _loop_record("pl", 0, retrains=1, warm=0)]
    floors = cf.records_training_floor(recs, _fast_timer())
    assert all(f["training_floor_s"] > 0 for f in floors)
    assert floors[0]["by_net"].keys() == {"policy", "dae"}
    train = [f["training_floor_s"] for f in floors]
    out = sweep_cost(recs, {"pick_and_place": 500.0}, train)
    physics = 2 * 10_000 * 500e-6
    assert out["sweep_floor_ratio"] == pytest.approx(200.0 / physics)
    assert out["sweep_compute_floor_ratio"] == pytest.approx(200.0 / (physics + sum(train)))
    assert out["by_experiment"]["table1"]["compute_floor_ratio"] == pytest.approx(
        out["sweep_compute_floor_ratio"]
    )
    out = sweep_cost(recs, {"pick_and_place": 500.0}, [None, train[1]])
    assert out["training_floor_unknown"] == [recs[0]["job_id"]]
    assert "sweep_compute_floor_ratio" not in sweep_cost(recs, {"pick_and_place": 500.0})


def test_overhead_command_prints_a_row_a_task_in_milliseconds(capsys):
    from aril.tasks.step_timer import overhead_main

    calls = []

    def measure(task, *, episodes, steps, repeats):
        calls.append((task, episodes, steps, repeats))
        return {"physics_s": 0.0015, "env_s": 0.006, "env_ratio": 4.0}

    cols = (("env", "env"),)
    overhead_main(["b", "--steps", "7"], "d", ["a", "b"], measure, cols, episodes=3, repeats=2)
    overhead_main([], "d", ["a"], measure, cols, episodes=3, repeats=2, canonical=str.upper)
    assert calls == [("b", 3, 7, 2), ("a", 3, None, 2)]
    head, row, head2, row2 = capsys.readouterr().out.splitlines()
    assert head2 == head
    assert head.split() == ["task", "physics", "ms", "env", "ms", "env/phys"]
    assert row.split() == ["b", "1.500", "6.000", "4.00"]
    assert row2.split() == ["A", "1.500", "6.000", "4.00"]


def test_metaworld_overhead_command_measures_a_real_task(capsys):
    from aril.tasks.metaworld import overhead

    overhead.main(["mw_reach", "--episodes", "1", "--steps", "3", "--repeats", "1"])
    head, row = capsys.readouterr().out.splitlines()
    assert head.split()[0] == "task" and "MW/phys" in head
    cells = row.split()
    assert cells[0] == "mw_reach" and len(cells) == 8
    assert all(float(c) > 0 for c in cells[1:])
