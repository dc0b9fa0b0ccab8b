"""The runtime monitor: actions, alarms, fail-safe behaviour and traces."""

from __future__ import annotations

import numpy as np
import pytest

from aril.data.demos import collect
from aril.envs import make_env
from aril.gate.fitting import fit
from aril.gate.monitor import Monitor
from aril.gate.uncertainty import Threshold, make_estimator, multiple_threshold
from aril.learn.bundle import ModelBundle
from aril.learn.config import TrainConfig

TASK = "pick_and_place"


@pytest.fixture(scope="module")
def bundle() -> ModelBundle:
    return fit(
        collect(TASK, 15, seed=0),
        TrainConfig.for_task(TASK, policy_steps=300, dae_steps=300, dynamics_steps=200),
    )


@pytest.fixture(scope="module")
def states(bundle) -> np.ndarray:
    return bundle.train_states[:6].copy()


class _Broken:
    name, params, key = "broken", {}, "broken"

    def score(self, states):
        raise RuntimeError("sensor offline")


def test_step_returns_policy_action_score_and_alarm(bundle, states):
    est = make_estimator("dae", bundle)
    u_ref = est.score(states)
    t = Threshold(float(np.median(u_ref)), "multiple", est.key)
    mon = Monitor.from_parts(bundle, est, t)
    mon.reset(batch_size=len(states))
    a, u, alarm = mon.step_batch(states)
    np.testing.assert_array_equal(a, bundle.act(states))
    np.testing.assert_array_equal(u, u_ref)
    np.testing.assert_array_equal(alarm, u_ref > t.value)
    assert alarm.any() and not alarm.all()
    first = [tr.first_alarm for tr in mon.traces]
    assert first == [0 if x else None for x in alarm]
    reasons = [tr.reasons for tr in mon.traces]
    assert all(
        ("above threshold" in r[0][1]) == bool(x) for r, x in zip(reasons, alarm, strict=True) if r
    )


def test_single_env_step_and_trace(bundle, states):
    mon = Monitor.from_parts(bundle, make_estimator("dae", bundle), None)
    for s in states[:3]:
        a, u, alarm = mon.step(s)
        assert a.shape == (4,) and isinstance(u, float) and alarm is False
    assert mon.trace.steps == 3 and mon.trace.first_alarm is None
    assert len(mon.trace.uncertainty) == 3
    mon.reset()
    assert mon.trace.steps == 0


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_alarm_on_non_finite_state(bundle, states, bad):
    mon = Monitor.from_parts(bundle, make_estimator("dae", bundle), None)  # no threshold at all
    s = states[0].copy()
    s[4] = bad
    a, u, alarm = mon.step(s)
    assert alarm is True
    np.testing.assert_array_equal(a, np.zeros(4))
    assert np.isnan(u)
    step, reason = mon.trace.reasons[0]
    assert step == 0 and "non-finite state" in reason and "cube0_pos_y" in reason
    # In a batch only the bad row alarms; the others go on.
    mon.reset(batch_size=3)
    batch = states[:3].copy()
    batch[1, 0] = np.nan
    a, u, alarm = mon.step_batch(batch)
    np.testing.assert_array_equal(alarm, [False, True, False])
    np.testing.assert_array_equal(a[[0, 2]], bundle.act(states[[0, 2]]))


def test_alarm_when_the_estimator_fails(bundle, states):
    mon = Monitor.from_parts(bundle, _Broken(), None)
    _, u, alarm = mon.step(states[0])
    assert alarm is True and np.isnan(u)
    assert "estimator error: RuntimeError: sensor offline" in mon.trace.reasons[0][1]


def test_alarm_on_non_finite_score(bundle, states):
    class _Nan:
        name, params, key = "nan", {}, "nan"

        def score(self, s):
            return np.full(len(s), np.nan)

    mon = Monitor.from_parts(bundle, _Nan(), Threshold(1.0, "multiple", "nan"))
    _, _, alarm = mon.step(states[0])
    assert alarm is True and "non-finite uncertainty" in mon.trace.reasons[0][1]


def test_rows_and_restart(bundle, states):
    est = make_estimator("dae", bundle)
    mon = Monitor.from_parts(bundle, est, Threshold(-1.0, "multiple", est.key))  # everything alarms
    mon.reset(batch_size=3)
    mon.step_batch(states[:3])
    mon.step_batch(states[[0, 2]], rows=[0, 2])  # row 1 finished
    assert [t.steps for t in mon.traces] == [2, 1, 2]
    done = mon.restart(1)
    assert done.steps == 1 and done.first_alarm == 0 and mon.traces[1].steps == 0
    # The threshold reason is recorded once per episode, not at every step.
    assert len(mon.traces[0].reasons) == 1
    with pytest.raises(ValueError, match="2 states but 1 rows"):
        mon.step_batch(states[:2], rows=[0])


