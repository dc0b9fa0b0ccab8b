"""Minari export and import: a bit-identical round trip, refusals, and the command line."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import minari
import numpy as np
import pytest
from minari.data_collector import EpisodeBuffer
from minari.namespace import list_local_namespaces

from aril.cli import main
from aril.data import DatasetError, DemoDataset, Trajectory, collect, demonstrate
from aril.envs import make_env
from aril.envs.instances import sample_instance
from aril.minari_io import check_dataset_id, export_minari, load_minari
from aril.tasks import get_task, make_expert

TASK = "pick_and_place"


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
    ds.add(active)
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


def _raw_dataset(dataset_id: str, obs_dim: int, header: dict | None, act_high: float = 1.0):
    """A Minari dataset of one random episode, written with Minari alone."""
    T = 4
    rng = np.random.default_rng(0)
    buf = EpisodeBuffer(
        observations=rng.normal(size=(T + 1, obs_dim)),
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
            observation_space=gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float64),
            action_space=gym.spaces.Box(-act_high, act_high, (4,), np.float64),
            data_format="hdf5",
        )
    if header is not None:
        ds.storage.update_metadata({"aril": header})


def _header(task: str) -> dict:
    spec = get_task(task)
    return {
        "format_version": 1,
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
    assert mds.observation_space.shape == (get_task(TASK).state_dim,)
    meta = mds.storage.metadata
    assert meta["aril"]["task"] == TASK and meta["author"] == {"tests"}
    assert "5 aril expert demonstrations of pick_and_place" in meta["description"]
    for ep, tr in zip(mds.iterate_episodes(), small.trajectories, strict=True):
        T = len(tr)
        np.testing.assert_array_equal(ep.observations[:-1], tr.states)
        np.testing.assert_array_equal(ep.observations[-1], tr.next_states[-1])
        assert ep.rewards.tolist() == [0.0] * (T - 1) + [float(tr.success)]
        assert ep.terminations.tolist() == [False] * (T - 1) + [tr.success]
        assert ep.truncations.tolist() == [False] * (T - 1) + [not tr.success]
        assert ep.infos["is_success"].tolist() == [False] * T + [tr.success]
    episode_meta = next(iter(mds.storage.get_episode_metadata([3])))
    assert episode_meta["aril_source"] == "active" and episode_meta["aril_takeover_step"] == 8
    assert json.loads(episode_meta["aril_instance"])["seed"] == 10_001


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
