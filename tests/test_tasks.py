"""Tasks as plug-ins: the registry, plug-in files from outside the package, and the rule
that nothing outside ``aril/tasks`` branches on a task name or a cube count."""

import ast
import dataclasses
import json
import textwrap
from pathlib import Path

import numpy as np
import pytest

from aril.cli import main
from aril.data.demos import collect, demonstrate
from aril.envs import make_env, sample_instance
from aril.tasks import (
    PLUGINS_ENV,
    TASKS,
    add_plugin,
    get_task,
    load_plugin,
    make_expert,
    register_task,
    registry_scope,
)

SRC = Path(__file__).resolve().parents[1] / "src" / "aril"

PLUGIN = textwrap.dedent(
    """
    import dataclasses
    import numpy as np
    from aril.tasks import get_task, register_task
    from aril.tasks.fetch.layout import GRIPPER_START_XYZ, TABLE_CUBE_Z

    def sample_scene(rng):
        # Pick and place with the goal always on the table, right of the gripper start.
        xy = GRIPPER_START_XYZ[:2] + np.array([0.0, 0.12]) + rng.uniform(-0.02, 0.02, 2)
        goal = np.array([*(GRIPPER_START_XYZ[:2] + np.array([0.1, -0.1])), TABLE_CUBE_Z])
        return xy[None, :], goal

    register_task(dataclasses.replace(
        get_task("pick_and_place"), name="{name}", title="A test task",
        sample_scene=sample_scene,
    ))
    """
)


@pytest.fixture
def plugin_file(tmp_path, monkeypatch):
    """A plug-in task file; the registry is restored afterwards."""
    path = tmp_path / "my_task.py"
    path.write_text(PLUGIN.replace("{name}", "pick_right"))
    monkeypatch.delenv(PLUGINS_ENV, raising=False)
    with registry_scope():
        yield path


def test_a_plugin_loads_again_after_its_scope_is_undone():
    """A test module that registers a plug-in for itself must leave the registry as it found
    it, plug-in file included, so that a later module can load the same file afresh: the
    suite passes in any file order."""
    push = Path(__file__).resolve().parents[1] / "examples" / "push_task.py"
    for _ in range(2):
        with registry_scope():
            add_plugin(push)
            assert get_task("push").name == "push"
        assert "push" not in TASKS
        with pytest.raises(ValueError, match="unknown task 'push'"):
            get_task("push")


def test_unknown_task_lists_the_valid_ones():
    with pytest.raises(
        ValueError, match=r"unknown task 'pik'.*pick_and_place, rs_can, rs_lift, rs_stack, stack2"
    ):
        get_task("pik")


def test_a_task_object_is_accepted_where_a_name_is_and_a_foreign_one_refused_in_a_line():
    task = get_task("pick_and_place")
    assert get_task(task) is task
    assert make_env(task).task is task
    copy = dataclasses.replace(task)  # equal fields, but not the registered object
    with pytest.raises(ValueError, match=r"^task 'pick_and_place' is not the registered") as e:
        get_task(copy)
    assert "\n" not in str(e.value) and len(str(e.value)) < 200
    with pytest.raises(ValueError, match="a task is named by a string, got a int"):
        get_task(3)


def test_a_task_registered_twice_is_refused():
    other = dataclasses.replace(get_task("stack2"))
    with pytest.raises(ValueError, match="already registered"):
        register_task(other)


def test_a_plugin_file_registers_a_task_that_runs_end_to_end(plugin_file):
    load_plugin(plugin_file)
    task = get_task("pick_right")
    inst = sample_instance("pick_right", 3)
    np.testing.assert_allclose(inst.goal[:2], [1.44193373, 0.64910104])
    env = make_env("pick_right")
    env.reset(options={"instance": inst})
    assert env.task is task
    ds = collect("pick_right", 2, seed=0)
    assert ds.task == "pick_right" and all(t.success for t in ds.trajectories)