def test_monitor_runs_an_env_episode(bundle):
    env = make_env(TASK)
    env.reset(seed=11)
    est = make_estimator("dae_rollout", bundle, horizon=5)
    mon = Monitor.from_parts(bundle, est, multiple_threshold(bundle, est, 6.0))
    done = False
    while not done:
        a, _, _ = mon.step(env.flat_state())
        _, _, solved, truncated, _ = env.step(a)
        done = solved or truncated
    tr = mon.trace
    assert tr.steps == env.steps
    assert np.all(np.isfinite(tr.uncertainty))
    assert tr.to_dict()["first_alarm"] == tr.first_alarm


# --- evaluation (runs through the monitor) ---------------------------------------------------


def test_evaluate_in_lockstep_is_reproducible(bundle):
    from aril.loop.evaluate import evaluate_policy

    est = make_estimator("dae", bundle)
    thr = multiple_threshold(bundle, est, 1.5)
    many = evaluate_policy(bundle, TASK, 6, seed=0, estimator=est, threshold=thr, n_envs=4)
    again = evaluate_policy(
        bundle, TASK, 6, seed=0, estimator=make_estimator("dae", bundle), threshold=thr, n_envs=4
    )
    np.testing.assert_array_equal(many.success, again.success)
    np.testing.assert_array_equal(many.steps, again.steps)
    for a, b in zip(many.traces, again.traces, strict=True):
        assert a.uncertainty == b.uncertainty and a.alarms == b.alarms
    # One env at a time sees the same instances. Its float32 matrix products round in another
    # order than the batched ones, and contact physics amplifies that over an episode, so
    # only the start of each episode is compared.
    one = evaluate_policy(
        bundle, TASK, 6, seed=0, estimator=make_estimator("dae", bundle), threshold=thr, n_envs=1
    )
    for a, b in zip(many.traces, one.traces, strict=True):
        np.testing.assert_allclose(a.uncertainty[:3], b.uncertainty[:3], rtol=1e-4)
    # Alarms do not stop an episode: every trace runs to the episode's true end.
    assert [t.steps for t in many.traces] == list(many.steps)
    assert all(s == 50 for s, ok in zip(many.steps, many.success, strict=True) if not ok)
    d = many.to_dict()
    assert d["success_rate"] == many.success_rate
    assert len(d["uncertainty"]["peak"]) == 6
    assert d["uncertainty"]["first_alarm"] == [t.first_alarm for t in many.traces]
    assert d["threshold"]["rule"] == "multiple"


def test_evaluate_uses_the_fixed_held_out_set(bundle):
    from aril.data.demos import held_out_seeds
    from aril.loop.evaluate import evaluate_policy

    r = evaluate_policy(bundle, TASK, 3, keep_states=True)
    assert r.instance_seeds == held_out_seeds(3)
    assert r.traces is None
    # The kept states are the ones the policy acted in, from each instance's start.
    env = make_env(TASK)
    env.reset(seed=held_out_seeds(3)[1])
    assert [len(x) for x in r.states] == list(r.steps)
    np.testing.assert_array_equal(r.states[1][0], env.flat_state())
    # Every control step counts, the 20 gripper-randomising ones of each instance too.
    assert r.physics_steps == int(r.steps.sum()) + 3 * 20
    assert all(s % 2 == 1 for s in evaluate_policy(bundle, TASK, 3, seed=4).instance_seeds)


def test_evaluate_rejects_bad_input(bundle):
    from aril.loop.evaluate import evaluate_policy

    with pytest.raises(ValueError, match="for task 'pick_and_place', not 'stack2'"):
        evaluate_policy(bundle, "stack2", 3)
    with pytest.raises(ValueError, match="episodes must be a positive integer, got 0"):
        evaluate_policy(bundle, TASK, 0)
    with pytest.raises(ValueError, match="seed must be a non-negative integer, got -1"):
        evaluate_policy(bundle, TASK, 2, seed=-1)
    with pytest.raises(ValueError, match="needs an estimator"):
        evaluate_policy(bundle, TASK, 2, threshold=Threshold(1.0, "multiple", "dae"))
