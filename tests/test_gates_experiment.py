"""``aril gates``: the random-step and fixed-step controls, ThriftyDAgger's held-out
quantile, scalar state normalisation, the job grid, and the paired statistics."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy import stats

from aril.data.demos import collect
from aril.data.holdout import baseline_rows
from aril.experiments.gates import (
    CONTROL,
    GATES,
    MATCHED,
    TABLE1_METHODS,
    alarm_steps,
    matched_gate,
)
from aril.experiments.grids import all_jobs, jobs_for, run_job
from aril.experiments.paired import bootstrap_difference, paired_t_interval
from aril.experiments.presets import PAPER, QUICK, SMOKE
from aril.gate.estimators import empirical_hazard
from aril.gate.fitting import fit
from aril.gate.monitor import Monitor
from aril.gate.uncertainty import make_estimator, make_threshold, score_all
from aril.learn.bundle import Normalizer
from aril.learn.config import TrainConfig
from aril.loop.algorithms import active_learning
from aril.report import build_report
from aril.report import gates as gates_report
from aril.runner.run import run_jobs
from aril.settings import ALSetting, Gate
from aril.tasks import add_plugin, registry_scope

TASK = "pick_and_place"
TINY = {"policy_steps": 60, "dynamics_steps": 40, "dae_steps": 60}


def cfg(seed: int = 0, **extra) -> TrainConfig:
    return TrainConfig.for_task(TASK, seed=seed, **TINY, **extra)


@pytest.fixture(scope="module")
def demos():
    return collect(TASK, 6, seed=0)


@pytest.fixture(scope="module")
def bundle(demos):
    return fit(demos, cfg(), with_dynamics=False)


# --- the random-step control ------------------------------------------------------------------


def test_random_step_draws_follow_the_source_distribution(bundle, demos):
    source = [0, 3, 3, 3, 7, 12, 12]
    est = make_estimator("random_step", bundle, steps=source, seed=5)
    draws = np.array([est.new_episode() for _ in range(7000)])
    values, counts = np.unique(draws, return_counts=True)
    assert values.tolist() == [0, 3, 7, 12]
    expected = np.array([1, 3, 1, 2]) / 7 * draws.size
    # Chi-square goodness of fit: a wrong weighting (e.g. unique values drawn uniformly)
    # gives a statistic in the hundreds.
    chi2 = float(np.sum((counts - expected) ** 2 / expected))
    assert chi2 < stats.chi2.ppf(0.999, df=3)
    # The same seed and training set give the same draws; another training set, others.
    again = make_estimator("random_step", bundle, steps=source, seed=5)
    assert [again.new_episode() for _ in range(50)] == draws[:50].tolist()
    bigger = fit(collect(TASK, 7, seed=0), cfg(), with_dynamics=False)
    other = make_estimator("random_step", bigger, steps=source, seed=5)
    assert [other.new_episode() for _ in range(50)] != draws[:50].tolist()


def test_random_step_alarms_at_each_episodes_own_draw(bundle, demos):
    gate = Gate("random_step", {"steps": [2, 5], "seed": 0}, "at_step", {"t": 0})
    mon = Monitor(bundle, gate)
    states = demos.trajectories[0].states
    seen = set()
    for _ in range(12):
        mon.reset()
        drawn = mon.estimator.draws[0]
        for s in states[:8]:
            mon.step(s)
        assert mon.trace.first_alarm == drawn
        seen.add(drawn)
    assert seen == {2, 5}  # redrawn per episode, both values come up
    # Rows of a batch draw apart; a restarted row draws again.
    mon.reset(2)
    d = dict(mon.estimator.draws)
    for i in range(8):
        mon.step_batch(states[i : i + 2])
    assert [mon.traces[r].first_alarm for r in (0, 1)] == [d[0], d[1]]


def test_random_step_rate_takes_over_that_share_of_episodes(bundle):
    source = [0, 3, 3, 3, 7, 12, 12]
    est = make_estimator("random_step", bundle, steps=source, seed=5, rate=0.3)
    draws = np.array([est.new_episode() for _ in range(4000)])
    taken = draws != est.NEVER
    # Binomial(4000, 0.3): 0.3 +- 0.03 is beyond 4 standard deviations.
    assert abs(taken.mean() - 0.3) < 0.03
    assert set(draws[taken].tolist()) == {0, 3, 7, 12}
    assert (
        est.params["rate"] == 0.3
        and "rate" not in make_estimator("random_step", bundle, steps=source).params
    )
    # Rate 1 draws nothing extra: the steps of a gate without the parameter, bit for bit.
    a = make_estimator("random_step", bundle, steps=source, seed=5, rate=1.0)
    b = make_estimator("random_step", bundle, steps=source, seed=5)
    assert [a.new_episode() for _ in range(50)] == [b.new_episode() for _ in range(50)]
    # A not-taken episode never alarms.
    assert est.NEVER > 10**6
    for bad in (0, 1.5, -0.1, True):
        with pytest.raises(ValueError, match="rate must be in"):
            make_estimator("random_step", bundle, steps=source, rate=bad)


def test_random_step_rejects_bad_steps(bundle):
    with pytest.raises(ValueError, match=r"non-empty list of steps >= 0, got \[\]"):
        make_estimator("random_step", bundle, steps=[])
    with pytest.raises(ValueError, match=r"got \[1, -2\]"):
        make_estimator("random_step", bundle, steps=[1, -2])


def test_alarm_steps_drop_the_fallbacks():
    assert alarm_steps([0, 4, 0, 0, 9], fallbacks=2) == [0, 4, 9]
    assert alarm_steps([0, 0], fallbacks=2) == []
    assert alarm_steps([3, 5], fallbacks=0) == [3, 5]


# --- the fixed-step control through active learning ---------------------------------------------


def test_fixed_step_takes_over_exactly_at_t():
    t = 4
    gate = Gate("time_only", {}, "at_step", {"t": t})
    res = active_learning(TASK, ALSetting(6, 0.5, 3, gate), seed=2, config=cfg(2))
    st = res.stats
    assert st.active_demos == 3 and st.fallback_demos == 0
    assert st.takeover_steps == [t] * 3
    active = [tr for tr in res.dataset.trajectories if tr.source == "active"]
    assert [tr.takeover_step for tr in active] == [t] * 3


# --- ThriftyDAgger's rule on the held-out split ----------------------------------------------


def test_baseline_rows_hold_out_a_tenth_at_random():
    holdout_seed = 3
    c = cfg(holdout_seed, baseline_holdout=0.1)
    keep, held = baseline_rows(1000, c)
    assert held.size == 100 and keep.size == 900
    assert np.intersect1d(keep, held).size == 0 and np.union1d(keep, held).size == 1000
    assert held.max() - held.min() > 500  # spread over the set, not one block
    np.testing.assert_array_equal(
        held, baseline_rows(1000, cfg(holdout_seed, baseline_holdout=0.1))[1]
    )
    keep0, held0 = baseline_rows(1000, cfg(3))
    assert keep0.size == 1000 and held0.size == 0


def test_thrifty_threshold_is_the_quantile_on_the_held_out_states(demos):
    b = fit(demos, cfg(train_ensemble=True, baseline_holdout=0.1), with_dynamics=False)
    est = make_estimator("ensemble", b)
    thr = make_threshold("thrifty", b, est, target_rate=0.01)
    held = baseline_rows(b.train_states.shape[0], b.config)[1]
    u = np.sort(score_all(est, b.train_states[held]))
    # Their code: sorted(heldout)[int((1 - target_rate) * n)].
    assert thr.value == u[int(0.99 * u.size)]
    assert thr.params["n"] == held.size == int(0.1 * b.train_states.shape[0])
    # The ensemble never trained on those states: a different split changes it.
    b_all = fit(demos, cfg(train_ensemble=True), with_dynamics=False)
    a1 = b.fast.ensemble.forward(b.fast.state_part(b.fast.rows(b.train_states[:5])))
    a2 = b_all.fast.ensemble.forward(b_all.fast.state_part(b_all.fast.rows(b_all.train_states[:5])))
    assert not np.allclose(a1, a2)
    with pytest.raises(ValueError, match=r"baseline_holdout > 0.*got 0.0"):
        make_threshold("thrifty", b_all, make_estimator("ensemble", b_all))
    with pytest.raises(ValueError, match=r"target_rate must be in \(0, 1\), got 1.5"):
        make_threshold("thrifty", b, est, target_rate=1.5)


# --- scalar state normalisation ---------------------------------------------------------------


def test_scalar_normalisation_uses_one_mean_and_std(demos):
    x = demos.arrays()["states"]
    n = Normalizer.fit(x, 1e-2, scalar=True)
    assert np.all(n.mean == x.mean()) and np.all(n.std == x.std())
    b = fit(demos, cfg(state_norm="scalar"), with_dynamics=False)
    np.testing.assert_allclose(b.state_normalizer.mean, np.full(x.shape[1], x.mean()))
    np.testing.assert_allclose(b.state_normalizer.std, np.full(x.shape[1], x.std()))
    f = fit(demos, cfg(), with_dynamics=False)
    assert np.ptp(f.state_normalizer.std) > 0  # the default is per feature
    with pytest.raises(ValueError, match="state_norm must be one of feature, scalar, got 'x'"):
        cfg(state_norm="x")
    with pytest.raises(ValueError, match=r"baseline_holdout must be in \[0, 1\), got 1.0"):
        cfg(baseline_holdout=1.0)


def test_scalar_gate_dae_scores_in_scalar_units_and_leaves_the_policy(bundle, demos):
    est = make_estimator("dae_scalar", bundle)
    x = bundle.train_states
    assert np.all(est.norm.mean == x.mean()) and np.all(est.norm.std == x.std())
    s = demos.trajectories[1].states[:6]
    z = torch.as_tensor((s - x.mean()) / x.std(), dtype=torch.float32)
    with torch.no_grad():
        by_hand = ((est.net(z) - z) ** 2).sum(dim=1).double().numpy()
    np.testing.assert_allclose(est.score(s), by_hand, rtol=1e-5)
    # Trained once per bundle: a second estimator shares the network.
    assert make_estimator("dae_scalar", bundle).net is est.net
    # The bundle's own normaliser (and so its policy's input) is untouched.
    assert np.ptp(bundle.state_normalizer.std) > 0
    job = next(j for j in jobs_for("gates", PAPER) if j.method == "dae_scalar_gate")
    assert job.params["gate"]["estimator"] == "dae_scalar"
    assert "state_norm" not in job.params.get("train", {})


# --- the grid --------------------------------------------------------------------------------


def test_gates_grid_pairs_with_table1():
    jobs = jobs_for("gates", PAPER)
    t1 = jobs_for("table1", PAPER)
    t1_keys = {(j.job_id, j.params_hash) for j in t1}
    for task, seeds in (("pick_and_place", 25), ("stack2", 12)):
        mine = [j for j in jobs if j.task == task]
        assert sorted({j.seed for j in mine}) == list(range(seeds))
        own = [j for j in mine if j.experiment == "gates"]
        shared = [j for j in mine if j.experiment != "gates"]
        gates = set(GATES) - set(TABLE1_METHODS) - ({"uncapped"} if task == "stack2" else set())
        assert sorted({j.method for j in own}) == sorted(gates)
        # PL and today's gates are Table 1's own jobs, seed for seed: the same job ids and
        # params, so that a run of both experiments in one directory runs them once.
        assert {j.experiment for j in shared} == {"table1"}
        assert sorted({j.method for j in shared}) == sorted(TABLE1_METHODS.values())
        assert {(j.job_id, j.params_hash) for j in shared} <= t1_keys
        t1_task = [j for j in t1 if j.task == task and j.method in TABLE1_METHODS.values()]
        assert len(shared) == len(t1_task)
        # Every gate runs at the N, gamma and mu of the Table 1 setting it derives from.
        for m, of in (
            ("random", "al_rollout5"),
            ("step5", "al_rollout5"),
            ("dae_scalar", "al_dae"),
        ):
            a = next(j for j in own if j.method == m and j.seed == 3)
            b = next(j for j in shared if j.method == of and j.seed == 3)
            assert (a.params["n_demos"], a.params["gamma"], a.params["mu"]) == (
                b.params["n_demos"], b.params["gamma"], b.params["mu"],
            )  # fmt: skip
            assert a.params["warm_start_fraction"] == b.params["warm_start_fraction"]
        rollout = next(j for j in own if j.method == "random" and j.seed == 0)
        ref = next(j for j in shared if j.method == "al_rollout5" and j.seed == 0)
        assert Gate.from_dict(rollout.params["gate"]).horizon == ref.params["horizon"]
        assert Gate.from_dict(rollout.params["gate"]).rule_params["k"] == ref.params["k"]
    ids = [(j.job_id, j.params_hash) for j in jobs]
    assert len(ids) == len(set(ids))
    un = next(j for j in jobs if j.method == "uncapped")
    assert un.params["attempt_cap"] == 200
    ens = next(j for j in jobs if j.method == "ensemble")
    assert ens.params["train"]["baseline_holdout"] == 0.1
    assert ens.params["gate"]["rule"] == "thrifty"
    assert next(j for j in jobs if j.method == "dae_scalar").params["train"] == {
        "state_norm": "scalar"
    }
    quick = jobs_for("gates", QUICK)
    assert len(quick) <= 8 and {j.task for j in quick} == {"pick_and_place"}
    # make reproduce runs Table 1 and the gates in one directory: nothing twice.
    both = jobs_for("table1", QUICK) + quick
    assert len({(j.job_id, j.params_hash) for j in both}) == len(both) - 3
    assert all_jobs(QUICK, ("table1", "gates")) == jobs_for("table1", QUICK) + [
        j for j in quick if j.experiment == "gates"
    ]
    assert len(jobs_for("gates", QUICK.with_seeds(2))) == 2 * len(quick)


def test_gates_table1_methods_are_not_gates_jobs():
    job = next(j for j in jobs_for("gates", SMOKE, (TASK,)) if j.method == "step5")
    for m in TABLE1_METHODS:
        with pytest.raises(ValueError, match=f"{m!r} is Table 1's"):
            run_job(dataclasses.replace(job, method=m))


def test_matched_controls_need_the_table1_record_of_their_seed():
    """The matched controls read their source loop from Table 1's al_rollout5 record of
    the same seed (a runner dependency), not from a re-run of it."""
    for preset in (QUICK, PAPER):
        jobs = jobs_for("gates", preset)
        t1 = {(j.task, j.seed): j for j in jobs_for("table1", preset) if j.method == "al_rollout5"}
        matched = [j for j in jobs if j.method in MATCHED]
        assert matched and {j.method for j in matched} <= set(MATCHED)
        for j in matched:
            src = t1[(j.task, j.seed)]
            assert j.needs == (src.key,)
            for f in ("n_demos", "gamma", "mu"):
                assert j.params[f] == src.params[f]
        assert all(not j.needs for j in jobs if j.method not in MATCHED)
    assert "hazard" in {j.method for j in jobs_for("gates", QUICK)}


def test_report_knows_every_gate():
    assert set(gates_report.GATES) == set(GATES)
    assert gates_report.CONTROL == CONTROL
    assert gates_report.TABLE1_METHODS == TABLE1_METHODS


def test_smoke_matched_controls_read_their_source_record(tmp_path):
    grid = jobs_for("gates", SMOKE, (TASK,))
    src = next(j for j in grid if j.method == "al_rollout5")
    mine = [j for j in grid if j.method in MATCHED]
    recs = run_jobs([*mine, src], run_job, tmp_path, workers=1, progress=False)
    by = {r["job"]["method"]: r["metrics"] for r in recs}
    rm = by["al_rollout5"]
    steps = [t for t, o in rm["attempts"] if o == "alarm"]
    rate = len(steps) / len(rm["attempts"])
    for m in MATCHED:
        got = by[m]
        assert got["matched_source"] == src.job_id
        assert got["matched_steps"] == steps and got["matched_rate"] == pytest.approx(rate)
        assert len(got["test_successes"]) == src.params["m_test"]
        own = [t for t, o in got["attempts"] if o == "alarm"]
        assert got["alarm_takeover_steps"] == own
        assert got["alarm_rate"] == pytest.approx(len(own) / len(got["attempts"]))
    assert by["hazard"]["matched_hazard"] == (empirical_hazard(rm["attempts"]) or [0.0])
    assert set(by["random"]["alarm_takeover_steps"]) <= set(steps or [0])


def test_a_matched_control_refuses_a_source_without_an_attempt_log():
    rec = {"job_id": "table1/pick_and_place/al_rollout5/seed-000", "metrics": {"fallback_demos": 0}}
    with pytest.raises(ValueError, match="has no attempt log"):
        matched_gate("hazard", rec, 0)


def test_matched_gates_from_a_source_record():
    attempts = [[0, "alarm"], [3, "solved"], [2, "alarm"], [5, "failed"], [2, "alarm"]]
    rec = {"job_id": "x", "metrics": {"attempts": attempts, "fallback_demos": 1}}
    gate, extra = matched_gate("hazard", rec, 7)
    # At risk: step 0: 5 attempts; step 1: 4; step 2: 4 (two alarm there).
    assert extra["matched_hazard"] == pytest.approx([1 / 5, 0.0, 2 / 4])
    assert gate.estimator == "hazard_step" and gate.params["seed"] == 7
    assert (extra["matched_steps"], extra["matched_rate"]) == ([0, 2, 2], 0.6)
    gate, _ = matched_gate("random_rate", rec, 7)
    assert gate.params == {"steps": [0, 2, 2], "seed": 7, "rate": 0.6}
    assert "rate" not in matched_gate("random", rec, 7)[0].params


# --- paired statistics -----------------------------------------------------------------------


def test_paired_t_interval_matches_scipy():
    a = [0.80, 0.75, 0.90, 0.70, 0.85]
    b = [0.70, 0.72, 0.80, 0.71, 0.70]
    d = paired_t_interval(a, b)
    diff = np.subtract(a, b)
    lo, hi = stats.t.interval(0.95, len(diff) - 1, loc=diff.mean(), scale=stats.sem(diff))
    assert d.mean == pytest.approx(diff.mean())
    assert (d.low, d.high) == (pytest.approx(lo), pytest.approx(hi))
    assert d.n == 5 and not d.excludes_zero  # lo < 0 < hi here
    assert paired_t_interval([0.8, 0.9, 0.85], [0.7, 0.75, 0.72]).excludes_zero
    one = paired_t_interval([0.5], [0.4])
    assert one.mean == pytest.approx(0.1) and math.isnan(one.low)
    with pytest.raises(ValueError, match="equal-length"):
        paired_t_interval([0.1, 0.2], [0.1])


def test_bootstrap_over_test_instances():
    rng = np.random.default_rng(0)
    a = rng.random((4, 300)) < 0.8
    b = rng.random((4, 300)) < 0.6
    d = bootstrap_difference(a.tolist(), b.tolist(), resamples=4000, seed=1)
    point = a.mean() - b.mean()
    assert d.mean == pytest.approx(point)
    # By hand: the standard error of a mean over 300 instances of the per-instance mean
    # (over seeds) difference; the percentile interval is close to +-1.96 of it.
    col = (a.astype(float) - b).mean(axis=0)
    se = col.std(ddof=1) / math.sqrt(col.size)
    assert d.low == pytest.approx(point - 1.96 * se, abs=0.012)
    assert d.high == pytest.approx(point + 1.96 * se, abs=0.012)
    assert d.excludes_zero
    same = bootstrap_difference(a.tolist(), a.tolist())
    assert (same.mean, same.low, same.high) == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="same shape"):
        bootstrap_difference([[True, False]], [[True]])


def test_a_plugin_task_gets_every_gate():
    plugin = Path(__file__).resolve().parents[1] / "examples" / "push_task.py"
    with registry_scope():
        add_plugin(plugin)
        jobs = jobs_for("gates", SMOKE, ("push",))
        names = {v: k for k, v in TABLE1_METHODS.items()}
        assert sorted({names.get(j.method, j.method) for j in jobs}) == sorted(("pl", *GATES))


def _gate_record(method: str, seed: int, outcomes: list[bool], experiment: str = "gates") -> dict:
    params = {"n_demos": 60} if method == "pl" else {"n_demos": 60, "warm_start_fraction": 0.25}
    return {
        "job_id": f"{experiment}/{TASK}/{method}/seed-{seed:03d}",
        "job": {
            "experiment": experiment,
            "task": TASK,
            "method": method,
            "seed": seed,
            "params": params,
        },
        "metrics": {
            "test_success": sum(outcomes) / len(outcomes),
            "test_successes": outcomes,
            "n_demos": 60,
            "expert_steps": 1000 + seed,
            "labelled_steps": 990 + seed,
            "instances_tried": 60 if method == "pl" else 100,
            "takeover_steps": [] if method == "pl" else [0, 4, 8],
            "fallback_demos": 1,
        },
    }


@pytest.mark.parametrize("layout", ["table1", "gates"])
def test_gates_section_counts_against_pl_and_the_control(layout):
    # 4 test instances per seed; per-seed success: PL .25/.5/.5, dae_rollout .75/.75/.5,
    # the hazard-matched control .5/.5/.75.
    out = {
        "pl": [[1, 0, 0, 0], [1, 1, 0, 0], [1, 0, 1, 0]],
        "dae_rollout": [[1, 1, 1, 0], [1, 1, 0, 1], [1, 0, 1, 0]],
        "hazard": [[1, 1, 0, 0], [1, 0, 1, 0], [1, 1, 1, 0]],
    }
    recs = [
        _gate_record(m, s, [bool(x) for x in o])
        if layout == "gates" or m not in TABLE1_METHODS
        # Today's layout: PL and dae_rollout are Table 1's records of the same seeds.
        else _gate_record(TABLE1_METHODS[m], s, [bool(x) for x in o], "table1")
        for m, per in out.items()
        for s, o in enumerate(per)
    ]
    if layout == "table1":
        # A Table 1 seed the gates did not run is not theirs.
        recs.append(_gate_record("al_rollout5", 7, [True] * 4, "table1"))
    md, figs = build_report(recs)
    section = md[md.index("## Does the gate matter?") :]
    row = next(line for line in section.splitlines() if line.startswith("| dae_rollout |"))
    assert [c.strip() for c in row.strip("|").split("|")][2] == "3"  # seeds
    row = next(line for line in md.splitlines() if line.startswith("| dae_rollout |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    # vs PL: win, win, tie -> 2-0 (1); vs the control: win, win, loss -> 2-1 (0).
    assert cells[4].startswith("2-0 (1)") and cells[5].startswith("2-1 (0)")
    # Holm over the table's two comparisons with PL (dae_rollout and hazard, both 2-0 (1),
    # raw p = 0.5 each): 2 x 0.5 = 1 for the first, max(1, 0.5) = 1 for the second.
    assert cells[4] == "2-0 (1), p=0.5, Holm p=1"
    hz = next(line for line in section.splitlines() if line.startswith("| hazard |"))
    assert [c.strip() for c in hz.strip("|").split("|")][4] == "2-0 (1), p=0.5, Holm p=1"
    assert cells[5] == "2-1 (0), p=1, Holm p=1"  # a family of one: unchanged
    d = paired_t_interval([0.75, 0.75, 0.5], [0.25, 0.5, 0.5])
    assert cells[6] == f"{d.mean:+.3f} [{d.low:+.3f}, {d.high:+.3f}]"
    assert cells[12] == "0.00"  # the one step-0 takeover is the fallback
    # The all-pairs table: the control against dae_rollout is the mirror of the cell above.
    lines = md.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("Every method (row)"))
    pw = next(line for line in lines[start:] if line.startswith("| hazard |"))
    pw_cells = [c.strip() for c in pw.strip("|").split("|")]
    assert pw_cells[2] == "1-2 (0)"  # columns: pl, dae_rollout, hazard
    assert f"gates_{TASK}_effort.png" in figs


def test_gates_section_leaves_out_table1_records_retrained_otherwise():
    ok = [True, False, True, False]
    recs = [_gate_record("random", s, ok) for s in range(3)]
    recs += [_gate_record("al_rollout5", s, ok, "table1") for s in range(3)]
    recs += [_gate_record("pl", s, ok, "table1") for s in range(3)]
    recs[5]["job"]["params"]["warm_start_fraction"] = 0.0  # seed 2: cold retrains
    md, _ = build_report(recs)
    section = md[md.index("## Does the gate matter?") :]
    cells: dict[str, list[str]] = {}
    for line in section.splitlines():  # the first table (the all-pairs one follows)
        if line.startswith("| "):
            cells.setdefault(
                line.split("|")[1].strip(), [c.strip() for c in line.strip("|").split("|")]
            )
    assert cells["dae_rollout"][2] == "2" and cells["pl"][2] == "3"


def test_gates_section_has_one_pl_row_per_budget():
    ok = [True, False, True, False]
    recs = [_gate_record("random", s, ok) for s in range(2)]
    recs += [_gate_record("pl", s, ok, "table1") for s in range(2)]
    for s in range(2):
        small = _gate_record("pl", s, [False] * 4, "table1")
        small["job"]["params"]["n_demos"] = small["metrics"]["n_demos"] = 40
        recs.append(small)
    md, _ = build_report(recs)
    section = md[md.index("## Does the gate matter?") :]
    table = section[: section.index("Every method (row)")] if "Every method" in section else section
    pl_rows = [line for line in table.splitlines() if line.startswith("| pl |")]
    assert len(pl_rows) == 2
    assert "N = 40" in pl_rows[0] and "0.000" in pl_rows[0]
    assert "N = 60" in pl_rows[1] and "0.500" in pl_rows[1]


def test_an_older_runs_gates_pl_does_not_admit_cold_table1_records():
    # The older layout's gates PL states no warm_start_fraction; a cold Table 1 AL record
    # (none stated either) is still not the gates' dae_rollout.
    ok = [True, False, True, False]
    recs = [_gate_record("random", s, ok) for s in range(2)]
    recs += [_gate_record("pl", s, ok) for s in range(2)]
    cold = [_gate_record("al_rollout5", s, ok, "table1") for s in range(2)]
    for r in cold:
        r["job"]["params"].pop("warm_start_fraction")
    md, _ = build_report(recs + cold)
    section = md[md.index("## Does the gate matter?") :]
    assert not any(line.startswith("| dae_rollout |") for line in section.splitlines())
    assert any(line.startswith("| random |") for line in section.splitlines())


def test_gates_across_tasks_counts_wins_gain_per_labelled_steps_and_ranks():
    """Two benchmark tasks: dae_rollout beats PL (sign test, 6-0) on one and ties on the
    other; a third task, one the default gate was chosen on, is shown but not counted."""
    recs = []
    for task, al in (
        ("rs_lift", [True] * 4),
        ("mw_reach", [True, False, True, False]),
        ("pick_and_place", [True] * 4),
    ):
        for s in range(6):
            for m, out in (("pl", [True, False, True, False]), ("dae_rollout", al)):
                r = _gate_record(m, s, out)
                r["job"]["task"] = task
                r["job_id"] = r["job_id"].replace(TASK, task)
                recs.append(r)
    md, figs = build_report(recs)
    section = md[md.index("### Across tasks") :]
    row = next(line for line in section.splitlines() if line.startswith("| dae_rollout"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[2] == "1 of 2" and cells[8] == "rs_lift"
    assert cells[4] == "0.250"  # gains 0.5 and 0 over PL, averaged over the two tasks
    assert cells[5] == "1-0 (p = 1)"  # the task-level sign test: one up, one tie
    # Per 1,000 labelled steps: 0.5 / (990 + 2.5 mean seed offset) x 1000 and 0, averaged.
    assert float(cells[6]) == pytest.approx(0.5 / 0.9925 / 2, abs=1e-3)
    assert cells[7] == "1.25"  # rank 1 on rs_lift, tied 1.5 on mw_reach
    assert "Left out: `pick_and_place` (a choice task" in section
    assert "gates_across_tasks.png" in figs


def test_a_method_list_brings_the_jobs_it_pairs_with_and_reads():
    jobs = jobs_for("gates", PAPER, (TASK,), ("hazard",))
    seed0 = sorted(j.method for j in jobs if j.seed == 0)
    assert seed0 == ["al_rollout5", "hazard", "pl"]  # the control's source and PL at its N
    both = jobs_for("gates", PAPER, (TASK,), ("hazard", "dae_rollout"))
    assert len(both) == len(jobs)  # dae_rollout *is* the source: listed once
    assert len({(j.job_id, j.params_hash) for j in both}) == len(both)
    with pytest.raises(ValueError, match="unknown gates method 'bogus'"):
        jobs_for("gates", PAPER, (TASK,), ("bogus",))
    with pytest.raises(ValueError, match="only the gates take a method list"):
        jobs_for("table1", PAPER, (TASK,), ("hazard",))


def test_gates_compare_al_methods_only_at_the_same_budget():
    # A gate at N = 300 (2 cubes' current-state gate) is paired with PL at 300, never with
    # the hazard control at N = 60.
    recs = []
    for s in range(3):
        recs.append(_gate_record("pl", s, [True, False, False, False], "table1"))
        recs.append(_gate_record("hazard", s, [True, True, False, False]))
        big = _gate_record("pl", s, [True, True, False, False], "table1")
        dae = _gate_record("al_dae", s, [True, True, True, True], "table1")
        for r in (big, dae):
            r["job"]["params"]["n_demos"] = r["metrics"]["n_demos"] = 300
        recs += [big, dae]
    md, _ = build_report(recs)
    section = md[md.index("## Does the gate matter?") :]
    row = next(line for line in section.splitlines() if line.startswith("| dae |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[4].startswith("3-0 (0)")  # against PL at N = 300
    assert cells[5] == "-"  # no hazard at N = 300
    lines = md.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("Every method (row)"))
    header = next(line for line in lines[start:] if line.startswith("|  |"))
    pw = next(line for line in lines[start:] if line.startswith("| dae |"))
    cols = [c.strip() for c in header.strip("|").split("|")]
    assert [c.strip() for c in pw.strip("|").split("|")][cols.index("hazard")] == "-"


def test_gates_across_tasks_count_a_win_only_where_holm_clears():
    """Two gates each win 6-0 (sign test p = 0.031) against PL on a task: alone a gate
    beats PL; as a family of two, Holm's 2 x 0.031 = 0.0625 clears neither."""
    recs = []
    for task in ("rs_lift", "mw_reach"):
        for s in range(6):
            for m, out in (
                ("pl", [True, False, True, False]),
                ("dae_rollout", [True] * 4),
                ("hazard", [True, True, True, False]),
            ):
                r = _gate_record(m, s, out)
                r["job"]["task"] = task
                r["job_id"] = r["job_id"].replace(TASK, task)
                recs.append(r)
    md, _ = build_report(recs)
    section = md[md.index("### Across tasks") :]
    cells = {
        c[0]: c
        for line in section.splitlines()
        if line.startswith(("| dae_rollout", "| hazard"))
        for c in [[x.strip() for x in line.strip("|").split("|")]]
    }
    assert cells["dae_rollout"][2] == "0 of 2" and cells["hazard"][2] == "0 of 2"
    alone = [r for r in recs if r["job"]["method"] != "hazard"]
    md, _ = build_report(alone)
    section = md[md.index("### Across tasks") :]
    row = next(line for line in section.splitlines() if line.startswith("| dae_rollout"))
    assert [c.strip() for c in row.strip("|").split("|")][2] == "2 of 2"
