"""The robosuite family (Panda Lift, Stack, PickPlaceCan): instances, the lean step against
robosuite's own step, exact snapshots, the experts, bad input.

Skipped where robosuite is not installed. Episodes are tiny: robosuite's step costs ~10 ms,
and the first step in a fresh install compiles numba code for ~10 s.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

pytest.importorskip("robosuite")

from aril.tasks import registry_scope
from aril.tasks.registry import register_task
from aril.tasks.robosuite import task as rs_task
from aril.tasks.robosuite.env import RobosuiteEnv
from aril.tasks.robosuite.experts import make_expert
from aril.tasks.robosuite.instances import RobosuiteInstance
from aril.tasks.robosuite.specs import PROPRIO_DIM, SPECS
from aril.tasks.robosuite.tasks import TASKS

TASK_NAMES = tuple(SPECS)


@pytest.fixture(scope="module")
def envs():
    """Two envs per task (built once: a robosuite env costs ~0.3 s to make)."""
    made = {name: (RobosuiteEnv(name), RobosuiteEnv(name)) for name in TASK_NAMES}
    yield made
    for pair in made.values():
        for e in pair:
            e.close()


@pytest.fixture(scope="module")
def registered():
    with registry_scope():
        for t in TASKS:
            register_task(t)
        yield {t.name: t for t in TASKS}


def _rs_flat(obs: dict) -> np.ndarray:
    return np.concatenate([obs["robot0_proprio-state"], obs["object-state"]])


def _actions(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.uniform(-1.0, 1.0, 7) for _ in range(n)]


@pytest.mark.parametrize("name", TASK_NAMES)
def test_layout_names_robosuite_observation(envs, name):
    env = envs[name][0]
    s, _ = env.reset(seed=0)
    spec = SPECS[name]
    assert s.shape == (spec.state_dim,) == (len(spec.state_layout),)
    assert len(set(spec.state_layout)) == spec.state_dim
    active = [
        (k, o._data_shape[0])
        for k, o in env.rs._observables.items()
        if o.is_enabled() and o.is_active() and o.modality == "object"
    ]
    assert tuple(active) == spec.object_obs
    obs = env.rs._get_observations()
    np.testing.assert_array_equal(s[: spec.ramp_index], _rs_flat(obs))
    assert spec.state_layout[PROPRIO_DIM - 15 : PROPRIO_DIM - 12] == (
        "eef_pos_x",
        "eef_pos_y",
        "eef_pos_z",
    )
    assert spec.state_layout[-4:] == ("gripper_ramp", "goal_x", "goal_y", "goal_z")


@pytest.mark.parametrize("name", TASK_NAMES)
def test_instances_identical_across_envs(envs, name):
    e1, e2 = envs[name]
    inst = RobosuiteInstance(task=name, seed=7)
    s1, info1 = e1.reset(options={"instance": inst})
    s2, info2 = e2.reset(options={"instance": inst})
    np.testing.assert_array_equal(s1, s2)
    np.testing.assert_array_equal(info1["instance"].start, info2["instance"].start)
    np.testing.assert_array_equal(e1.data.qpos, e2.data.qpos)
    np.testing.assert_array_equal(e1.model.geom_size, e2.model.geom_size)  # Lift's cube size
    s3, _ = e2.reset(options={"instance": RobosuiteInstance(task=name, seed=8)})
    assert not np.array_equal(s1, s3)
    # An instance read back from a dataset replays exactly, and its recorded start is checked.
    back = RobosuiteInstance.from_dict(json.loads(json.dumps(info1["instance"].to_dict())))
    assert back == info1["instance"]
    s4, _ = e2.reset(options={"instance": back})
    np.testing.assert_array_equal(s1, s4)
    forged = back.with_start(back.start + 1e-9)
    with pytest.raises(ValueError, match="another start"):
        e2.reset(options={"instance": forged})


@pytest.mark.parametrize("name", TASK_NAMES)
def test_lean_step_equals_robosuite_step(envs, name):
    e1, e2 = envs[name]
    inst = RobosuiteInstance(task=name, seed=3)
    s, _ = e1.reset(options={"instance": inst})
    e2.reset(options={"instance": inst})
    expert, rng = make_expert(name), np.random.default_rng(1)
    # Random actions, then the noisy expert (contacts, a grasp, for Lift the lift itself).
    for t in range(40 if name == "rs_lift" else 15):
        a = (
            rng.uniform(-1.0, 1.0, 7)
            if t < 8
            else np.clip(expert(s) + rng.normal(0, 0.1, 7), -1, 1)
        )
        s, solved, _ = e1.advance(a)
        obs, _, _, _ = e2.reference_step(a)
        np.testing.assert_array_equal(s[: SPECS[name].ramp_index], _rs_flat(obs))
        np.testing.assert_array_equal(s, e2.flat_state())
        assert solved == bool(e2.rs._check_success())
        np.testing.assert_array_equal(e1.data.qpos, e2.data.qpos)
        np.testing.assert_array_equal(e1.data.qvel, e2.data.qvel)


def _run(env, actions):
    out = []
    for a in actions:
        s, solved, _ = env.advance(a)
        out.append((s, env.data.qpos.copy(), env.data.qvel.copy(), solved))
    return out


def _assert_same(run1, run2):
    assert len(run1) == len(run2)
    for (s1, q1, v1, ok1), (s2, q2, v2, ok2) in zip(run1, run2, strict=True):
        np.testing.assert_array_equal(s1, s2)
        np.testing.assert_array_equal(q1, q2)
        np.testing.assert_array_equal(v1, v2)
        assert ok1 == ok2


def test_snapshot_restore_mid_grasp(envs):
    """Mid-grasp (the gripper ramp part way, fingers closing on the cube), in the same env
    and in a second env, over 30 replayed actions that lift the cube."""
    e1, e2 = envs["rs_lift"]
    expert = make_expert("rs_lift")
    inst = RobosuiteInstance(task="rs_lift", seed=11)
    s, _ = e1.reset(options={"instance": inst})
    ramp = SPECS["rs_lift"].ramp_index
    for _ in range(60):
        if 0.0 < s[ramp] < 1.0:
            break
        s, _, _ = e1.advance(expert(s))
    assert 0.0 < s[ramp] < 1.0, "the expert never started closing"
    snap = e1.snapshot()
    rng = np.random.default_rng(5)
    actions, probe = [], s
    # The replayed actions: the expert's (it lifts the cube) with noise; recorded on e1.
    for _ in range(30):
        a = np.clip(expert(probe) + rng.normal(0.0, 0.1, 7), -1.0, 1.0)
        actions.append(a)
        probe, _, _ = e1.advance(a)
    e1.restore(snap)
    first = _run(e1, actions)
    e1.restore(snap)
    np.testing.assert_array_equal(e1.flat_state(), snap.state)
    _assert_same(first, _run(e1, actions))
    e2.reset(options={"instance": inst})
    e2.restore(snap)
    _assert_same(first, _run(e2, actions))
    assert any(ok for *_, ok in first), "the replay should reach success (cube lifted)"


@pytest.mark.parametrize("name", ["rs_stack", "rs_can"])
def test_snapshot_at_step_zero_into_a_stepped_env(envs, name):
    """A reset's snapshot (the controllers still hold the reset's cached update) restored
    into another env that has stepped since its reset."""
    e1, e2 = envs[name]
    inst = RobosuiteInstance(task=name, seed=2)
    e1.reset(options={"instance": inst})
    snap = e1.snapshot()
    actions = _actions(10, seed=3)
    first = _run(e1, actions)
    e2.reset(options={"instance": inst})
    _run(e2, actions[:4])
    e2.restore(snap)
    _assert_same(first, _run(e2, actions))


def test_restore_refuses_another_instance(envs):
    e1, e2 = envs["rs_lift"]
    e1.reset(options={"instance": RobosuiteInstance(task="rs_lift", seed=1)})
    snap = e1.snapshot()
    e2.reset(options={"instance": RobosuiteInstance(task="rs_lift", seed=2)})
    with pytest.raises(ValueError, match="reset"):
        e2.restore(snap)


@pytest.mark.parametrize(
    ("name", "seeds"), [("rs_lift", (0, 1)), ("rs_stack", (0,)), ("rs_can", (0,))]
)
def test_expert_solves(envs, name, seeds):
    env = envs[name][0]
    expert = make_expert(name)
    for seed in seeds:
        s, _ = env.reset(seed=seed)
        solved = False
        for _ in range(SPECS[name].max_steps):
            s, solved, _ = env.advance(expert(s))
            # The success shortcuts (Stack, Can) against robosuite's own test, every step.
            assert solved == bool(env.rs._check_success())
            if solved:
                break
        assert solved, f"{name} expert failed seed {seed}"


def test_bad_input_is_one_line_value_error(envs):
    env = envs["rs_lift"][0]
    env.reset(seed=0)
    for bad in (np.zeros(4), np.full(7, np.nan), [0.0] * 6 + [np.inf]):
        with pytest.raises(ValueError) as e:
            env.advance(bad)
        assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="shape"):
        make_expert("rs_lift")(np.zeros(3))
    with pytest.raises(ValueError, match="seed"):
        RobosuiteInstance(task="rs_lift", seed=-1)


def test_render_leaves_the_state_alone():
    env = TASKS[0].make_env(render_mode="rgb_array", width=64, height=48)
    s, _ = env.reset(seed=0)
    phys = env.snapshot().physics
    frame = env.render()
    env.configure_camera(dict(TASKS[0].camera))
    free = env.render()
    assert frame.shape == free.shape == (48, 64, 3) and frame.dtype == np.uint8
    assert frame.std() > 0 and not np.array_equal(frame, free)
    np.testing.assert_array_equal(env.snapshot().physics, phys)
    np.testing.assert_array_equal(env.flat_state(), s)
    env.close()


def test_step_timer_gives_three_positive_times():
    timer = TASKS[0].step_timer(3)
    env_us, physics_us, lean_us = timer.trial(0)
    assert all(isinstance(v, float) and v > 0 for v in (env_us, physics_us, lean_us))
    assert physics_us < lean_us


def test_missing_robosuite_names_the_install(monkeypatch):
    monkeypatch.setattr(rs_task.importlib.util, "find_spec", lambda name: None)
    with pytest.raises(ValueError, match=re.escape(rs_task.INSTALL)) as e:
        TASKS[0].make_env()
    assert "\n" not in str(e.value)


def test_tasks_register_and_build(registered):
    from aril.envs import instance_from_dict, make_env

    task = registered["rs_lift"]
    assert task.family == "robosuite" and task.action_dim == 7 and task.gripper_open == -1.0
    env = make_env("rs_lift", max_steps=5)
    inst = task.sample_instance(4)
    s, info = env.reset(options={"instance": inst})
    assert instance_from_dict(info["instance"].to_dict()) == inst
    assert env.task is task and env.max_steps == 5
    out = [env.advance(task.expert(s))[2] for _ in range(5)]
    assert out[-1] and not any(out[:-1])
    assert env.steps == 5 and env.physics_steps == 5
    env.close()
