"""The scripted experts: success from reset and after a takeover; failures are marked."""

import dataclasses

import numpy as np
import pytest

from aril.data.demos import collect, demonstrate, expert_check
from aril.envs import make_env, sample_instance
from aril.tasks import TASKS, make_expert


@pytest.mark.parametrize("task", ["pick_and_place", "stack2"])
def test_expert_succeeds_from_reset(task):
    res = expert_check(task, 12, seed=1)
    assert res["success_rate"] >= 11 / 12, res


@pytest.mark.parametrize("task", ["pick_and_place", "stack2"])
def test_expert_succeeds_after_takeover(task):
    res = expert_check(task, 12, seed=2, takeover=True)
    assert res["success_rate"] >= 10 / 12, res


def test_expert_takes_over_with_a_cube_in_hand_and_after_a_drop():
    env = make_env("pick_and_place", randomize_gripper=False)
    expert = make_expert("pick_and_place")
    # An instance with its goal high in the air, so that the expert has to lift the cube.
    seed = next(s for s in range(100) if sample_instance("pick_and_place", s).goal[2] > 0.65)
    env.reset(seed=seed)
    # Let the expert grasp and lift, then open the gripper mid-air: the cube drops.
    for _ in range(40):
        s = env.flat_state()
        holding = np.all(np.abs(s[6:9]) < 0.02) and s[5] > 0.47
        if holding:
            break
        env.step(expert(s))
    assert holding, "the expert never lifted the cube"
    snap = env.snapshot()
    traj = demonstrate(env, expert, source="active")  # takeover with the cube in hand
    assert traj is None or traj.success
    env.restore(snap)
    for _ in range(6):
        env.step(np.array([0.0, 0.0, 0.0, 1.0]))  # open: drop it
    traj = demonstrate(env, expert, source="active")
    assert traj is not None and traj.success
    assert traj.takeover_step == snap.step + 6


def test_expert_running_out_of_budget_is_marked_failed():
    env = make_env("stack2")
    env.reset(seed=0)
    traj = demonstrate(env, make_expert("stack2"), max_steps=5)
    assert traj is not None and len(traj) == 5 and not traj.success


def test_expert_is_a_function_of_the_state_alone():
    env = make_env("stack2")
    env.reset(seed=4)
    expert = make_expert("stack2")
    for _ in range(20):
        env.step(expert(env.flat_state()))
    s = env.flat_state()
    np.testing.assert_array_equal(expert(s), expert(s.copy()))


def test_collect_discards_and_replaces_failed_demos(monkeypatch):
    real = make_expert("pick_and_place")
    calls = {"episode": 0}

    def flaky(state):
        # Do nothing on every other episode, so that half the demos fail.
        if state[9] + state[10] > -1 and calls["episode"] % 2 == 1:
            return np.zeros(4)
        return real(state)

    from aril.data import demos as data

    original = data.demonstrate

    def counting(env, expert, **kw):
        out = original(env, expert, **kw)
        calls["episode"] += 1
        return out

    monkeypatch.setitem(
        TASKS, "pick_and_place", dataclasses.replace(TASKS["pick_and_place"], expert=flaky)
    )
    monkeypatch.setattr(data, "demonstrate", counting)
    ds = collect("pick_and_place", 4, seed=0)
    assert len(ds) == 4
    assert all(t.success for t in ds.trajectories)
    assert ds.metadata["failed_demos"] >= 3
