"""The two Fetch tasks: registration, check_env, determinism, instances and snapshots."""

from importlib.metadata import version

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import aril  # noqa: F401  (registers aril/FetchStack2-v0)
from aril.envs import make_env, sample_instance
from aril.tasks import get_task
from aril.tasks.fetch.instances import TaskInstance
from aril.tasks.fetch.layout import GRIPPER_START_XYZ, TABLE_CUBE_Z
from aril.tasks.fetch.stack2 import GYM_ID as STACK2_ID
from aril.tasks.fetch.stack_scene import stack_success
from test_metaworld_env import _physics  # the Meta-World tests' integration-state reader

TASK_NAMES = ["pick_and_place", "stack2"]


def test_mujoco_version_is_in_the_checked_range():
    major, minor, patch = (int(x) for x in version("mujoco").split(".")[:3])
    assert (3, 3, 7) <= (major, minor, patch) < (3, 9, 0)


def test_stack2_passes_check_env():
    env = gym.make(STACK2_ID)
    check_env(env.unwrapped, skip_render_check=True)
    assert env.spec.max_episode_steps == 100


def test_stack2_observation_sizes():
    env = gym.make(STACK2_ID)
    obs, _ = env.reset(seed=0)
    assert obs["observation"].shape == (40,)
    assert obs["achieved_goal"].shape == (6,)
    assert obs["desired_goal"].shape == (3,)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_flat_state_size_and_layout(task):
    env = make_env(task)
    env.reset(seed=0)
    s = env.flat_state()
    spec = get_task(task)
    assert s.shape == (spec.state_dim,) == (len(spec.state_layout),)
    assert spec.state_dim == {"pick_and_place": 31, "stack2": 49}[task]
    # The goal is the last three numbers and equals the instance's goal.
    np.testing.assert_array_equal(s[spec.goal_slice], env.instance.goal)
    # The achieved goal repeats the cube positions.
    layout = spec.state_layout
    for k in range(spec.n_cubes):
        i, j = layout.index(f"cube{k}_pos_x"), layout.index(f"achieved{k}_x")
        np.testing.assert_array_equal(s[i : i + 3], s[j : j + 3])


@pytest.mark.parametrize("task", TASK_NAMES)
def test_env_geometry_matches_instance_constants(task):
    u = make_env(task).unwrapped
    np.testing.assert_allclose(u.initial_gripper_xpos, GRIPPER_START_XYZ, atol=1e-6)
    assert u.height_offset == pytest.approx(TABLE_CUBE_Z, abs=1e-6)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_same_seed_gives_identical_rollouts(task):
    actions = np.random.default_rng(7).uniform(-1, 1, size=(50, 4))
    runs = []
    for _ in range(2):
        env = make_env(task)
        env.reset(seed=123)
        states = [env.flat_state()]
        for a in actions:
            env.step(a)
            states.append(env.flat_state())
        runs.append(np.array(states))
    np.testing.assert_array_equal(runs[0], runs[1])
    other = make_env(task)
    other.reset(seed=124)
    assert not np.array_equal(other.flat_state(), runs[0][0])


@pytest.mark.parametrize("task", TASK_NAMES)
def test_snapshot_restore_replays_bit_for_bit(task):
    rng = np.random.default_rng(3)
    env = make_env(task)
    env.reset(seed=5)
    for a in rng.uniform(-1, 1, size=(12, 4)):
        env.step(a)
    snap = env.snapshot()
    start = env.flat_state()
    actions = rng.uniform(-1, 1, size=(25, 4))
    first = [env.step(a)[0]["observation"] for a in actions]
    # Wander off, then come back through a *different* env of the same task.
    env.reset(seed=99)
    other = make_env(task)
    other.reset(seed=1)
    for e in (env, other):
        e.restore(snap)
        assert e.steps == 12
        np.testing.assert_array_equal(e.flat_state(), start)
        again = [e.step(a)[0]["observation"] for a in actions]
        np.testing.assert_array_equal(np.array(first), np.array(again))


def test_snapshot_for_another_task_is_refused():
    snap = make_env("pick_and_place")
    snap.reset(seed=0)
    env = make_env("stack2")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="pick_and_place"):
        env.restore(snap.snapshot())


