"""Minari export and import: a bit-identical round trip, refusals, and the command line."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import gymnasium as gym
import h5py
import minari
import numpy as np
import pytest
from minari.data_collector import EpisodeBuffer
from minari.namespace import list_local_namespaces

from aril.cli import main
from aril.data.demos import DatasetError, DemoDataset, Trajectory, collect, demonstrate
from aril.data.minari import (
    check_dataset_id,
    export_minari,
    load_minari,
    observation_space,
    split_state,
)
from aril.envs import make_env, sample_instance
from aril.tasks import Task, get_task, make_expert

TASK = "pick_and_place"

# What `aril serve` records of a human segment, with floats and text that JSON must carry
# exactly (0.1 + 0.2 is not 0.3, 5e-324 is the smallest subnormal).
SERVE_INFO = {
    "trigger": "alarm",
    "uncertainty": 0.1 + 0.2,
    "gate": {"kind": "dae_rollout", "threshold": 5e-324, "horizon": 5, "k": [1.1, None]},
    "ended": "solved",
    "teleop": "clavier-é",
    "episode": 3,
    "model_version": None,
}


@pytest.fixture(scope="module")
def small() -> DemoDataset:
    """Three collected demonstrations, a real takeover and a failed short one."""
    ds = collect(TASK, 3, seed=0)
    env = make_env(TASK)
    expert = make_expert(TASK)
    rng = np.random.default_rng(7)
    env.reset(options={"instance": sample_instance(TASK, 10_001)})
    for _ in range(8):  # a disturbed start, as a learner that raised an alarm would leave it
        env.step(rng.uniform(-1.0, 1.0, size=4))
    active = demonstrate(env, expert, source="active")
    env.reset(options={"instance": sample_instance(TASK, 10_003)})
    failed = demonstrate(env, expert, source="manual", max_steps=3)  # budget runs out
    assert active is not None and active.takeover_step == 8 and active.success
    assert failed is not None and not failed.success
    ds.add(dataclasses.replace(active, info=SERVE_INFO))
    ds.add(failed)
    return ds


@pytest.fixture
def minari_root(tmp_path, monkeypatch) -> Path:
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


def assert_same(a: DemoDataset, b: DemoDataset) -> None:
    assert (a.task, len(a), a.metadata) == (b.task, len(b), b.metadata)
    for x, y in zip(a.trajectories, b.trajectories, strict=True):
        for name in ("states", "actions", "next_states"):
            u, v = getattr(x, name), getattr(y, name)
            assert u.dtype == v.dtype == np.float64 and u.shape == v.shape
            assert u.tobytes() == v.tobytes(), name  # bit for bit, not to a tolerance
        assert x.instance == y.instance and x.instance.seed == y.instance.seed
        assert (x.success, x.source, x.takeover_step) == (y.success, y.source, y.takeover_step)
        assert x.info == y.info and json.dumps(x.info) == json.dumps(y.info)  # same key order


def _parts(task: str) -> dict[str, slice]:
    """Where the env's observation parts sit in the flat state, from the task's sizes."""
    spec = get_task(task)
    o, a = spec.obs_dim, spec.achieved_dim
    return {
        "observation": slice(0, o),
        "achieved_goal": slice(o, o + a),
        "desired_goal": slice(o + a, spec.state_dim),
    }


def _box(n: int) -> gym.spaces.Box:
    return gym.spaces.Box(-np.inf, np.inf, (n,), np.float64)


def _raw_dataset(
    dataset_id: str, obs_dim: int | dict[str, int], header: dict | None, act_high: float = 1.0
):
    """A Minari dataset of one random episode, written with Minari alone (``obs_dim``: a
    Box's size, or the sizes of a Dict's parts)."""
    T = 4
    rng = np.random.default_rng(0)
    if isinstance(obs_dim, dict):
        obs = {k: rng.normal(size=(T + 1, n)) for k, n in obs_dim.items()}
        space = gym.spaces.Dict({k: _box(n) for k, n in obs_dim.items()})
    else:
        obs, space = rng.normal(size=(T + 1, obs_dim)), _box(obs_dim)
    buf = EpisodeBuffer(
        observations=obs,
        actions=rng.uniform(-1, 1, size=(T, 4)),
        rewards=[0.0] * T,
        terminations=[False] * T,
        truncations=[False] * (T - 1) + [True],
    )
    with pytest.warns(UserWarning):  # Minari's warnings about unset optional fields
        ds = minari.create_dataset_from_buffers(
            dataset_id,
            [buf],
            env=None,
            observation_space=space,
            action_space=gym.spaces.Box(-act_high, act_high, (4,), np.float64),
            data_format="hdf5",
        )
    if header is not None:
        ds.storage.update_metadata({"aril": header})
    return ds


def _header(task: str, version: int = 1) -> dict:
    spec = get_task(task)
    return {
        "format_version": version,
        "task": task,
        "state_dim": spec.state_dim,
        "state_layout": list(spec.state_layout),
        "metadata": {},
    }


# --- library ---------------------------------------------------------------------------------


def test_round_trip_is_bit_identical(small, minari_root):
    path = export_minari(small, "aril/pp-expert-v0", author="tests")
    assert path == minari_root / "aril" / "pp-expert-v0"
    back = load_minari("aril/pp-expert-v0", task=TASK)
    assert_same(small, back)
    assert back.trajectories[3].info == SERVE_INFO
    assert [t.source for t in back.trajectories] == ["passive"] * 3 + ["active", "manual"]
    assert back.trajectories[3].takeover_step == 8 and not back.trajectories[4].success
    # Nothing is left behind but the dataset and its namespace.
    assert sorted(p.name for p in minari_root.iterdir()) == ["aril"]


def test_minari_sees_an_ordinary_dataset(small, minari_root):
    export_minari(small, "aril/pp-expert-v0", author="tests")
    assert list(minari.list_local_datasets()) == ["aril/pp-expert-v0"]
    assert list_local_namespaces() == ["aril"]
    mds = minari.load_dataset("aril/pp-expert-v0")
    assert mds.total_episodes == 5 and mds.total_steps == small.n_transitions
    assert mds.env_spec is not None and mds.env_spec.id == "FetchPickAndPlace-v4"
    space = mds.observation_space
    assert isinstance(space, gym.spaces.Dict)
    assert {k: (s.shape, s.dtype) for k, s in space.spaces.items()} == {
        "observation": ((25,), np.float64),
        "achieved_goal": ((3,), np.float64),
        "desired_goal": ((3,), np.float64),
    }
    meta = mds.storage.metadata
    assert meta["aril"]["task"] == TASK and meta["author"] == {"tests"}
    assert meta["aril"]["format_version"] == 2
    assert "5 aril expert demonstrations of pick_and_place" in meta["description"]
    assert "a Dict of observation (25), achieved_goal (3), desired_goal (3)" in meta["description"]
    env = make_env(TASK)
    for ep, tr in zip(mds.iterate_episodes(), small.trajectories, strict=True):
        T = len(tr)
        visited = np.concatenate([tr.states, tr.next_states[-1:]])
        assert sorted(ep.observations) == sorted(_parts(TASK))
        for key, part in _parts(TASK).items():
            assert ep.observations[key].dtype == np.float64
            assert ep.observations[key].tobytes() == visited[:, part].tobytes(), key
        assert all(space.contains({k: v[t] for k, v in ep.observations.items()}) for t in range(T))
        np.testing.assert_array_equal(ep.observations["desired_goal"], [tr.instance.goal] * (T + 1))
        if tr.takeover_step == 0:  # it starts where the env starts: the env's own observation
            first, _ = env.reset(options={"instance": tr.instance})
            assert {k: v[0].tobytes() for k, v in ep.observations.items()} == {
                k: v.tobytes() for k, v in first.items()
            }
        assert ep.rewards.tolist() == [0.0] * (T - 1) + [float(tr.success)]
        assert ep.terminations.tolist() == [False] * (T - 1) + [tr.success]
        assert ep.truncations.tolist() == [False] * (T - 1) + [not tr.success]
        assert ep.infos["is_success"].tolist() == [False] * T + [tr.success]
    episode_meta = next(iter(mds.storage.get_episode_metadata([3])))
    assert episode_meta["aril_source"] == "active" and episode_meta["aril_takeover_step"] == 8
    assert json.loads(episode_meta["aril_instance"])["seed"] == 10_001
    assert json.loads(episode_meta["aril_info"]) == SERVE_INFO


@pytest.fixture(scope="module")
def stack2_small() -> DemoDataset:
    return collect("stack2", 1, seed=0)


@pytest.mark.parametrize(
    "task, demos, gym_id",
    [(TASK, "small", "FetchPickAndPlace-v4"), ("stack2", "stack2_small", "aril/FetchStack2-v0")],
)
def test_minari_loads_it_and_recovers_the_env(request, minari_root, task, demos, gym_id):
    """What a Minari user does with the dataset, with Minari's API alone."""
    ds = request.getfixturevalue(demos)
    spec = get_task(task)
    export_minari(ds, f"aril/{task}-v0")
    mds = minari.load_dataset(f"aril/{task}-v0")
    space = mds.observation_space
    assert isinstance(space, gym.spaces.Dict)
    shapes = {"observation": spec.obs_dim, "achieved_goal": 3 * spec.n_cubes, "desired_goal": 3}
    assert {k: s.shape for k, s in space.spaces.items()} == {k: (n,) for k, n in shapes.items()}
    episodes = list(mds.iterate_episodes())
    assert len(episodes) == len(ds)
    for ep, tr in zip(episodes, ds.trajectories, strict=True):
        assert {k: v.shape for k, v in ep.observations.items()} == {
            k: (len(tr) + 1, n) for k, n in shapes.items()
        }
        assert ep.actions.shape == (len(tr), 4)
    env = mds.recover_environment()
    try:
        assert env.spec.id == gym_id
        assert env.observation_space == space  # what the env gives is what is stored
        env.reset(seed=0)
        obs, reward, terminated, truncated, info = env.step(episodes[0].actions[0])
        assert space.contains(obs) and "is_success" in info
        # gymnasium-robotics' own sparse reward and episode ends, not the dataset's.
        assert reward in (-1.0, 0.0) and not terminated and not truncated
    finally:
        env.close()


