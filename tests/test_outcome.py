"""Issue 33's outcome signals (aril.gate.outcome): ThriftyDAgger's risk, the
point-of-no-return classifier, the novelty-or-signal gate, and the loop that feeds them."""

from __future__ import annotations

import numpy as np
import pytest

from aril.data.demos import collect
from aril.data.holdout import baseline_rows
from aril.experiments.gates import CANDIDATES
from aril.gate.fitting import fit
from aril.gate.outcome import OutcomeLog, fit_outcomes, signals_of
from aril.gate.uncertainty import build_gate, gate_training, make_estimator
from aril.learn.classify import train_outcome
from aril.learn.config import TrainConfig
from aril.loop.algorithms import active_learning
from aril.runner.results import loop_metrics
from aril.settings import ALSetting, Gate

TASK = "pick_and_place"
TINY = {"policy_steps": 60, "dynamics_steps": 40, "dae_steps": 60, "rnd_steps": 300}
THRIFTY_DAE = Gate("dae", {}, "thrifty", {"target_rate": 0.01})


@pytest.fixture(scope="module")
def bundle():
    demos = collect(TASK, 6, seed=0)
    # The hold-out every novelty_or gate trains with (gate_training).
    extra = gate_training(CANDIDATES["thrifty_risk"])[1]
    cfg = TrainConfig.for_task(TASK, seed=0, **TINY, **extra)
    return fit(demos, cfg, with_dynamics=False)


def _far(bundle, n, scale=4.0, seed=1):
    """States far from the demonstrations: each feature moved by ``scale`` stds."""
    rng = np.random.default_rng(seed)
    s = bundle.train_states[rng.integers(len(bundle.train_states), size=n)].copy()
    return s + scale * bundle.state_normalizer.std * rng.choice([-1.0, 1.0], size=s.shape)


def _failure_log(bundle, n=4):
    """A log whose failed expert demonstrations and failed robot attempts sit far from the
    data, so that a classifier that learns anything tells them apart."""
    log = OutcomeLog()
    a = np.zeros((30, bundle.spec.action_dim))
    for i in range(n):
        log.failed_expert.append((_far(bundle, 30, seed=10 + i), a))
        log.add_attempt(_far(bundle, 30, seed=20 + i), a, solved=False)
    log.add_attempt(bundle.train_states[:30], bundle.train_actions[:30], solved=True)
    return log


def test_train_outcome_separates_two_classes_and_rejects_bad_labels():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(600, 3)).astype(np.float32)
    y = (x[:, 0] + 0.5 * x[:, 1] > 0.8).astype(float)  # about a quarter positive
    cfg = TrainConfig.for_task(TASK, seed=0)
    net, stats = train_outcome("probe", x, y, cfg)
    import torch

    with torch.no_grad():
        pred = (net(torch.from_numpy(x)).numpy()[:, 0] > 0).astype(float)
    assert np.mean(pred == y) > 0.95
    assert stats["final_loss"] < stats["first_loss"]
    with pytest.raises(ValueError, match="0 or 1"):
        train_outcome("probe", x, np.full(600, 0.5), cfg)
    with pytest.raises(ValueError, match="inputs and"):
        train_outcome("probe", x, y[:10], cfg)


def test_risk_and_ponr_learn_where_failure_lies(bundle):
    models = fit_outcomes(bundle, _failure_log(bundle))
    assert models.two_classes("risk") and models.two_classes("ponr")
    assert models.info["log"] == {"failed_expert": 4, "robot_solved": 1, "robot_failed": 4}
    held = baseline_rows(len(bundle.train_states), bundle.config)[1]
    for name in ("risk", "ponr"):
        est = make_estimator(name, bundle, outcome=models)
        near = est.score(bundle.train_states[held])
        far = est.score(_far(bundle, 200, seed=99))
        assert np.all((near >= 0) & (near <= 1)) and np.all((far >= 0) & (far <= 1))
        assert np.median(far) > 0.9 > 0.1 > np.median(near), name


