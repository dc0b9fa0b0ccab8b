"""The Meta-World task of ``examples/window_open_task.py``, a plug-in that aril does not build
in: its env's lean step against Meta-World's own ``window-open-v3`` step, bit for bit, an
exact snapshot replay, the expert through the command line, and a smoke Table 1 AL job."""

import json
import pickle
from pathlib import Path

import metaworld
import numpy as np
import pytest
from metaworld.env_dict import ALL_V3_ENVIRONMENTS

from aril.cli import main
from aril.envs import make_env
from aril.tasks import add_plugin, get_task, registry_scope
from aril.tasks.metaworld import specs
from test_metaworld_env import _actions, _physics  # the built-ins' checks, reused
from test_metaworld_tasks import check_smoke_al_job

PLUGIN = Path(__file__).resolve().parents[1] / "examples" / "window_open_task.py"
TASK = "mw_window_open"
ENV = "window-open-v3"


@pytest.fixture(scope="module", autouse=True)
def window_open():
    """The task, registered for this module only. registry_scope restores the task registry
    and ARIL_PLUGINS; the plug-in's register_spec also adds to the Meta-World spec tables,
    which are restored here (other tests expect aril's six there)."""
    saved = dict(specs.SPECS), dict(specs.BY_ENV_NAME)
    try:
        with registry_scope():
            add_plugin(PLUGIN)
            yield get_task(TASK)
    finally:
        for table, old in zip((specs.SPECS, specs.BY_ENV_NAME), saved, strict=True):
            table.clear()
            table.update(old)


def _mw_task(inst) -> metaworld.Task:
    """MT1's task data for ``inst``: the env class, the vector, the goal visible (as
    tests/test_metaworld_env.py builds it)."""
    data = {
        "env_cls": ALL_V3_ENVIRONMENTS[ENV],
        "rand_vec": np.array(inst.rand_vec),
        "partially_observable": False,
    }
    return metaworld.Task(env_name=ENV, data=pickle.dumps(data))


def test_the_spec_is_meta_worlds(window_open):
    """The plug-in's stated facts against the env: its reset space, and a quaternion-free
    observation."""
    spec = specs.get_spec(ENV)
    assert window_open.spec is spec and spec.name == TASK
    raw = ALL_V3_ENVIRONMENTS[ENV]()
    space = raw._random_reset_space
    assert tuple(space.low) == spec.reset_low and tuple(space.high) == spec.reset_high
    assert np.array_equal(raw._get_quat_objects(), np.zeros(4))


def test_lean_step_equals_metaworld_step(window_open):
    """Reset and an episode of lean steps (advance) give Meta-World's own observations,
    success and simulator state, bit for bit; then a second instance from the used
    simulator with step(), whose reward must be Meta-World's too."""
    env = make_env(TASK)
    expert = window_open.expert
    rng = np.random.default_rng(7)
    first = window_open.sample_instance(3)
    raw = ALL_V3_ENVIRONMENTS[ENV]()
    raw.set_task(_mw_task(first))
    for inst, lean in ((first, True), (window_open.sample_instance(11), False)):
        state, _ = env.reset(options={"instance": inst})
        raw.set_task(_mw_task(inst))
        obs, _ = raw.reset()
        np.testing.assert_array_equal(state, obs)
        np.testing.assert_array_equal(_physics(env.model, env.data), _physics(raw.model, raw.data))
        ever_solved = False
        for _ in range(env.max_steps):
            a = _actions(expert, rng, state)
            obs, ref_reward, _, _, ref_info = raw.step(np.clip(a, -1.0, 1.0))
            if lean:
                state, solved, _ = env.advance(a)
            else:
                state, reward, solved, _, _ = env.step(a)
                assert reward == ref_reward
            np.testing.assert_array_equal(state, obs)
            assert solved == bool(ref_info["success"]) == env.is_success()
            ever_solved |= solved
        assert ever_solved  # the success test was exercised both ways
        np.testing.assert_array_equal(_physics(env.model, env.data), _physics(raw.model, raw.data))
    env.close()


def test_a_snapshot_replays_exactly_in_another_env(window_open):
    a, b = make_env(TASK), make_env(TASK)
    expert = window_open.expert
    a.reset(seed=5)
    for _ in range(30):  # partway: the hand is on its way down to the handle
        a.advance(expert(a.flat_state()))
    snap = a.snapshot()
    rng = np.random.default_rng(2)
    acts = [_actions(expert, rng, a.flat_state())]
    ref = [a.advance(acts[0])]
    for _ in range(39):
        acts.append(_actions(expert, rng, ref[-1][0]))
        ref.append(a.advance(acts[-1]))
    b.reset(seed=6)  # another instance first: the window elsewhere in the model
    for _ in range(10):
        b.advance(expert(b.flat_state()))
    b.reset(options={"instance": snap.instance})
    b.restore(snap)
    assert b.steps == 30 and b.flat_state().tobytes() == snap.state.tobytes()
    for act, (s_ref, solved_ref, out_ref) in zip(acts, ref, strict=True):
        s, solved, out = b.advance(act)
        assert s.tobytes() == s_ref.tobytes() and (solved, out) == (solved_ref, out_ref)


@pytest.mark.parametrize("takeover", [False, True])
def test_expert_check_from_the_command_line(capsys, takeover):
    argv = ["--plugin", str(PLUGIN), "expert-check", "--task", TASK, "--episodes", "5"]
    assert main([*argv, "--seed", "0", "--json", *(["--takeover"] if takeover else [])]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["task"] == TASK and out["episodes"] == 5
    assert out["success_rate"] == 1.0
    assert out["expert_budget"] == 120


def test_a_smoke_table1_al_job_runs_on_the_plugin():
    check_smoke_al_job(TASK)