def test_a_task_whose_env_is_unknown_gets_no_env_spec(small, minari_root, monkeypatch):
    # As a plug-in task whose gym_id nobody registered: still exported, just not recoverable.
    monkeypatch.delitem(gym.registry, "FetchPickAndPlace-v4")
    export_minari(small, "aril/pp-v0")
    mds = minari.load_dataset("aril/pp-v0")
    assert mds.env_spec is None
    with pytest.raises(ValueError, match="env_spec is None"):
        mds.recover_environment()
    assert_same(small, load_minari("aril/pp-v0"))


def test_split_state_is_the_dict_for_goal_layouts_else_the_box():
    for task in (TASK, "stack2"):
        spec = get_task(task)
        state = np.random.default_rng(1).normal(size=(6, spec.state_dim))
        parts = split_state(spec, state)
        assert list(parts) == list(_parts(task))  # the flat state's order
        for key, part in _parts(task).items():
            assert parts[key].tobytes() == np.ascontiguousarray(state[:, part]).tobytes()
        assert observation_space(spec) == make_env(task).observation_space
    # A task whose env observes a plain Box (the base Task: the Meta-World family's kind).
    plain = Task(
        name="plain",
        title="A Box task",
        max_steps=5,
        state_layout=tuple("abcdefg"),
        expert=lambda s: np.zeros(4),
    )
    state = np.arange(14.0).reshape(2, 7)
    assert split_state(plain, state) is state
    assert observation_space(plain) == _box(7)


