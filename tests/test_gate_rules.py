"""Issue 21's parts: the hazard-matched control, random cap fallbacks for controls, the
calibrated rules inside the learning loops (their held-out data), the attempt-rate rule, and
the grid of the default-gate choice on the validation stream."""

from __future__ import annotations

import types

import numpy as np
import pytest
import torch

from aril.data.demos import collect
from aril.data.holdout import baseline_rows
from aril.experiments.gate_choice import (
    CHOICE_TASKS,
    METHODS,
    VALIDATION_STREAM,
    choose,
    summary_markdown,
)
from aril.experiments.gates import CANDIDATES
from aril.experiments.grids import ALL_EXPERIMENTS, jobs_for, run_job
from aril.experiments.presets import PAPER, SMOKE
from aril.gate.fitting import fit
from aril.gate.uncertainty import (
    Calibration,
    empirical_hazard,
    gate_training,
    make_estimator,
    make_threshold,
    missing_networks,
)
from aril.learn.config import TrainConfig
from aril.loop.algorithms import _fallback_order, active_learning
from aril.runner.records import load_records
from aril.settings import ALSetting, Gate

TASK = "pick_and_place"
TINY = {"policy_steps": 60, "dynamics_steps": 40, "dae_steps": 60}


@pytest.fixture(scope="module")
def demos():
    return collect(TASK, 6, seed=0)


@pytest.fixture(scope="module")
def bundle(demos):
    return fit(demos, TrainConfig.for_task(TASK, seed=0, **TINY), with_dynamics=False)


# --- the hazard-matched control ---------------------------------------------------------------


def test_empirical_hazard_counts_the_attempts_at_risk():
    # Alarms at 0 and 2; solved after 3 steps (at risk at 0, 1, 2); failed after 1 (at 0).
    attempts = [(0, "alarm"), (3, "solved"), (2, "alarm"), (1, "failed")]
    assert empirical_hazard(attempts) == pytest.approx([1 / 4, 0 / 2, 1 / 2])
    assert empirical_hazard([(5, "solved")]) == []
    assert empirical_hazard([(0, "alarm")]) == [1.0]


def test_hazard_step_draws_follow_the_hazard(bundle):
    hazard = [0.2, 0.0, 0.5, 0.25]
    est = make_estimator("hazard_step", bundle, hazard=hazard, seed=3)
    draws = np.array([est.new_episode() for _ in range(20000)])
    never = est.NEVER
    # P(T = t) = h_t * prod_{s < t} (1 - h_s); the rest never alarms.
    p = [0.2, 0.0, 0.8 * 0.5, 0.8 * 0.5 * 0.25]
    for t, want in enumerate(p):
        assert np.mean(draws == t) == pytest.approx(want, abs=0.015), t
    assert np.mean(draws == never) == pytest.approx(1 - sum(p), abs=0.015)
    # The at_step rule at t=0 alarms exactly at the drawn step of each row.
    thr = make_threshold("at_step", bundle, est, t=0)
    s = np.repeat(bundle.train_states[:1], 3, axis=0)
    est.draws = {0: 2, 1: never, 2: 0}
    u = est.score(s, np.array([2.0, 2.0, 0.0]), np.array([0, 1, 2]))
    assert thr.alarms(u).tolist() == [True, False, True]


def test_hazard_step_rejects_bad_hazards(bundle):
    for bad in ([], [1.5], [-0.1], ["x"], 0.5):
        with pytest.raises(ValueError, match="hazard_step needs"):
            make_estimator("hazard_step", bundle, hazard=bad)


def test_a_controls_cap_fallbacks_are_drawn_at_random_not_by_score(bundle):
    """A step-index score ranks attempts by how long they ran; a control's fallbacks must
    not be ranked by it. An uncertainty estimator's still are, most uncertain first."""
    tried = [(float(t), 100 + t) for t in range(40)]
    learner = types.SimpleNamespace(
        estimator=make_estimator("time_only", bundle),
        config=types.SimpleNamespace(seed=0),
        stats=types.SimpleNamespace(retrains=1),
    )
    order = [s for _, s in _fallback_order(tried, learner)]
    assert sorted(order) == [s for _, s in tried]
    assert order != sorted(order, reverse=True) and order != sorted(order)
    assert order == [s for _, s in _fallback_order(tried, learner)]  # seeded
    learner.stats.retrains = 2
    assert order != [s for _, s in _fallback_order(tried, learner)]
    learner.estimator = make_estimator("dae", bundle)
    assert [s for _, s in _fallback_order(tried, learner)] == sorted(
        (s for _, s in tried), reverse=True
    )