@pytest.mark.parametrize("task", TASK_NAMES)
def test_instances_are_reproducible_and_settable(task):
    a, b = sample_instance(task, 42), sample_instance(task, 42)
    assert a == b
    assert a != sample_instance(task, 43)
    assert a.gripper_actions.shape == (20, 4)
    env = make_env(task)
    env.reset(options={"instance": a})
    s1 = env.flat_state()
    env.reset(seed=42)
    np.testing.assert_array_equal(env.flat_state(), s1)
    # The instance's cubes are where it says, on the table.
    spec = get_task(task)
    for k in range(spec.n_cubes):
        i = spec.state_layout.index(f"cube{k}_pos_x")
        np.testing.assert_allclose(s1[i : i + 2], a.cube_xy[k], atol=2e-3)
        assert s1[i + 2] == pytest.approx(TABLE_CUBE_Z, abs=2e-3)
    assert TaskInstance.from_dict(a.to_dict()) == a


@pytest.mark.parametrize("task", TASK_NAMES)
def test_gripper_randomisation_can_be_switched_off(task):
    env = make_env(task, randomize_gripper=False)
    env.reset(seed=3)
    np.testing.assert_allclose(env.flat_state()[0:3], GRIPPER_START_XYZ, atol=1e-3)
    env_r = make_env(task)
    env_r.reset(seed=3)
    assert np.linalg.norm(env_r.flat_state()[0:3] - GRIPPER_START_XYZ) > 1e-3


def test_explicit_instance_sets_cubes_goal_and_gripper():
    inst = TaskInstance(
        task="stack2",
        cube_xy=[[1.25, 0.65], [1.40, 0.85]],
        goal=[1.30, 0.80, TABLE_CUBE_Z],
    )
    env = make_env("stack2")
    env.reset(options={"instance": inst})
    s = env.flat_state()
    np.testing.assert_allclose(s[3:5], [1.25, 0.65], atol=2e-3)
    np.testing.assert_allclose(s[6:8], [1.40, 0.85], atol=2e-3)
    np.testing.assert_array_equal(s[46:49], inst.goal)
    np.testing.assert_allclose(s[0:3], GRIPPER_START_XYZ, atol=1e-3)


def test_stack2_cubes_start_apart_and_away_from_gripper_and_goal():
    for seed in range(200):
        inst = sample_instance("stack2", seed)
        c0, c1 = inst.cube_xy
        assert np.linalg.norm(c0 - c1) >= 0.1
        for c in (c0, c1):
            assert np.linalg.norm(c - GRIPPER_START_XYZ[:2]) >= 0.1
            assert np.linalg.norm(c - inst.goal[:2]) >= 0.08


def test_stack_success_rule():
    g = np.array([1.3, 0.8, TABLE_CUBE_Z])
    bottom = g + [0.01, -0.01, 0.0]
    top = bottom + [0.005, 0.0, 0.05]
    assert stack_success(np.r_[bottom, top], g) == 1.0
    assert stack_success(np.r_[top, bottom], g) == 1.0  # either order
    assert stack_success(np.r_[bottom, bottom + [0.1, 0, 0]], g) == 0.0  # beside, not on top
    assert stack_success(np.r_[bottom + [0.08, 0, 0], top + [0.08, 0, 0]], g) == 0.0  # off goal
    assert stack_success(np.r_[bottom, top + [0, 0, 0.03]], g) == 0.0  # hovering above
    batch = np.stack([np.r_[bottom, top], np.r_[bottom, bottom + [0.1, 0, 0]]])
    np.testing.assert_array_equal(stack_success(batch, g), [1.0, 0.0])


def test_unknown_task_error_names_it():
    with pytest.raises(
        ValueError, match=r"unknown task 'pick'.*pick_and_place, rs_can, rs_lift, rs_stack, stack2"
    ):
        make_env("pick")


def test_instance_for_another_task_is_refused():
    env = make_env("pick_and_place")
    with pytest.raises(ValueError, match="stack2"):
        env.reset(options={"instance": sample_instance("stack2", 0)})