def test_older_flat_box_datasets_still_load(small, minari_root):
    """A dataset as aril exported it before format version 2: flat Box, no info, no env."""
    old = DemoDataset(TASK, [t for t in small.trajectories if not t.info], {"seed": 0})
    buffers = [
        EpisodeBuffer(
            observations=np.concatenate([t.states, t.next_states[-1:]]),
            actions=np.array(t.actions),
            rewards=[0.0] * (len(t) - 1) + [float(t.success)],
            terminations=[False] * (len(t) - 1) + [t.success],
            truncations=[False] * (len(t) - 1) + [not t.success],
        )
        for t in old.trajectories
    ]
    with pytest.warns(UserWarning):
        mds = minari.create_dataset_from_buffers(
            "aril/pp-old-v0",
            buffers,
            env=None,
            observation_space=_box(get_task(TASK).state_dim),
            action_space=gym.spaces.Box(-1.0, 1.0, (4,), np.float64),
            data_format="hdf5",
        )
    mds.storage.update_metadata({"aril": _header(TASK) | {"metadata": {"seed": 0}}})
    mds.storage.update_episode_metadata(
        [
            {
                "aril_source": t.source,
                "aril_takeover_step": t.takeover_step,
                "aril_success": t.success,
                "aril_instance": json.dumps(t.instance.to_dict()),
            }
            for t in old.trajectories
        ]
    )
    assert_same(old, load_minari("aril/pp-old-v0", task=TASK))