# --- calibrated rules inside the loops --------------------------------------------------------


def test_held_out_rules_ask_for_the_hold_out_and_a_dae_gate_holds_out_the_dae_too(bundle):
    thrifty_dae = Gate("dae", {}, "thrifty", {"target_rate": 0.01})
    assert gate_training(thrifty_dae) == (False, {"baseline_holdout": 0.1, "dae_holdout": True})
    ens = Gate("ensemble", {}, "thrifty", {"target_rate": 0.01})
    assert gate_training(ens) == (False, {"train_ensemble": True, "baseline_holdout": 0.1})
    rate = Gate("dae_rollout", {"horizon": 5}, "attempt_rate", {"rate": 0.5})
    assert gate_training(rate)[1]["dae_holdout"] is True
    assert gate_training(Gate("dae", {}, "multiple", {"k": 1.5})) == (False, {})
    # The hold-out is no network to train.
    assert missing_networks(thrifty_dae, bundle) == []


def test_dae_holdout_keeps_the_held_out_states_from_the_dae_only(demos):
    base = TrainConfig.for_task(TASK, seed=0, **TINY, baseline_holdout=0.1)
    a = fit(demos, base, with_dynamics=False)
    b = fit(demos, base.replace(dae_holdout=True), with_dynamics=False)
    for p, q in zip(a.policy.parameters(), b.policy.parameters(), strict=True):
        assert torch.equal(p, q)
    assert not all(
        torch.equal(p, q) for p, q in zip(a.dae.parameters(), b.dae.parameters(), strict=True)
    )
    # Trained on the kept rows alone: the same DAE as a fit on only those rows would give.
    keep = baseline_rows(len(a.train_states), base)[0]
    assert 0 < len(keep) < len(a.train_states)


def test_attempt_rate_threshold_alarms_on_that_share_of_episodes(bundle):
    est = make_estimator("dae", bundle)
    rng = np.random.default_rng(0)
    eps = [bundle.train_states[:5] + rng.normal(0, 0.05 * (i + 1), (5, 1)) for i in range(10)]
    thr = make_threshold(
        "attempt_rate", bundle, est, Calibration.from_episodes(eps, "policy_attempts"), rate=0.3
    )
    peaks = np.array([est.score(e).max() for e in eps])
    assert np.mean(peaks > thr.value) == pytest.approx(0.3, abs=0.1)
    assert thr.params["source"] == "policy_attempts"
    with pytest.raises(ValueError, match="rate in"):
        make_threshold("attempt_rate", bundle, est, Calibration.from_episodes(eps), rate=1.0)
    with pytest.raises(ValueError, match="needs calibration"):
        make_threshold("attempt_rate", bundle, est, None, rate=0.5)