def test_bad_instance_values_are_refused():
    with pytest.raises(ValueError, match="cube_xy"):
        TaskInstance(task="stack2", cube_xy=[[1.2, 0.7]], goal=[1.3, 0.8, 0.42])
    with pytest.raises(ValueError, match="goal"):
        TaskInstance(task="pick_and_place", cube_xy=[[1.2, 0.7]], goal=[np.nan, 0.8, 0.42])
    with pytest.raises(ValueError, match="seed"):
        sample_instance("pick_and_place", -1)


def test_non_finite_action_is_refused():
    env = make_env("pick_and_place")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.array([0.0, np.nan, 0.0, 0.0]))


def test_episode_rules_truncate_at_max_steps():
    env = make_env("pick_and_place", max_steps=7)
    env.reset(seed=0)
    for t in range(7):
        _, _, terminated, truncated, _ = env.step(np.zeros(4))
        assert not terminated
        assert truncated == (t == 6)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_lean_flat_state_equals_gymnasium_observation(task):
    env = make_env(task)
    env.reset(seed=8)
    rng = np.random.default_rng(8)
    for a in rng.uniform(-1, 1, size=(40, 4)):
        obs, *_ = env.step(a)
        ref = env.reference_flat_state()
        np.testing.assert_array_equal(env.flat_state(), ref)
        np.testing.assert_array_equal(obs["observation"], ref[: env.task.obs_dim])


@pytest.mark.parametrize("task", TASK_NAMES)
def test_no_instance_starts_solved(task):
    env = make_env(task)
    for seed in range(60):
        env.reset(seed=seed)
        assert not env.is_success(), seed


@pytest.mark.parametrize("task", TASK_NAMES)
def test_lean_actuation_equals_gymnasium_set_action(task):
    env = make_env(task)
    env.reset(seed=2)
    u, d = env.unwrapped, env.unwrapped.data
    for a in np.random.default_rng(2).uniform(-1, 1, size=(20, 4)):
        u._set_action(a)
        ref = (d.mocap_pos.copy(), d.mocap_quat.copy(), d.ctrl.copy())
        d.mocap_pos[:] = 0.0
        d.mocap_quat[:] = 0.0
        d.ctrl[:] = 0.0
        env._act.apply(d, a)
        for x, y in zip((d.mocap_pos, d.mocap_quat, d.ctrl), ref, strict=True):
            np.testing.assert_array_equal(x, y)
        env.step(a)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_lean_kinematics_step_equals_a_step_with_the_whole_forward(task):
    """physics_step recomputes only the kinematics and comPos after mj_step; an env that
    also runs the whole mj_forward after every step (as aril did before) sees the same
    observations, and its simulator state stays the same bit for bit, through the gripper
    randomisation, an expert episode with noise, and a snapshot restored mid-episode."""
    lean, full = make_env(task), make_env(task)
    inst = sample_instance(task, 21)
    lean.reset(options={"instance": inst})
    full.reset(options={"instance": inst})

    expert, rng = get_task(task).expert, np.random.default_rng(21)
    snap, played = None, []
    for t in range(60):
        s = lean.flat_state()
        a = np.clip(expert(s) + rng.normal(0.0, 0.3, 4), -1, 1)
        played.append(a)
        if t == 25:
            snap = lean.snapshot()
        state, *_ = lean.advance(a)
        full_state, *_ = full.advance(a)
        np.testing.assert_array_equal(_physics(lean._m, lean._d), _physics(full._m, full._d))
        np.testing.assert_array_equal(state, full_state)
        mujoco.mj_forward(full._m, full._d)  # the whole forward, after every step
        np.testing.assert_array_equal(full.flat_state(), state)
        for field in ("xpos", "xquat", "site_xpos", "subtree_com", "cdof"):
            np.testing.assert_array_equal(getattr(lean._d, field), getattr(full._d, field))
    lean.restore(snap)
    replay = [lean.advance(a)[0] for a in played[25:]]
    np.testing.assert_array_equal(replay[-1], full.flat_state())
    np.testing.assert_array_equal(_physics(lean._m, lean._d), _physics(full._m, full._d))