def test_wrong_task_is_refused(small, minari_root):
    export_minari(small, "aril/pp-v0")
    with pytest.raises(DatasetError, match="is for task 'pick_and_place', expected 'stack2'") as e:
        load_minari("aril/pp-v0", task="stack2")
    assert "aril/pp-v0" in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize(
    "task, obs_dim, act_high, needle",
    [
        ("stack2", 31, 1.0, r"observation space Box\(-inf, inf, \(31,\), float64\) does not fit"),
        (TASK, 49, 1.0, r"observation space .*\(49,\).* does not fit task 'pick_and_place'"),
        (TASK, 31, 2.0, r"action space Box\(-2\.0, 2\.0, \(4,\), float64\) does not fit"),
    ],
)
def test_spaces_that_do_not_fit_the_task_are_refused(minari_root, task, obs_dim, act_high, needle):
    _raw_dataset("other/odd-v0", obs_dim, _header(task), act_high=act_high)
    with pytest.raises(DatasetError, match=needle) as e:
        load_minari("other/odd-v0")
    assert "\n" not in str(e.value)


PP_PARTS = {"observation": 25, "achieved_goal": 3, "desired_goal": 3}


@pytest.mark.parametrize(
    "task, obs_dim, needle",
    [
        # The flat Box of version 1 under a version 2 header.
        (
            TASK,
            31,
            r"Box\(-inf, inf, \(31,\), float64\) does not fit task 'pick_and_place' "
            r"\(a Dict of observation \(25\), achieved_goal \(3\), desired_goal \(3\)\)",
        ),
        ("stack2", PP_PARTS, r"observation space Dict\(.*\) does not fit task 'stack2'"),
        (TASK, PP_PARTS | {"observation": 24}, r"Dict\(.*\(24,\).*\) does not fit"),
        (TASK, {"observation": 25, "achieved_goal": 3}, r"Dict\(.*\) does not fit"),
    ],
)
def test_dict_spaces_that_do_not_fit_the_task_are_refused(minari_root, task, obs_dim, needle):
    _raw_dataset("other/odd-v0", obs_dim, _header(task, version=2))
    with pytest.raises(DatasetError, match=needle) as e:
        load_minari("other/odd-v0")
    assert "'other/odd-v0'" in str(e.value) and "\n" not in str(e.value)


def _rewrite_episode_meta(dataset_id: str, episode: int, **meta) -> None:
    mds = minari.load_dataset(dataset_id)
    mds.storage.update_episode_metadata([meta], episode_indices=[episode])


@pytest.mark.parametrize(
    "meta, needle",
    [
        ({"aril_info": "{bad"}, r"episode 3: aril_info is not JSON \(Expecting"),
        ({"aril_info": "[1, 2]"}, r"episode 3: aril_info must be a JSON object, got list"),
    ],
)
def test_corrupt_info_gets_a_one_line_error(small, minari_root, meta, needle):
    export_minari(small, "aril/pp-v0")
    _rewrite_episode_meta("aril/pp-v0", 3, **meta)
    with pytest.raises(DatasetError, match=needle) as e:
        load_minari("aril/pp-v0")
    assert "'aril/pp-v0'" in str(e.value) and "\n" not in str(e.value)


def test_corrupt_datasets_get_one_line_errors(small, minari_root):
    # An export whose parts of one observation sequence lost a row apart.
    path = export_minari(small, "aril/rows-v0")
    with h5py.File(path / "data" / "main_data.hdf5", "a") as f:
        part = f["episode_1/observations/achieved_goal"]
        part.resize(part.shape[0] - 1, axis=0)
    with pytest.raises(DatasetError, match=r"episode 1: observation parts .* are not one row"):
        load_minari("aril/rows-v0")
    # A version this aril does not know.
    _raw_dataset("other/future-v0", PP_PARTS, _header(TASK, version=3))
    with pytest.raises(DatasetError, match="unsupported aril format version 3"):
        load_minari("other/future-v0")
    # A truncated data file.
    path = export_minari(small, "aril/pp-v0")
    data = path / "data" / "main_data.hdf5"
    data.write_bytes(data.read_bytes()[:2000])
    with pytest.raises(DatasetError, match=r"'aril/pp-v0': episodes not readable \(OSError") as e:
        load_minari("aril/pp-v0")
    assert "\n" not in str(e.value)
    # Unreadable dataset metadata.
    (path / "data" / "metadata.json").write_text("{")
    with pytest.raises(DatasetError, match=r"'aril/pp-v0': not readable \(") as e:
        load_minari("aril/pp-v0")
    assert "\n" not in str(e.value)


def test_info_that_is_not_json_is_refused(small, minari_root):
    t = small.trajectories[0]
    odd = dataclasses.replace(t, info={"uncertainty": np.float32(0.5)})
    with pytest.raises(ValueError, match="trajectory 1: info is not JSON-ready") as e:
        export_minari(DemoDataset(TASK, [t, odd]), "aril/odd-v0")
    assert "\n" not in str(e.value)
    assert not (minari_root / "aril" / "odd-v0").exists()