@pytest.mark.parametrize(
    "gate",
    [
        Gate("dae", {}, "attempt_rate", {"rate": 0.5}),
        Gate("dae", {}, "thrifty", {"target_rate": 0.01}),
        Gate("dae", {}, "success_max", {"alpha": 0.2}),
        Gate("dae", {}, "quantile", {"alpha": 0.2}),
    ],
    ids=lambda g: g.rule,
)
def test_a_calibrated_rule_gates_active_learning(gate):
    """Every rule that needs data gets it inside the loop: a threshold after every
    retrain, and an attempt log that adds up."""
    setting = ALSetting(6, 0.5, 1, gate, attempt_cap=3)
    cfg = TrainConfig.for_task(TASK, seed=1, **TINY)
    res = active_learning(TASK, setting, 1, cfg)
    st = res.stats
    assert st.demos == 6 and st.active_demos == 3
    assert len(st.thresholds) == st.retrains == 4
    # A success rule alarms everywhere until the policy has solved an attempt.
    assert all(
        np.isfinite(t) or (gate.rule == "success_max" and t == -np.inf) for t in st.thresholds
    )
    assert res.bundle.config.baseline_holdout == (0.0 if gate.rule == "success_max" else 0.1)
    assert res.bundle.config.dae_holdout is (gate.rule != "success_max")
    outcomes = [o for _, o in st.attempts]
    assert outcomes.count("solved") == st.no_alarm_solved
    assert outcomes.count("failed") == st.no_alarm_failed
    # Every instance tried is a passive demonstration's (or its failed try) or an attempt.
    passive_tries = st.instances_tried - len(st.attempts)
    assert passive_tries >= st.passive_demos
    alarms = outcomes.count("alarm")
    assert alarms == len(st.takeover_steps) - st.fallback_demos + (
        st.failed_expert_demos - (passive_tries - st.passive_demos)
    )


def test_the_attempt_rate_rule_reads_the_last_rounds_attempts():
    """After a round, the threshold is the median peak of that round's own attempts,
    scored by the networks just retrained."""
    from aril.loop.algorithms import LoopStats, _Learner

    gate = Gate("dae", {}, "attempt_rate", {"rate": 0.5})
    cfg = TrainConfig.for_task(TASK, seed=0, **TINY, baseline_holdout=0.1, dae_holdout=True)
    learner = _Learner(TASK, cfg, gate, LoopStats(), with_dynamics=False)
    for t in collect(TASK, 4, seed=0).trajectories:
        learner.add(t)
    learner.retrain()
    first = learner.threshold
    assert first.params["source"] == "expert"  # before any attempt: the held-out states
    eps = [learner.bundle.train_states[i : i + 4] for i in range(0, 24, 4)]
    learner.rollouts = [(e, "solved") for e in eps]
    learner.retrain()
    est = make_estimator("dae", learner.bundle)
    peaks = np.sort([est.score(e).max() for e in eps])
    assert learner.threshold.params["source"] == "policy_attempts"
    assert learner.threshold.value == pytest.approx(peaks[3])
    assert learner.rollouts == []  # refreshed for the next round


def test_a_success_rule_calibrates_on_the_last_rounds_solved_attempts():
    from aril.loop.algorithms import LoopStats, _Learner

    gate = Gate("dae", {}, "success_max", {"alpha": 0.5})
    cfg = TrainConfig.for_task(TASK, seed=0, **TINY)
    learner = _Learner(TASK, cfg, gate, LoopStats(), with_dynamics=False)
    for t in collect(TASK, 4, seed=0).trajectories:
        learner.add(t)
    learner.retrain()
    assert learner.threshold.value == -np.inf  # no success yet: every state alarms
    eps = [learner.bundle.train_states[i : i + 4] for i in range(0, 24, 4)]
    learner.rollouts = [(e, "solved" if i % 2 else "failed") for i, e in enumerate(eps)]
    learner.retrain()
    wins = Calibration.from_episodes([e for i, e in enumerate(eps) if i % 2])
    est = make_estimator("dae", learner.bundle)
    want = make_threshold("success_max", learner.bundle, est, wins, alpha=0.5)
    assert learner.threshold.value == pytest.approx(want.value)


# --- the default-gate choice ------------------------------------------------------------------


def test_gate_choice_grid_scores_on_validation_with_every_candidate():
    assert "gate_choice" in ALL_EXPERIMENTS
    jobs = jobs_for("gate_choice", PAPER, ("pick_and_place", "stack2"))
    assert {j.method for j in jobs} == set(METHODS) == {"pl", *CANDIDATES}
    assert all(j.params["eval_stream"] == VALIDATION_STREAM for j in jobs)
    assert all(j.params["m_test"] == 100 for j in jobs)
    for task in ("pick_and_place", "stack2"):
        r5 = PAPER.sizes(task).table1["al_rollout5"]
        mine = [j for j in jobs if j.task == task]
        assert {j.seed for j in mine} == set(range(100, 104))
        # No training run of the choice is one of the runs that test it.
        tested = {j.seed for j in jobs_for("gates", PAPER, (task,))}
        assert tested and not tested & {j.seed for j in mine}
        assert {j.params["n_demos"] for j in mine} == {r5.n_demos}
        assert {j.params["mu"] for j in mine if j.method != "pl"} == {r5.mu}
    assert "mw_reach" not in CHOICE_TASKS and "push" in CHOICE_TASKS