@pytest.mark.parametrize("name", ["risk", "ponr", "novelty_or"])
def test_outcome_scores_are_batched_and_consistent(bundle, name):
    models = fit_outcomes(bundle, _failure_log(bundle))
    params = {"signal": "risk"} if name == "novelty_or" else {}
    s = bundle.train_states[:40]
    u = make_estimator(name, bundle, outcome=models, **params).score(s)
    assert u.shape == (40,) and u.dtype == np.float64
    assert np.all(np.isfinite(u)) and np.all(u >= 0)
    fresh = make_estimator(name, bundle, outcome=models, **params)
    one = np.array([fresh.score(s[i : i + 1])[0] for i in range(3)])
    np.testing.assert_allclose(one, u[:3], rtol=1e-4)
    with pytest.raises(ValueError, match=r"\(B, 31\)"):
        fresh.score(s[:, :30])


def test_outcome_estimators_need_their_classifier(bundle):
    for name in ("risk", "ponr"):
        with pytest.raises(ValueError, match=f"the '{name}' estimator needs its classifier"):
            make_estimator(name, bundle)
    with pytest.raises(ValueError, match="novelty_or signal"):
        make_estimator("novelty_or", bundle, signal="novelty")


def test_novelty_or_is_thrifty_dae_until_the_signal_has_seen_a_failure(bundle):
    gate = CANDIDATES["thrifty_risk"]
    one_class = fit_outcomes(bundle, OutcomeLog(), ("risk",))
    assert not one_class.two_classes("risk")
    est, thr = build_gate(gate, bundle, models={"outcome": one_class})
    assert not est.signal_active and est.thresholds[1] == float("inf")
    ref, ref_thr = build_gate(THRIFTY_DAE, bundle)
    assert est.thresholds[0] == ref_thr.value
    states = np.concatenate([bundle.train_states, _far(bundle, 100, scale=0.5)])
    assert np.array_equal(thr.alarms(est.score(states)), ref_thr.alarms(ref.score(states)))

    # With failures logged the signal alarms where novelty alone does not.
    two = fit_outcomes(bundle, _failure_log(bundle), ("risk",))
    est2, thr2 = build_gate(gate, bundle, models={"outcome": two})
    assert est2.signal_active and np.isfinite(est2.thresholds[1])
    parts = est2.part_scores(states)
    assert np.array_equal(thr2.alarms(est2.score(states)), np.any(parts > 1.0, axis=1))


def test_signals_of_names_what_a_gate_learns():
    assert signals_of("novelty_or", {"signal": "ponr"}) == ("ponr",)
    assert signals_of("risk", {}) == ("risk",)
    assert signals_of("dae", {}) == ()
    dyn, extra = gate_training(CANDIDATES["thrifty_ponr"])
    assert not dyn and extra == {"baseline_holdout": 0.1, "dae_holdout": True}


def test_the_loop_logs_what_the_signals_learn_from():
    setting = ALSetting(4, 0.5, 1, CANDIDATES["thrifty_risk"])
    res = active_learning(TASK, setting, 0, TrainConfig.for_task(TASK, seed=0, **TINY))
    st = res.stats
    # One classifier per retrain, each trained on every kept row of that retrain's data.
    assert len(st.outcome_fits) == st.retrains == 3
    rows = [f["risk"]["rows"] for f in st.outcome_fits]
    assert rows == sorted(rows) and rows[0] > 0
    ended = sum(1 for _, o in st.attempts if o != "alarm")
    last = st.outcome_fits[-1]["log"]
    # Attempts of the final round come after the last fit that could see them.
    assert last["robot_solved"] + last["robot_failed"] <= ended
    assert last["failed_expert"] <= st.failed_expert_demos
    m = loop_metrics(res)
    assert m["outcome_fits"] == st.outcome_fits and m["signal_alarms"] == st.signal_alarms
    # A loop whose gate has no signal keeps the fields its records always had.
    plain = active_learning(
        TASK, ALSetting(4, 0.5, 1, THRIFTY_DAE), 0, TrainConfig.for_task(TASK, seed=0, **TINY)
    )
    assert "outcome_fits" not in loop_metrics(plain)