def test_cli_plugin_flag_before_the_command(plugin_file, capsys):
    argv = ["--plugin", str(plugin_file), "expert-check", "--task", "pick_right"]
    assert main([*argv, "--episodes", "3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["task"] == "pick_right" and out["episodes"] == 3


def test_plugins_from_the_environment(plugin_file, monkeypatch):
    monkeypatch.setenv(PLUGINS_ENV, str(plugin_file))
    assert get_task("pick_right").title == "A test task"


def test_a_missing_or_broken_plugin_is_one_line_error(tmp_path, capsys):
    assert main(["--plugin", str(tmp_path / "nope.py"), "expert-check", "--task", "x"]) == 2
    assert "plugin file not found" in capsys.readouterr().err
    bad = tmp_path / "bad.py"
    bad.write_text("raise RuntimeError('boom')\n")
    assert main(["--plugin", str(bad), "expert-check", "--task", "x"]) == 2
    err = capsys.readouterr().err
    assert "bad.py failed: RuntimeError: boom" in err and len(err.strip().splitlines()) == 1


def _branches_on_a_task(node: ast.AST) -> bool:
    if not isinstance(node, ast.Compare):
        return False
    parts = [node.left, *node.comparators]
    names = {"pick_and_place", "stack2"}
    for p in parts:
        if isinstance(p, ast.Constant) and p.value in names:
            return True
        if isinstance(p, ast.Attribute) and p.attr == "n_cubes":
            return True
        if isinstance(p, ast.Tuple | ast.List | ast.Set) and any(
            isinstance(e, ast.Constant) and e.value in names for e in p.elts
        ):
            return True
    return False


def test_nothing_outside_the_tasks_package_branches_on_a_task():
    found = []
    for path in sorted(SRC.rglob("*.py")):
        if "tasks" in path.relative_to(SRC).parts:
            continue
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if _branches_on_a_task(node):
                found.append(f"{path.relative_to(SRC)}:{node.lineno}")
    assert not found, found


def test_the_branch_check_can_fail():
    tree = ast.parse('if task == "stack2" or spec.n_cubes == 1 or t in ("stack2",): pass')
    assert sum(_branches_on_a_task(n) for n in ast.walk(tree)) == 3


# --- bad task definitions: one line naming the value, nothing written -------------------------


def _fetch_variant(**changes):
    return dataclasses.replace(get_task("pick_and_place"), name="variant", **changes)


def test_an_unknown_mujoco_name_in_a_fetch_scene_is_named():
    """A second cube the scene does not have: mj_name2id's -1 used to index the last joint."""
    from aril.tasks.fetch import fetch_layout

    spec = _fetch_variant(
        n_cubes=2, obs_dim=40, state_layout=fetch_layout(2), success=lambda s: False
    )
    with pytest.raises(ValueError, match="the Fetch scene has no joint named 'object1:joint'"):
        spec.make_env()


def test_a_scene_whose_state_differs_from_the_declared_layout_is_refused():
    names = [*get_task("pick_and_place").state_layout, "extra"]
    spec = _fetch_variant(obs_dim=26, state_layout=tuple(names))
    with pytest.raises(ValueError, match="declares a 32-number state, but its scene"):
        spec.make_env()


@pytest.mark.parametrize(
    ("action", "says"),
    [(np.zeros(3), r"must have shape \(4,\), got \(3,\)"), (np.full(4, np.nan), "non-finite")],
)
def test_an_expert_with_bad_actions_is_named_and_nothing_is_written(tmp_path, action, says):
    with registry_scope():
        register_task(_fetch_variant(expert=lambda s: action))
        with pytest.raises(
            ValueError, match=f"the scripted expert returned a bad action: .*{says}"
        ):
            collect("variant", 1, seed=0)
        out = tmp_path / "demos.npz"
        assert main(["collect", "--task", "variant", "--episodes", "1", "--out", str(out)]) == 2
        assert not out.exists()


def test_expert_actions_are_clipped_to_the_task_bounds_before_labelling():
    with registry_scope():
        register_task(_fetch_variant(expert=lambda s: np.array([3.0, -7.0, 0.5, 11.0])))
        env = make_env("variant")
        env.reset(seed=0)
        traj = demonstrate(env, make_expert("variant"), max_steps=3)
        assert np.array_equal(traj.actions, np.tile([1.0, -1.0, 0.5, 1.0], (3, 1)))
