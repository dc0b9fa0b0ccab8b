"""Demonstration datasets: round trip, validation errors, atomic saving."""

import json
import os
import zipfile

import numpy as np
import pytest

from aril.data.demos import (
    DatasetError,
    DemoDataset,
    Trajectory,
    collect,
    held_out_seeds,
    instance_seeds,
)
from aril.envs import sample_instance


@pytest.fixture(scope="module")
def small() -> DemoDataset:
    return collect("pick_and_place", 3, seed=0)


def test_round_trip(tmp_path, small):
    path = small.save(tmp_path / "d.npz")
    back = DemoDataset.load(path, task="pick_and_place")
    assert len(back) == len(small)
    for a, b in zip(small.trajectories, back.trajectories, strict=True):
        np.testing.assert_array_equal(a.states, b.states)
        np.testing.assert_array_equal(a.actions, b.actions)
        np.testing.assert_array_equal(a.next_states, b.next_states)
        assert a.instance == b.instance
        assert (a.success, a.source, a.takeover_step) == (b.success, b.source, b.takeover_step)
    assert back.metadata["seed"] == 0


def test_atomic_files_get_ordinary_permissions(tmp_path, small, umask_022):
    # The temporary file is created 0600; the renamed result must be what open() would give.
    path = small.save(tmp_path / "d.npz")
    assert path.stat().st_mode & 0o777 == 0o644


def test_next_states_follow_states_within_a_trajectory(small):
    for t in small.trajectories:
        np.testing.assert_array_equal(t.next_states[:-1], t.states[1:])
    arr = small.arrays()
    assert arr["states"].shape[0] == small.n_transitions == arr["traj_index"].shape[0]


def test_truncated_file_gives_one_line_error_naming_it(tmp_path, small):
    path = small.save(tmp_path / "d.npz")
    payload = path.read_bytes()
    path.write_bytes(payload[: len(payload) // 2])
    with pytest.raises(DatasetError) as e:
        DemoDataset.load(path)
    msg = str(e.value)
    assert str(path) in msg and "\n" not in msg


def test_garbage_file_is_refused(tmp_path):
    path = tmp_path / "junk.npz"
    path.write_bytes(b"this is not a dataset")
    with pytest.raises(DatasetError, match=r"junk\.npz"):
        DemoDataset.load(path)


def test_npz_without_aril_keys_is_refused(tmp_path):
    path = tmp_path / "other.npz"
    np.savez(path, x=np.zeros(3))
    with pytest.raises(DatasetError, match="missing"):
        DemoDataset.load(path)


def test_wrong_task_is_refused(tmp_path, small):
    path = small.save(tmp_path / "d.npz")
    with pytest.raises(DatasetError, match="expected 'stack2'"):
        DemoDataset.load(path, task="stack2")


def test_shape_mismatch_is_refused(tmp_path, small):
    path = small.save(tmp_path / "d.npz")
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    data["actions"] = data["actions"][:, :3]
    bad = tmp_path / "bad.npz"
    np.savez(bad, **data)
    with pytest.raises(DatasetError, match="actions has shape"):
        DemoDataset.load(bad)


def test_missing_file_is_refused(tmp_path):
    with pytest.raises(DatasetError, match="no such dataset file"):
        DemoDataset.load(tmp_path / "nope.npz")


def test_failed_save_keeps_the_old_file(tmp_path, small, monkeypatch):
    path = small.save(tmp_path / "d.npz")
    before = path.read_bytes()

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        DemoDataset("pick_and_place", small.trajectories[:1]).save(path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.npz"]
    assert zipfile.is_zipfile(path)


def test_trajectory_validation():
    inst = sample_instance("pick_and_place", 0)
    s = np.zeros((3, 31))
    with pytest.raises(ValueError, match="actions"):
        Trajectory(s, np.zeros((2, 4)), s, inst, True)
    with pytest.raises(ValueError, match="source"):
        Trajectory(s, np.zeros((3, 4)), s, inst, True, source="oracle")
    bad = s.copy()
    bad[1, 4] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        Trajectory(bad, np.zeros((3, 4)), s, inst, True)
    with pytest.raises(ValueError, match="shape"):
        Trajectory(np.zeros((3, 49)), np.zeros((3, 4)), np.zeros((3, 49)), inst, True)


def test_seed_streams_are_reproducible_and_test_set_is_disjoint():
    a = instance_seeds(3, 50, "passive")
    assert a == instance_seeds(3, 50, "passive")
    assert a != instance_seeds(4, 50, "passive")
    assert instance_seeds(3, 10, "passive") == a[:10]
    test = set(held_out_seeds(300))
    assert len(test) == 300
    for seed in range(5):
        for stream in ("passive", "active", "collect"):
            assert not test & set(instance_seeds(seed, 300, stream))
    with pytest.raises(ValueError, match="-1"):
        instance_seeds(0, -1, "passive")


def test_human_source_and_info_round_trip_and_files_without_info_still_load(tmp_path, small):
    t = small.trajectories[0]
    info = {"gate": {"estimator": "dae_rollout(horizon=5)"}, "uncertainty": 0.25}
    human = Trajectory(t.states, t.actions, t.next_states, t.instance, True, "human", 3, info=info)
    ds = DemoDataset("pick_and_place", [*small.trajectories, human], {})
    back = DemoDataset.load(ds.save(tmp_path / "h.npz"))
    assert back.trajectories[-1].source == "human"
    assert back.trajectories[-1].info == info
    assert back.trajectories[0].info == {}
    # A trajectory without info is written as before: its header entry has no "info" key.
    with np.load(tmp_path / "h.npz") as z:
        header = json.loads(z["header"].tobytes().decode())
    assert "info" not in header["trajectories"][0]
    assert header["trajectories"][-1]["info"] == info
