"""The generic gymnasium family (:mod:`aril.tasks.gym`) and its two examples, Gymnasium's
``Reacher-v5`` and ``Pusher-v5``: the wrapper's step against gymnasium's own, exact
snapshots in the same env and in a second one, stored instances, the bad inputs of a task
file, and the command line at 2 and 7 actions."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from aril.tasks import get_task, load_plugin, register_task, registry_scope
from aril.tasks.gym import GymInstance, gym_task
from aril.tasks.protocol import missing_members
from aril.tasks.sizes import standard_presets

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
PLUGINS = {"gym_reacher": EXAMPLES / "reacher_task.py", "gym_pusher": EXAMPLES / "pusher_task.py"}


@pytest.fixture(scope="module", autouse=True)
def examples():
    """Both example files loaded for this module; the registry is restored afterwards."""
    with registry_scope():
        for path in PLUGINS.values():
            load_plugin(path)
        yield


@pytest.mark.parametrize("name", sorted(PLUGINS))
def test_the_lean_step_is_gymnasiums_own_step_bit_for_bit(name):
    task = get_task(name)
    env = task.make_env()
    ref = gym.make(task.gym_id, disable_env_checker=True, **task.gym_kwargs).unwrapped
    rng = np.random.default_rng(1)
    for seed in (0, 7):
        s, _ = env.reset(seed=seed)
        obs, _ = ref.reset(seed=seed)
        assert np.array_equal(s, np.asarray(obs)) and env.steps == 0
        for t in range(25):
            a = task.clip_action(
                task.expert(env.flat_state()) + rng.normal(0.0, 0.5, task.action_dim)
            )
            state, solved, _ = env.advance(a)
            obs, *_ = ref.step(a)
            assert np.array_equal(state, np.asarray(obs)[list(task.observation_order)]), t
            assert np.array_equal(task.env_observation(state), obs)
            assert solved == task.success(state)
            if solved:
                break
    ref.close()
    env.close()


@pytest.mark.parametrize("name", sorted(PLUGINS))
def test_snapshots_replay_bit_for_bit_in_the_same_env_and_in_another(name):
    task = get_task(name)
    env, other = task.make_env(), task.make_env()
    inst = task.sample_instance(11)
    env.reset(options={"instance": inst})
    rng = np.random.default_rng(2)
    for _ in range(6):  # mid-episode, with velocities
        env.advance(rng.uniform(task.action_low, task.action_high, task.action_dim))
    snap = env.snapshot()
    actions = rng.uniform(task.action_low, task.action_high, (20, task.action_dim))
    first = [env.advance(a)[0] for a in actions]
    env.restore(snap)
    again = [env.advance(a)[0] for a in actions]
    other.reset(options={"instance": inst})
    other.restore(snap)
    assert other.steps == snap.step == 6
    elsewhere = [other.advance(a)[0] for a in actions]
    for a, b, c in zip(first, again, elsewhere, strict=True):
        assert np.array_equal(a, b) and np.array_equal(a, c)
    # Replay is not vacuous: other actions go elsewhere.
    env.restore(snap)
    assert not np.array_equal(env.advance(-actions[0])[0], first[0])
    env.close()
    other.close()


@pytest.mark.parametrize("name", sorted(PLUGINS))
def test_a_stored_instance_restores_exactly_and_is_the_envs_own_reset(name):
    task = get_task(name)
    inst = task.sample_instance(5)
    back = task.instance_from_dict(json.loads(json.dumps(inst.to_dict())))
    assert back == inst and back.seed == 5
    assert task.sample_instance(6) != inst  # seeds give other starts
    env = task.make_env()
    s1, _ = env.reset(options={"instance": back})
    raw = gym.make(task.gym_id, disable_env_checker=True, **task.gym_kwargs).unwrapped
    obs, _ = raw.reset(seed=5)
    assert np.array_equal(s1, obs)  # reset gives the env's own observation
    assert np.array_equal(task.env_observation(env.flat_state()), obs)
    assert missing_members(env) == []
    raw.close()
    env.close()


def test_a_stored_instance_wins_over_what_the_seed_draws_now():
    # Another gymnasium may draw another start from a seed: the stored state is restored.
    task = get_task("gym_reacher")
    inst = task.sample_instance(3)
    moved = inst.physics.copy()
    moved[1] += 0.05  # qpos[0], after the time
    other = GymInstance(task.name, 3, moved)
    env = task.make_env()
    env.reset(options={"instance": other})
    s = env.flat_state()
    assert np.isclose(np.arctan2(s[2], s[0]), moved[1])
    assert env.snapshot().physics[1] == moved[1]
    env.close()


def _reacher_kwargs(**changes):
    kwargs = dict(
        name="gym_bad",
        gym_id="Reacher-v5",
        expert=lambda s: np.zeros(2),
        success=lambda s: False,
        goal=(4, 5),
        max_steps=10,
        presets=standard_presets(2),
    )
    kwargs.update(changes)
    return kwargs


@pytest.mark.parametrize(
    ("changes", "says"),
    [
        ({"gym_id": "NoSuchEnv-v0"}, "gymnasium id 'NoSuchEnv-v0'"),
        ({"gym_id": "CartPole-v1"}, "'CartPole-v1' is not a MuJoCo env"),
        ({"goal": (4, 10)}, "goal index 10 is out of range for Reacher-v5's 10-number"),
        ({"snapshot_attributes": ("no_such_thing",)}, "has no attribute 'no_such_thing'"),
        ({"expert": lambda s: np.zeros(3)}, "expert returned shape (3,), expected (2,)"),
        ({"expert": lambda s: np.full(2, np.nan)}, "with non-finite values"),
        ({"gym_kwargs": {"frame_skp": 2}}, "gymnasium id 'Reacher-v5' failed to make"),
    ],
)
def test_a_bad_task_file_value_is_named_in_one_line(changes, says):
    with pytest.raises(ValueError) as e:
        gym_task(**_reacher_kwargs(**changes))
    assert says in str(e.value)
    assert "\n" not in str(e.value)


def test_declared_snapshot_attributes_are_kept_and_restored():
    task = gym_task(**_reacher_kwargs(name="gym_attr", snapshot_attributes=("goal",)))
    with registry_scope():
        register_task(task)
        env = task.make_env()
        env.reset(seed=0)
        snap = env.snapshot()
        assert np.array_equal(snap.attributes["goal"], env.unwrapped.goal)
        env.unwrapped.goal = np.array([9.0, 9.0])
        env.restore(snap)
        assert np.array_equal(env.unwrapped.goal, snap.attributes["goal"])
        env.close()


# --- every command at any action width ----------------------------------------------------


def _cli(*args: str) -> int:
    from aril.cli import main

    plugins = [a for name, p in PLUGINS.items() for a in ("--plugin", str(p))]
    return main([*plugins, *args])


@pytest.mark.parametrize("name", sorted(PLUGINS))
def test_collect_train_evaluate_and_export_run_at_the_tasks_action_width(
    name, tmp_path, monkeypatch, capsys
):
    from aril.data.demos import DemoDataset

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    task = get_task(name)
    demos, model = tmp_path / "demos.npz", tmp_path / "model"
    assert (
        _cli("collect", "--task", name, "--episodes", "2", "--seed", "0", "--out", str(demos)) == 0
    )
    ds = DemoDataset.load(demos, task=name)
    assert ds.arrays()["actions"].shape[1] == task.action_dim
    assert _cli("train", "--demos", str(demos), "--out", str(model), "--no-progress") == 0
    assert _cli("evaluate", "--task", name, "--model", str(model), "--episodes", "2") == 0
    assert (
        _cli("export", "--demos", str(demos), "--format", "minari", "--name", f"aril/{name}-v0")
        == 0
    )
    back = tmp_path / "back.npz"
    assert _cli("collect", "--from-minari", f"aril/{name}-v0", "--out", str(back)) == 0
    again = DemoDataset.load(back, task=name).arrays()
    for key in ("states", "actions", "next_states"):
        assert np.array_equal(again[key], ds.arrays()[key])
    capsys.readouterr()


def test_the_minari_export_stores_the_envs_own_observations(tmp_path, monkeypatch):
    # Reacher's flat state moves the target last; Minari's env_spec is Reacher-v5's, so the
    # stored observations must be in Reacher-v5's order for recover_environment() to agree.
    import minari

    from aril.data.demos import collect
    from aril.data.minari import export_minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    ds = collect("gym_reacher", 2, seed=3)
    export_minari(ds, "aril/reacher-order-v0")
    stored = minari.load_dataset("aril/reacher-order-v0")
    env = stored.recover_environment()
    for episode, traj in zip(stored.iterate_episodes(), ds.trajectories, strict=True):
        obs, _ = env.reset(seed=traj.instance.seed)
        assert np.array_equal(episode.observations[0], obs)
        assert not np.array_equal(episode.observations[0], traj.states[0])  # reordered
        for t in range(3):  # and the env's own steps from there agree with the stored ones
            obs, *_ = env.step(episode.actions[t])
            assert np.array_equal(episode.observations[t + 1], obs)
    env.close()


def test_a_dataset_whose_action_width_is_not_its_tasks_is_named(tmp_path, capsys):
    from aril.data.demos import collect

    path = tmp_path / "demos.npz"
    collect("gym_reacher", 1, seed=0).save(path)
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    data["actions"] = np.zeros((data["actions"].shape[0], 4))
    bad = tmp_path / "wide.npz"
    np.savez(bad, **data)
    out = tmp_path / "model"
    assert _cli("train", "--demos", str(bad), "--out", str(out)) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "actions has shape" in err and "task 'gym_reacher' has 2 actions" in err
    assert not out.exists()


def test_serve_refuses_a_robot_its_keys_cannot_drive_in_one_line(tmp_path, capsys):
    session = tmp_path / "session"
    code = _cli("serve", "--task", "gym_reacher", "--session", str(session))
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert "cannot teleoperate task 'gym_reacher'" in err and "2 actions" in err
    assert not session.exists()


def test_the_policy_acts_in_the_tasks_bounds_and_unit_bounds_are_untouched():
    from aril.data.demos import collect
    from aril.gate.fitting import fit
    from aril.learn.actions import from_unit, to_unit
    from aril.learn.config import TrainConfig

    pusher = get_task("gym_pusher")  # torques in [-2, 2]
    ds = collect("gym_pusher", 2, seed=0)
    bundle = fit(ds, TrainConfig.for_task("gym_pusher", seed=0, policy_steps=300))
    acts = bundle.act(ds.arrays()["states"])
    assert np.abs(acts).max() > 1.0  # beyond a bare tanh head's range
    assert np.all(acts >= pusher.action_low) and np.all(acts <= pusher.action_high)
    assert np.allclose(from_unit(pusher, to_unit(pusher, acts)), acts)
    fetch = get_task("pick_and_place")  # [-1, 1]: nothing is computed
    a = np.array([[0.3, -1.0, 0.999, 0.0]])
    assert to_unit(fetch, a) is a and np.array_equal(
        from_unit(fetch, a.astype(np.float32)), a.astype(np.float32)
    )


@pytest.mark.parametrize("name", sorted(PLUGINS))
def test_a_smoke_table1_runs_active_learning_on_the_task(name, tmp_path, capsys):
    from aril.runner.records import load_records

    out = tmp_path / "t1"
    assert (
        _cli("table1", "--task", name, "--preset", "smoke", "--out", str(out), "--workers", "1")
        == 0
    )
    records = load_records(out)
    methods = {r["job"]["method"] for r in records}
    assert {"pl", "al_dae", "al_rollout5"} <= methods
    for r in records:
        assert 0.0 <= r["metrics"]["test_success"] <= 1.0
        if r["job"]["method"] != "pl":
            assert r["metrics"]["active_demos"] + r["metrics"]["passive_demos"] >= 1
    capsys.readouterr()


def test_bench_times_a_task_whose_family_states_no_timer():
    from aril.tasks.step_timer import DefaultStepTimer

    timer = get_task("gym_reacher").step_timer(10)
    assert isinstance(timer, DefaultStepTimer) and timer.substeps == 2  # Reacher's frame_skip
    env_us, phys_us, lean_us = timer.trial(0)
    assert all(np.isfinite(v) and v > 0 for v in (env_us, phys_us, lean_us))
    # The env is left where the lean step took it: the trial ran the expert's episode.
    assert timer.env.steps >= 1


def test_the_keys_drive_a_wider_cartesian_action_with_the_wrist_held_still():
    # A 7-number action (robosuite's Panda: x, y, z, three rotations, gripper): the keys
    # move the first three, the rotations stay zero, the gripper command is last.
    from aril.serve.teleop import make_controls

    controls = make_controls(action_dim=7)
    up = next(k for k, b in controls.keymap.items() if b.move is not None)
    a = controls.action({up}, fine=False, gripper=controls.close)
    assert a.shape == (7,) and np.array_equal(a[3:6], np.zeros(3))
    assert a[6] == controls.close and np.abs(a[:3]).max() == controls.move_speed
    four = make_controls().action({up}, fine=False, gripper=controls.close)
    assert np.array_equal(four, np.array([*a[:3], a[6]]))  # Fetch's 4 numbers unchanged
