"""The learning loops on tiny budgets: exact budgets, takeover bookkeeping, determinism."""

import numpy as np
import pytest

from aril.learn.config import TrainConfig
from aril.loop.algorithms import active_learning, manual_active_learning, passive_learning
from aril.settings import ALSetting, Gate, al_setting

TINY = {"policy_steps": 60, "dynamics_steps": 40, "dae_steps": 60}


def cfg(seed: int = 0) -> TrainConfig:
    return TrainConfig.for_task("pick_and_place", seed=seed, **TINY)


@pytest.fixture(scope="module")
def al_result():
    return active_learning("pick_and_place", al_setting(6, 0.5, 2, 1.5, 0), seed=1, config=cfg(1))


def test_passive_learning_spends_exactly_its_budget():
    res = passive_learning("pick_and_place", 5, seed=0, config=cfg())
    assert len(res.dataset) == 5 == res.stats.demos == res.stats.passive_demos
    assert all(t.source == "passive" and t.takeover_step == 0 for t in res.dataset.trajectories)
    assert res.stats.retrains == 1
    assert res.stats.expert_steps == res.dataset.n_transitions


def test_active_learning_spends_exactly_its_budget(al_result):
    st = al_result.stats
    assert len(al_result.dataset) == 6 == st.demos
    assert (st.passive_demos, st.active_demos) == (3, 3)
    # 1 initial training + one per round of mu = 2 (rounds of 2 and 1 demos).
    assert st.retrains == 1 + 2 == len(st.thresholds)
    assert st.instances_tried >= 6


def test_active_learning_records_takeover_step_and_source(al_result):
    active = [t for t in al_result.dataset.trajectories if t.source == "active"]
    assert len(active) == 3
    assert [t.takeover_step for t in active] == al_result.stats.takeover_steps
    for t in active:
        # A takeover demonstration starts at the state the learner reached.
        assert t.takeover_step >= 0 and t.success
    passive = [t for t in al_result.dataset.trajectories if t.source == "passive"]
    assert [t.takeover_step for t in passive] == [0, 0, 0]


def test_active_learning_shares_passive_demos_with_pl(al_result):
    pl = passive_learning("pick_and_place", 6, seed=1, config=cfg(1))
    for a, b in zip(al_result.dataset.trajectories[:3], pl.dataset.trajectories[:3], strict=True):
        assert a.instance == b.instance
        np.testing.assert_array_equal(a.states, b.states)


class _AlarmAtStep:
    """A test estimator: familiar (0) on batches (the train-set statistics) and on the
    first ``STEP`` states of an episode, then unfamiliar: the monitor alarms at step ``STEP``.
    It counts the single-state calls the monitor makes, one per control step."""

    STEP = 3
    name = "alarm_at_step"
    key = "alarm_at_step"

    def __init__(self, bundle):
        self.params = {}
        self.calls = 0

    def score(self, states):
        if states.shape[0] > 1:
            return np.zeros(states.shape[0])
        self.calls += 1
        if self.calls > self.STEP:
            self.calls = 0
            return np.ones(1)
        return np.zeros(1)


def _al_with_test_estimator(monkeypatch, estimator_cls, **kwargs):
    """Four-demo AL (two active) on seed 2, scored by a test estimator registered for it."""
    from aril.gate import uncertainty

    monkeypatch.setitem(uncertainty.ESTIMATORS, estimator_cls.name, estimator_cls)
    return active_learning(
        "pick_and_place",
        ALSetting(4, 0.5, 2, Gate(estimator_cls.name, {}, "multiple", {"k": 1.5}), **kwargs),
        seed=2,
        config=cfg(2),
    )


def test_takeover_mid_episode_is_recorded(monkeypatch):
    res = _al_with_test_estimator(monkeypatch, _AlarmAtStep)
    st = res.stats
    assert st.active_demos == 2
    # Each attempt alarms at its fourth state unless the agent solved it first.
    assert st.takeover_steps == [_AlarmAtStep.STEP] * 2
    active = [t for t in res.dataset.trajectories if t.source == "active"]
    assert [t.takeover_step for t in active] == [_AlarmAtStep.STEP] * 2
    for t in active:
        # The expert starts where the learner stopped, three policy steps in: not at the
        # instance's start, which a fresh env shows.
        from aril.envs import make_env

        env = make_env("pick_and_place")
        env.reset(options={"instance": t.instance})
        assert not np.array_equal(env.flat_state(), t.states[0])
        assert t.success


class _AlwaysAlarm:
    """A test estimator: familiar (0) on batches (the train-set statistics), unfamiliar (1)
    on every single state the monitor scores."""

    name = key = "always_alarm"

    def __init__(self, bundle):
        self.params = {}

    def score(self, states):
        return np.zeros(states.shape[0]) if states.shape[0] > 1 else np.ones(1)


@pytest.mark.parametrize("grace", [0, 2])
def test_grace_steps_delay_the_takeover(monkeypatch, grace):
    res = _al_with_test_estimator(monkeypatch, _AlwaysAlarm, grace_steps=grace)
    # Every attempt alarms at its first state; the grace period moves the takeover on.
    assert res.stats.takeover_steps == [grace, grace]
    active = [t for t in res.dataset.trajectories if t.source == "active"]
    assert [t.takeover_step for t in active] == [grace, grace]