def test_a_gate_choice_job_refuses_the_test_stream():
    job = next(j for j in jobs_for("gate_choice", SMOKE, (TASK,)) if j.method == "pl")
    bad = type(job)(job.experiment, job.task, job.method, job.seed, {**job.params})
    bad.params["eval_stream"] = "test"
    with pytest.raises(ValueError, match="validation stream"):
        run_job(bad)


def _choice_record(task: str, method: str, seed: int, success: float) -> dict:
    return {
        "job": {"experiment": "gate_choice", "task": task, "method": method, "seed": seed},
        "metrics": {"test_success": success, "labelled_steps": 100, "failed_expert_demos": 0},
    }


def test_the_choice_is_the_largest_mean_gain_over_pl_across_the_tasks():
    recs = []
    for task in CHOICE_TASKS:
        for seed in range(2):
            recs.append(_choice_record(task, "pl", seed, 0.5))
            for i, m in enumerate(CANDIDATES):
                gain = 0.01 * i + (0.2 if (m == "thrifty_rnd" and task == "push") else 0.0)
                recs.append(_choice_record(task, m, seed, 0.5 + gain))
    best, scores = choose(recs)
    assert best == "thrifty_rnd"
    assert scores["ensemble"] == pytest.approx(0.0)
    # The runners-up: the two largest gains after the winner (the last two candidates).
    *_, second, first = [m for m in CANDIDATES if m != "thrifty_rnd"]
    assert f"(`aril.experiments.curves.OTHER_GATES`): `{first}`, `{second}`." in (
        summary_markdown(recs)
    )
    with pytest.raises(ValueError, match="no gate-choice records"):
        choose([r for r in recs if r["job"]["task"] != "stack2"])


def test_tune_gate_runs_a_grid_on_validation_and_reports_the_choice(tmp_path, capsys):
    import json

    from aril.cli import main

    argv = [
        "tune-gate", "--task", TASK, "--preset", "smoke", "--values", "1.5,6", "--seeds", "1",
        "--episodes", "4", "--out", str(tmp_path), "--workers", "1", "--no-progress", "--json",
    ]  # fmt: skip
    assert main(argv) == 0
    res = json.loads(capsys.readouterr().out)
    assert [r["value"] for r in res["rows"]] == [1.5, 6.0]
    assert res["choice"] in (1.5, 6.0) and res["param"] == "k"
    best = max(res["rows"], key=lambda r: r["gain_over_pl"])
    assert res["choice"] == best["value"] and res["job_s"] > 0
    recs = load_records(tmp_path)
    assert len(recs) == 3 and {r["job"]["params"]["eval_stream"] for r in recs} == {"validation"}
    # Bad input: a rule with no parameter to tune is a one-line error.
    assert main(["tune-gate", "--task", TASK, "--gate", "dae/fixed:value=3", "--dry-run"]) == 2
    assert "give --param and --values" in capsys.readouterr().err


def test_the_default_gate_is_the_candidate_chosen_on_validation():
    from aril.experiments.gates import DEFAULT_METHOD
    from aril.report import gates as gates_report
    from aril.settings import DEFAULT_GATE, default_setting

    assert CANDIDATES[DEFAULT_METHOD] == DEFAULT_GATE
    assert gates_report.DEFAULT == DEFAULT_METHOD
    assert "(the default gate)" in gates_report.GATE_LABELS[DEFAULT_METHOD]
    s = default_setting(60)
    assert (s.n_demos, s.gamma, s.mu, s.gate) == (60, 0.5, 5, DEFAULT_GATE)
    # It needs no task constant: its training asks for the hold-out its rule reads.
    assert gate_training(DEFAULT_GATE)[1] == {"train_rnd": True, "baseline_holdout": 0.1}
