"""Warm-started retraining (aril.learn.warm, fit(init=...)) and the sweep floor ratio."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from aril.bench.sweep import from_records, record_cost, sweep_cost
from aril.data.demos import DemoDataset, collect
from aril.experiments.grids import jobs_for, train_config
from aril.experiments.presets import get_preset
from aril.gate.fitting import fit
from aril.learn import warm
from aril.learn.bundle import Normalizer
from aril.learn.config import TrainConfig
from aril.loop.algorithms import active_learning
from aril.runner.job import Job
from aril.settings import al_setting

TASK = "pick_and_place"
SMALL = {"policy_steps": 200, "dae_steps": 200, "dynamics_steps": 200}


@pytest.fixture(scope="module")
def demos() -> DemoDataset:
    return collect(TASK, 16, seed=0)


@pytest.fixture(scope="module")
def first(demos):
    cfg = TrainConfig.for_task(
        TASK, warm_start_fraction=0.25, train_ensemble=True, train_mc_dropout=True, **SMALL
    )
    return fit(DemoDataset(TASK, demos.trajectories[:8]), cfg), cfg


def _normalizers(ds: DemoDataset, cfg: TrainConfig, ng: int) -> tuple[Normalizer, Normalizer]:
    a = ds.arrays()
    s = a["states"]
    return (
        Normalizer.fit(s, cfg.state_std_floor),
        Normalizer.fit(a["next_states"][:, :ng] - s[:, :ng], cfg.delta_std_floor),
    )


def test_carried_networks_compute_the_same_function(first, demos):
    b, cfg = first
    ng = b.delta_normalizer.dim
    s_new, d_new = _normalizers(demos, cfg, ng)
    # The new normalisers really differ, so an unfolded copy would not match.
    assert np.abs(s_new.mean - b.state_normalizer.mean).max() > 1e-3
    nets = warm.carry_bundle(b, s_new, d_new)
    assert sorted(nets) == ["dae", "dynamics", "ensemble", "mc_dropout", "policy"]
    states = demos.arrays()["states"]
    actions = torch.tensor(demos.arrays()["actions"], dtype=torch.float32)
    x_old = torch.tensor(b.state_normalizer.normalize(states), dtype=torch.float32)
    x_new = torch.tensor(s_new.normalize(states), dtype=torch.float32)
    with torch.no_grad():
        np.testing.assert_allclose(nets["policy"](x_new), b.policy(x_old), atol=1e-5)
        np.testing.assert_allclose(nets["ensemble"](x_new), b.ensemble(x_old), atol=1e-5)
        nets["mc_dropout"].eval()
        np.testing.assert_allclose(nets["mc_dropout"](x_new), b.mc_dropout(x_old), atol=1e-5)
        raw_old = b.state_normalizer.denormalize(b.dae(x_old).double().numpy())
        raw_new = s_new.denormalize(nets["dae"](x_new).double().numpy())
        np.testing.assert_allclose(raw_new, raw_old, atol=1e-5)
        d_old = b.delta_normalizer.denormalize(b.dynamics(x_old[:, :ng], actions).double().numpy())
        d_new_raw = d_new.denormalize(nets["dynamics"](x_new[:, :ng], actions).double().numpy())
        np.testing.assert_allclose(d_new_raw, d_old, atol=1e-6)
    # The originals are untouched.
    assert nets["policy"] is not b.policy


def test_warm_fit_starts_from_init_and_trains_a_fraction(first, demos):
    b, cfg = first
    w = fit(demos, cfg, init=b)
    cold = fit(demos, cfg)
    assert w.info["warm_start"] == {
        "fraction": 0.25,
        "networks": ["dae", "dynamics", "ensemble", "mc_dropout", "policy"],
    }
    assert "warm_start" not in cold.info
    for net in ("policy", "dae", "dynamics", "ensemble", "mc_dropout"):
        assert w.info["losses"][net]["steps"] == 50
        assert cold.info["losses"][net]["steps"] == 200
        # A warm start begins near where the previous training ended, far below a fresh net.
        assert w.info["losses"][net]["first_loss"] < 0.5 * cold.info["losses"][net]["first_loss"]
    # The warm bundle is a function of (init, data, config): deterministic.
    again = fit(demos, cfg, init=b)
    for p, q in zip(w.policy.parameters(), again.policy.parameters(), strict=True):
        assert torch.equal(p, q)


def test_fraction_zero_ignores_init(first, demos):
    b, _ = first
    cfg = TrainConfig.for_task(TASK, warm_start_fraction=0.0, **SMALL)
    a, c = fit(demos, cfg, init=b), fit(demos, cfg)
    for p, q in zip(a.dae.parameters(), c.dae.parameters(), strict=True):
        assert torch.equal(p, q)
    assert "warm_start" not in a.info


def test_warm_start_errors(first, demos):
    b, cfg = first
    with pytest.raises(ValueError, match=r"warm_start_fraction must be in \[0, 1\], got 1.5"):
        cfg.replace(warm_start_fraction=1.5)
    with pytest.raises(ValueError, match=r"other network sizes \(dae_hidden\)"):
        fit(demos, cfg.replace(dae_hidden=(16, 16)), init=b)
    two = collect("stack2", 2, seed=0)
    with pytest.raises(
        ValueError, match="init is a bundle for task 'pick_and_place', not 'stack2'"
    ):
        fit(two, TrainConfig.for_task("stack2", warm_start_fraction=0.5, **SMALL), init=b)


def test_active_learning_warm_starts_the_retrains_between_first_and_final():
    setting = al_setting(6, 0.5, 1, k=1.5, horizon=0)
    cfg = TrainConfig.for_task(TASK, seed=0, warm_start_fraction=0.1, **SMALL)
    res = active_learning(TASK, setting, 0, cfg)
    # 3 passive demos and a cold training, 3 rounds of one demo: 2 warm retrains, 1 final.
    assert res.stats.retrains == 4 and res.stats.demos == 6
    assert res.stats.warm_retrains == 2
    # The loop's result is trained cold, on the whole budget, as PL's is.
    assert "warm_start" not in res.bundle.info
    assert res.bundle.info["losses"]["policy"]["steps"] == 200
    both = active_learning(TASK, setting, 0, cfg.replace(warm_start_final=True))
    assert both.stats.warm_retrains == 3
    assert both.bundle.info["warm_start"]["fraction"] == 0.1
    assert both.bundle.info["losses"]["policy"]["steps"] == 20
    cold = active_learning(TASK, setting, 0, cfg.replace(warm_start_fraction=0.0))
    assert cold.stats.warm_retrains == 0


def test_al_jobs_state_their_retraining_and_old_params_mean_cold():
    default = TrainConfig().warm_start_fraction
    jobs = jobs_for("table1", get_preset("smoke"))
    for j in jobs:
        if j.method == "pl":
            assert "warm_start_fraction" not in j.params
            assert train_config(j).warm_start_fraction == 0.0
        elif default > 0:
            assert j.params["warm_start_fraction"] == default
            assert train_config(j).warm_start_fraction == default
    old = Job("table1", TASK, "al_dae", 0, {"n_demos": 4, "gamma": 0.5, "mu": 1, "k": 1.5})
    assert train_config(old).warm_start_fraction == 0.0


# --- sweep floor ratio -----------------------------------------------------------------------


def _record(exp: str, task: str, wall: float | None, steps: int | None) -> dict:
    t = {} if wall is None else {"runner_wall_s": wall}
    if steps is not None:
        t["physics_steps"] = steps
    return {
        "job_id": f"{exp}/{task}/m/seed-000",
        "job": {"experiment": exp, "task": task},
        "timings": t,
    }


def test_sweep_cost_by_hand():
    recs = [
        _record("table1", "pick_and_place", 10.0, 10_000),
        _record("table1", "stack2", 6.0, 2_000),
        _record("gates", "pick_and_place", 4.0, 5_000),
        _record("gates", "pick_and_place", None, 5_000),
    ]
    out = sweep_cost(recs, {"pick_and_place": 500.0, "stack2": 1000.0})
    # Floors: 5 s + 2 s + 2.5 s = 9.5 s; wall 20 s.
    assert out["sweep_floor_ratio"] == pytest.approx(20.0 / 9.5)
    assert out["jobs"] == 3 and out["skipped"] == ["gates/pick_and_place/m/seed-000"]
    assert out["by_experiment"]["gates"]["ratio"] == pytest.approx(4.0 / 2.5)
    assert record_cost(_record("x", "y", 3.0, 0)) is None
    with pytest.raises(ValueError, match="no physics_step_us for task 'stack2'"):
        sweep_cost(recs, {"pick_and_place": 500.0})
    with pytest.raises(ValueError, match="no record has both"):
        sweep_cost(recs[3:], {"pick_and_place": 500.0})


def test_from_records_names_an_empty_dir_and_an_unknown_task(tmp_path):
    with pytest.raises(ValueError, match="no records under"):
        from_records(tmp_path)
    d = tmp_path / "records" / "table1" / "nosuch" / "pl"
    d.mkdir(parents=True)
    rec = {
        "schema": 1,
        "job_id": "table1/nosuch/pl/seed-000",
        "params_hash": "0123456789",
        "job": {"experiment": "table1", "task": "nosuch", "method": "pl", "seed": 0, "params": {}},
        "metrics": {},
        "timings": {"runner_wall_s": 1.0, "physics_steps": 100},
    }
    (d / "seed-000-0123456789.json").write_text(json.dumps(rec))
    with pytest.raises(ValueError, match="nosuch"):
        from_records(tmp_path)
