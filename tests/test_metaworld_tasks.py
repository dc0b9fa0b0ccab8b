"""Meta-World tasks through aril's own front doors: the registry, the command line, datasets
and their files, Minari, the learning loop and rendering. The env itself (lean step,
snapshots, instances, experts) is tested in ``test_metaworld_env.py``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from aril.cli import main
from aril.data.demos import DatasetError, DemoDataset, collect
from aril.data.minari import export_minari, load_minari
from aril.envs import instance_from_dict, make_env, sample_instance
from aril.experiments.grids import jobs_for, run_job
from aril.experiments.presets import QUICK, SMOKE
from aril.render.rollouts import make_render_env
from aril.tasks import TASKS, get_task
from aril.tasks.metaworld.specs import SPECS

MW = [name for name, t in TASKS.items() if t.family == "metaworld"]
TASK = "mw_reach"


def test_the_six_tasks_are_registered_with_their_specs():
    assert sorted(MW) == sorted(SPECS)
    assert len(MW) == 6
    for name in MW:
        t = get_task(name)
        assert (t.state_dim, t.action_dim, t.goal_dim) == (39, 4, 3)
        assert t.max_steps == SPECS[name].max_steps
        assert t.observation_parts() is None  # Meta-World observes a flat Box
        assert set(t.presets) == {"paper", "quick", "smoke"}


def test_expert_check_from_the_command_line(capsys):
    assert main(["expert-check", "--task", TASK, "--episodes", "3", "--takeover", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["task"] == TASK and out["success_rate"] == 1.0


@pytest.fixture(scope="module")
def demos() -> DemoDataset:
    return collect(TASK, 3, seed=0)


def test_a_dataset_round_trips_and_keeps_its_family(demos, tmp_path):
    path = demos.save(tmp_path / "mw.npz")
    back = DemoDataset.load(path, task=TASK)
    for a, b in zip(demos.trajectories, back.trajectories, strict=True):
        assert a.states.tobytes() == b.states.tobytes()
        assert a.actions.tobytes() == b.actions.tobytes()
        assert a.instance == b.instance
    inst = demos.trajectories[0].instance
    assert instance_from_dict(json.loads(json.dumps(inst.to_dict()))) == inst


def test_a_dataset_of_another_family_is_one_line(demos, tmp_path):
    path = demos.save(tmp_path / "mw.npz")
    with pytest.raises(
        DatasetError,
        match="dataset is of the metaworld family \\(task 'mw_reach'\\), not fetch like",
    ):
        DemoDataset.load(path, task="pick_and_place")


def test_minari_round_trip_is_exact(demos, tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    export_minari(demos, "aril/mw-reach-expert-v0")
    back = load_minari("aril/mw-reach-expert-v0", task=TASK)
    for a, b in zip(demos.trajectories, back.trajectories, strict=True):
        assert a.states.tobytes() == b.states.tobytes()
        assert a.actions.tobytes() == b.actions.tobytes()
        assert a.instance == b.instance and a.success == b.success


def check_smoke_al_job(task: str) -> None:
    """The whole loop (collect, train, the 5-step DAE gate, takeovers, retrain, evaluate) of
    ``task``'s smoke Table 1 ``al_rollout5`` job."""
    job = next(j for j in jobs_for("table1", SMOKE, (task,)) if j.method == "al_rollout5")
    rec = run_job(job)
    m = rec["metrics"]
    assert len(m["test_successes"]) == SMOKE.sizes(task).test_instances
    assert m["n_demos"] == job.params["n_demos"]
    assert m["instances_tried"] >= m["n_demos"]


def test_a_smoke_table1_al_job_runs_on_meta_world():
    check_smoke_al_job(TASK)


def test_the_quick_preset_runs_one_meta_world_task_in_table1():
    tasks = {j.task for j in jobs_for("table1", QUICK)}
    assert tasks == {"pick_and_place", "stack2", "mw_pick_place"}


def test_render_gives_frames_of_the_scene():
    env = make_render_env(TASK, 64, 48)
    env.reset(options={"instance": sample_instance(TASK, 3)})
    frame = env.render()
    assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8
    assert frame.std() > 5  # a picture, not a blank buffer


def test_an_env_restored_from_a_snapshot_replays_exactly():
    a, b = make_env(TASK), make_env(TASK)
    a.reset(seed=5)
    expert = get_task(TASK).expert
    for _ in range(7):
        a.advance(expert(a.flat_state()))
    snap = a.snapshot()
    b.reset(options={"instance": a.instance})
    b.restore(snap)
    for _ in range(10):
        act = expert(a.flat_state())
        sa, sb = a.advance(act), b.advance(act)
        assert sa[0].tobytes() == sb[0].tobytes() and sa[1:] == sb[1:]