def test_dataset_without_an_aril_task_is_refused(minari_root):
    _raw_dataset("other/foreign-v0", 31, header=None)
    with pytest.raises(DatasetError, match="names no aril task"):
        load_minari("other/foreign-v0", task=TASK)
    _raw_dataset("other/unknown-v0", 31, header=_header(TASK) | {"task": "pickup"})
    with pytest.raises(DatasetError, match="unknown task 'pickup'"):
        load_minari("other/unknown-v0")


def test_missing_dataset_is_a_dataset_error(minari_root):
    with pytest.raises(DatasetError, match="'aril/none-v0': not found"):
        load_minari("aril/none-v0")


def test_existing_id_is_refused_and_left_intact(small, minari_root):
    first = DemoDataset(TASK, small.trajectories[:2], {"run": 1})
    path = export_minari(first, "aril/pp-v0")
    before = {p: p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}
    with pytest.raises(FileExistsError, match="'aril/pp-v0' already exists"):
        export_minari(small, "aril/pp-v0")
    after = {p: p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}
    assert after == before
    assert_same(first, load_minari("aril/pp-v0"))
    assert not [p for p in minari_root.iterdir() if p.name.startswith(".")]  # no staging left


@pytest.mark.parametrize(
    "bad",
    [
        "pp",
        "aril/pp",
        "aril/pp-v",
        "a/pp-v0",
        "aril//pp-v0",
        "ar//sub/pp-v0",
        "/abs-v0",
        "../pp-v0",
        "x y-v0",
    ],
)
def test_invalid_ids_get_one_line_errors(small, minari_root, bad):
    for call in (lambda: export_minari(small, bad), lambda: load_minari(bad)):
        with pytest.raises(ValueError, match="invalid Minari dataset id") as e:
            call()
        assert repr(bad) in str(e.value) and "\n" not in str(e.value)
    assert not minari_root.exists() or not any(minari_root.iterdir())
    assert check_dataset_id("aril/pick_and_place-expert-v12") == "aril/pick_and_place-expert-v12"
    assert check_dataset_id("pp-v0") == "pp-v0"  # Minari's namespace is optional


def test_next_states_that_do_not_follow_are_refused(small, minari_root):
    t = small.trajectories[0]
    odd = t.next_states.copy()
    odd[0, 0] += 1e-3
    bad = Trajectory(t.states, t.actions, odd, t.instance, t.success)
    with pytest.raises(ValueError, match=r"trajectory 1: next_states\[t\] is not states\[t \+ 1\]"):
        export_minari(DemoDataset(TASK, [t, bad]), "aril/odd-v0")
    assert not (minari_root / "aril" / "odd-v0").exists()


# --- command line ----------------------------------------------------------------------------


def _last_err_line(capsys) -> str:
    return capsys.readouterr().err.strip().splitlines()[-1]


def test_cli_round_trip(tmp_path, small, minari_root, capsys):
    demos = small.save(tmp_path / "demos.npz")
    export = ["export", "--demos", str(demos), "--format", "minari", "--name", "aril/pp-v3"]
    assert main(export) == 0
    assert "Minari dataset aril/pp-v3" in capsys.readouterr().out
    out = tmp_path / "back.npz"
    assert main(["collect", "--from-minari", "aril/pp-v3", "--out", str(out)]) == 0
    assert_same(small, DemoDataset.load(out, task=TASK))

    assert main(export) == 2  # exists: one line, exit 2, nothing changed
    assert "already exists" in _last_err_line(capsys)
    assert_same(small, load_minari("aril/pp-v3"))
    wrong = ["collect", "--from-minari", "aril/pp-v3", "--task", "stack2", "--out", str(out)]
    assert main(wrong) == 2
    assert "expected 'stack2'" in _last_err_line(capsys)
    bad_name = ["export", "--demos", str(demos), "--format", "minari", "--name", "pp"]
    assert main(bad_name) == 2
    assert "invalid Minari dataset id 'pp'" in _last_err_line(capsys)


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["collect", "--episodes", "2", "--out", "x.npz"], "--task"),
        (["collect", "--task", "stack2", "--out", "x.npz"], "--episodes"),
        (["collect", "--from-minari", "aril/pp-v0", "--episodes", "2", "--out", "x.npz"], "--ep"),
        (["export", "--demos", "d.npz", "--format", "parquet", "--name", "aril/pp-v0"], "parquet"),
    ],
)
def test_cli_bad_combinations_name_the_option(argv, needle, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    assert needle in _last_err_line(capsys)