def test_gamma_one_starts_from_no_model():
    res = active_learning("pick_and_place", al_setting(3, 1.0, 2, 1.5, 0), seed=0, config=cfg())
    st = res.stats
    assert st.passive_demos == 0 and st.active_demos == 3
    # With no model yet, the first round's instances alarm at their first state.
    assert st.takeover_steps[:2] == [0, 0]


def test_manual_active_learning_spends_exactly_its_budget():
    res = manual_active_learning(
        "pick_and_place", al_setting(6, 0.5, 2, 1.5, 0), seed=0, config=cfg()
    )
    st = res.stats
    assert len(res.dataset) == 6
    assert (st.passive_demos, st.active_demos) == (3, 3)
    manual = [t for t in res.dataset.trajectories if t.source == "manual"]
    assert len(manual) == 3 and all(t.takeover_step == 0 for t in manual)
    assert st.instances_tried == 3 + 3 + st.rejected


def test_same_seed_same_loop():
    s = al_setting(4, 0.5, 2, 1.5, 0)
    a = active_learning("pick_and_place", s, seed=3, config=cfg(3))
    b = active_learning("pick_and_place", s, seed=3, config=cfg(3))
    assert a.stats.takeover_steps == b.stats.takeover_steps
    assert a.stats.thresholds == b.stats.thresholds
    for x, y in zip(a.dataset.trajectories, b.dataset.trajectories, strict=True):
        np.testing.assert_array_equal(x.states, y.states)


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"attempt_cap": 0}, "attempt_cap.*0"),
        ({"grace_steps": -1}, "grace_steps.*-1"),
        ({"gate": "dae"}, "gate must be a Gate"),
    ],
)
def test_bad_setting_arguments(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        ALSetting(
            **{
                "n_demos": 4,
                "gamma": 0.5,
                "mu": 2,
                "gate": al_setting(4, 0.5, 2, 1.5, 0).gate,
                **kwargs,
            }
        )


def test_negative_budget_is_refused():
    with pytest.raises(ValueError, match="-2"):
        passive_learning("pick_and_place", -2, seed=0)
    with pytest.raises(ValueError, match="-1"):
        al_setting(-1, 0.5, 2, 1.5, 0)


class _CubeX:
    """A test estimator that never alarms: the score of a state is its cube's x position
    (about 1.2-1.5 m), and the threshold, k = 1.5 times the train-set mean of that, sits far
    above every score. Every attempt therefore ends without an alarm, and every proposal is
    rejected: only the cap fallbacks can gather active demonstrations."""

    name = key = "cube_x"

    def __init__(self, bundle):
        self.params = {}

    def score(self, states):
        return np.asarray(states, dtype=np.float64)[:, 3].copy()


def _never_alarming(monkeypatch):
    from aril.gate import uncertainty

    monkeypatch.setitem(uncertainty.ESTIMATORS, _CubeX.name, _CubeX)
    return Gate(_CubeX.name, {}, "multiple", {"k": 1.5})


def test_autonomous_al_cap_fallbacks_spend_the_budget(monkeypatch):
    gate = _never_alarming(monkeypatch)
    s = ALSetting(6, 0.5, 2, gate, attempt_cap=2)
    res = active_learning("pick_and_place", s, seed=4, config=cfg(4))
    st = res.stats
    # 3 active demonstrations in rounds of 2 and 1: each round tries cap x need instances,
    # none alarms, and the round falls back to full demonstrations of the tried ones.
    assert (st.passive_demos, st.active_demos, st.fallback_demos) == (3, 3, 3)
    assert st.cap_hits == 2 and st.takeover_steps == [0, 0, 0]
    assert st.no_alarm_solved + st.no_alarm_failed == 2 * 2 + 2 * 1
    assert st.instances_tried == 3 + 6
    active = [t for t in res.dataset.trajectories if t.source == "active"]
    assert len(active) == 3 and all(t.takeover_step == 0 and t.success for t in active)


def test_manual_al_takes_the_most_uncertain_rejected_proposal(monkeypatch):
    from aril.envs import make_env, sample_instance
    from aril.loop.algorithms import MANUAL_STREAM, _seed_stream

    gate = _never_alarming(monkeypatch)
    s = ALSetting(4, 0.5, 2, gate, attempt_cap=3)
    res = manual_active_learning("pick_and_place", s, seed=5, config=cfg(5))
    st = res.stats
    assert (st.active_demos, st.fallback_demos, st.cap_hits) == (2, 2, 2)
    assert st.rejected == 2 * 3
    # Each accepted proposal is the one of its 3 whose initial state scored highest.
    seeds = _seed_stream(5, MANUAL_STREAM)
    env = make_env("pick_and_place")
    accepted = [t.instance.seed for t in res.dataset.trajectories if t.source == "manual"]
    for got in accepted:
        batch = [next(seeds) for _ in range(3)]
        scores = []
        for b in batch:
            env.reset(options={"instance": sample_instance("pick_and_place", b)})
            scores.append(env.flat_state()[3])
        assert got == batch[int(np.argmax(scores))]
