"""The user's task of ``examples/push_task.py``: a plug-in registered from outside the
package, its scripted expert, the lean env step on a blocked gripper, and a smoke AL loop."""

import json
from pathlib import Path

import numpy as np
import pytest

from aril.cli import main
from aril.envs import make_env
from aril.learn.config import TrainConfig
from aril.loop.algorithms import active_learning
from aril.tasks import add_plugin, get_task, registry_scope

PLUGIN = Path(__file__).resolve().parents[1] / "examples" / "push_task.py"


@pytest.fixture(scope="module", autouse=True)
def push():
    """The push task, registered for this module only (the registry and ARIL_PLUGINS are
    restored afterwards, so other tests see aril's own tasks)."""
    with registry_scope():
        add_plugin(PLUGIN)
        yield get_task("push")


@pytest.mark.parametrize("takeover, floor", [(False, 0.97), (True, 0.90)])
def test_push_expert_check(capsys, takeover, floor):
    argv = ["--plugin", str(PLUGIN), "expert-check", "--task", "push", "--episodes", "60"]
    assert main([*argv, "--seed", "0", "--json", *(["--takeover"] if takeover else [])]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["task"] == "push" and out["episodes"] == 60
    assert out["success_rate"] >= floor


def test_push_lean_step_equals_gymnasium_on_a_blocked_gripper():
    env = make_env("push")
    env.reset(seed=5)
    u, d = env.unwrapped, env.unwrapped.data
    assert u.block_gripper
    snap = env.snapshot()
    acts = np.random.default_rng(5).uniform(-1, 1, size=(15, 4))
    lean = [env.advance(a)[0] for a in acts]
    env.restore(snap)
    for a, s in zip(acts, lean, strict=True):
        u.step(a)  # gymnasium-robotics' own step: _set_action honours block_gripper
        np.testing.assert_array_equal(env.reference_flat_state(), s)
    assert np.all(np.abs(d.qpos[env._obs.finger_qpos]) < 1e-9)  # the fingers stay shut


def test_push_instances_and_layout(push):
    from aril.envs import sample_instance

    inst = sample_instance("push", 11)
    assert inst.goal[2] == pytest.approx(0.42489222)
    env = make_env("push")
    env.reset(options={"instance": inst})
    s = env.flat_state()
    assert s.shape == (push.state_dim,) == (31,)
    np.testing.assert_allclose(s[3:5], inst.cube_xy[0], atol=2e-3)
    assert not env.is_success()


def test_push_smoke_active_learning():
    cfg = TrainConfig.for_task("push", seed=0, policy_steps=60, dynamics_steps=40, dae_steps=60)
    setting = get_task("push").sizes("smoke").table1["al_rollout5"]
    res = active_learning("push", setting, seed=0, config=cfg)
    assert len(res.dataset) == setting.n_demos == res.stats.demos
    assert res.stats.active_demos == round(setting.gamma * setting.n_demos)
    assert res.bundle.task == "push" and res.bundle.dynamics is not None
