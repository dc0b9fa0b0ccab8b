"""The Meta-World task family (aril.tasks.metaworld): exactness against Meta-World's own env,
snapshots, instances, experts, spaces and action checks, for the six tasks."""

from __future__ import annotations

import ast
import json
import pickle
import sys
from pathlib import Path

import metaworld
import mujoco
import numpy as np
import pytest
from metaworld.env_dict import ALL_V3_ENVIRONMENTS

from aril.tasks.metaworld.env import (
    MetaWorldEnv,
    MetaWorldInstance,
    MetaWorldSnapshot,
    sample_instance,
)
from aril.tasks.metaworld.experts import DOOR_CLOSED_QUAT, make_expert
from aril.tasks.metaworld.rotation import quat_from_matrix
from aril.tasks.metaworld.specs import SPECS, STATE_DIM, get_spec, state_success

TASKS = list(SPECS)
_STATE = mujoco.mjtState.mjSTATE_INTEGRATION


def _mw_task(task: str, inst: MetaWorldInstance) -> metaworld.Task:
    """MT1's task data for ``inst``: the env class, the vector, the goal visible."""
    spec = get_spec(task)
    cls = ALL_V3_ENVIRONMENTS[spec.env_name]
    data = {"env_cls": cls, "rand_vec": np.array(inst.rand_vec), "partially_observable": False}
    return metaworld.Task(env_name=spec.env_name, data=pickle.dumps(data))


def _raw_env(task: str, inst: MetaWorldInstance):
    """A plain Meta-World env holding ``inst`` the MT1 way (set_task; reset still to do)."""
    raw = ALL_V3_ENVIRONMENTS[get_spec(task).env_name]()
    raw.set_task(_mw_task(task, inst))
    return raw


def _physics(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    out = np.empty(mujoco.mj_stateSize(m, _STATE))
    mujoco.mj_getState(m, d, out, _STATE)
    return out


def _actions(expert, rng: np.random.Generator, state: np.ndarray) -> np.ndarray:
    """Mostly the expert with noise, sometimes uniform, sometimes out of range (clipped)."""
    u = rng.random()
    if u < 0.15:
        return rng.uniform(-1.0, 1.0, 4)
    if u < 0.25:
        return rng.uniform(-3.0, 3.0, 4)
    return expert(state) + rng.normal(0.0, 0.2, 4)


@pytest.fixture(scope="module")
def produced_states() -> dict[str, list[np.ndarray]]:
    """States the tests below produced, per task (for the space and state-rule checks)."""
    return {t: [] for t in TASKS}


@pytest.mark.parametrize("task", TASKS)
def test_lean_step_equals_metaworld_step(task, produced_states):
    """Reset and an episode of lean steps give Meta-World's own observations, rewards,
    success and simulator state, bit for bit; a second instance after the first too (the
    reset then starts from a used simulator)."""
    env = MetaWorldEnv(task)
    expert = make_expert(task)
    rng = np.random.default_rng(7)
    raw = _raw_env(task, sample_instance(task, 3))
    for seed in (3, 11):
        inst = sample_instance(task, seed)
        state, info = env.reset(options={"instance": inst})
        assert info["instance"] == inst
        raw.set_task(_mw_task(task, inst))
        obs, _ = raw.reset()
        np.testing.assert_array_equal(state, obs)
        np.testing.assert_array_equal(_physics(env._m, env._d), _physics(raw.model, raw.data))
        produced_states[task].append(state)
        for _ in range(env.max_steps):
            a = _actions(expert, rng, state)
            state, reward, terminated, truncated, info = env.step(a)
            obs, ref_reward, _, _, ref_info = raw.step(np.clip(a, -1.0, 1.0))
            np.testing.assert_array_equal(state, obs)
            assert reward == ref_reward
            assert info["success"] == ref_info["success"]
            assert terminated == bool(ref_info["success"]) == env.is_success()
            produced_states[task].append(state)
        assert truncated or terminated
        np.testing.assert_array_equal(_physics(env._m, env._d), _physics(raw.model, raw.data))
    env.close()


@pytest.mark.parametrize("task", TASKS)
def test_advance_equals_step_and_counts(task):
    """advance() is step() without the reward; counters and out-of-time work as TaskEnv's."""
    a_env, b_env = MetaWorldEnv(task, max_steps=12), MetaWorldEnv(task, max_steps=12)
    expert = make_expert(task)
    sa, _ = a_env.reset(seed=5)
    sb, _ = b_env.reset(seed=5)
    for t in range(1, 13):
        a = expert(sa)
        sa, solved, out = a_env.advance(a)
        sb, _, term, _, _ = b_env.step(a)
        np.testing.assert_array_equal(sa, sb)
        np.testing.assert_array_equal(a_env.flat_state(), sa)
        assert solved == term
        assert out == (t == 12)
        assert a_env.steps == t and a_env.mw.curr_path_length == t
    a_env.physics_step(np.zeros(4))
    assert a_env.steps == 12 and a_env.physics_steps == 13


@pytest.mark.parametrize("task", TASKS)
def test_reference_reset_and_step(task):
    """The env's Meta-World-path reset and step agree with its lean ones."""
    env = MetaWorldEnv(task)
    inst = sample_instance(task, 8)
    s_lean, _ = env.reset(options={"instance": inst})
    phys = _physics(env._m, env._d)
    np.testing.assert_array_equal(env.reference_reset(inst), s_lean)
    np.testing.assert_array_equal(_physics(env._m, env._d), phys)
    snap = env.snapshot()
    actions = [np.array([0.5, -0.3, -0.8, 1.0])] * 5
    lean = [env.advance(a)[0] for a in actions]
    env.restore(snap)
    for a, s in zip(actions, lean, strict=True):
        obs, _, _, _, info = env.reference_step(a)
        np.testing.assert_array_equal(obs, s)
        assert env.is_success() == bool(info["success"])
    np.testing.assert_array_equal(env.advance(actions[0])[0], env.flat_state())


@pytest.mark.parametrize("task", TASKS)
def test_snapshot_restores_exactly_into_another_env(task, produced_states):
    """A mid-episode snapshot restored into a second env (which ran another instance first)
    replays 20 actions into bit-identical states, rewards and success; and into the first
    env after it went on."""
    env = MetaWorldEnv(task)
    expert = make_expert(task)
    rng = np.random.default_rng(1)
    s, _ = env.reset(seed=21)
    for _ in range(25):
        s, _, _ = env.advance(expert(s))
    snap = env.snapshot()
    assert isinstance(snap, MetaWorldSnapshot) and snap.step == 25
    np.testing.assert_array_equal(snap.state, s)
    actions = [_actions(expert, rng, s) for _ in range(20)]
    ref = [env.step(a) for a in actions]

    other = MetaWorldEnv(task)
    o, _ = other.reset(seed=22)
    for _ in range(10):
        o, _, _ = other.advance(expert(o))
    with pytest.raises(ValueError, match="instance"):
        other.restore(snap)
    other.reset(options={"instance": snap.instance})
    for _ in range(3):
        other.advance(rng.uniform(-1, 1, 4))
    for target in (other, env):
        target.restore(snap)
        np.testing.assert_array_equal(target.flat_state(), snap.state)
        assert target.steps == 25
        for a, (s_ref, r_ref, term_ref, _, info_ref) in zip(actions, ref, strict=True):
            s2, r2, term2, _, info2 = target.step(a)
            np.testing.assert_array_equal(s2, s_ref)
            assert r2 == r_ref and term2 == term_ref and info2["success"] == info_ref["success"]
            produced_states[task].append(s2)

    wrong = TASKS[(TASKS.index(task) + 1) % len(TASKS)]
    with pytest.raises(ValueError, match="task"):
        MetaWorldEnv(wrong).restore(snap)


@pytest.mark.parametrize("task", TASKS)
def test_expert_solves_from_reset(task, produced_states):
    env = MetaWorldEnv(task)
    expert = make_expert(task)
    for seed in range(5):
        s, _ = env.reset(seed=1000 + seed)
        solved = False
        while not solved:
            s, solved, out = env.advance(expert(s))
            produced_states[task].append(s)
            if out:
                break
        assert solved, f"{task} expert failed instance seed {1000 + seed} in {env.max_steps}"


@pytest.mark.parametrize("task", TASKS)
def test_instances(task):
    """Reproducible from a seed, distinct across seeds, Meta-World's reset space and
    validity (as MT1's train tasks), exact JSON round trip, value equality."""
    spec = get_spec(task)
    a, b = sample_instance(task, 42), sample_instance(spec.env_name, 42)
    assert a == b and a.seed == 42 and a.task == spec.name
    assert not a.rand_vec.flags.writeable
    insts = [sample_instance(task, s) for s in range(100)]
    vecs = np.array([i.rand_vec for i in insts])
    varying = np.array(spec.reset_high) > np.array(spec.reset_low)
    assert len(np.unique(vecs[:, varying], axis=0)) == 100
    big = sample_instance(task, 2**100)
    assert big == sample_instance(task, 2**100) and big != sample_instance(task, 2**100 + 1)

    env = MetaWorldEnv(task)
    space = env.mw._random_reset_space
    np.testing.assert_array_equal(space.low, spec.reset_low)
    np.testing.assert_array_equal(space.high, spec.reset_high)
    mt1 = metaworld.MT1(spec.env_name, seed=0)
    mt1_vecs = np.array([pickle.loads(t.data)["rand_vec"] for t in mt1.train_tasks])
    for v in (*vecs, *mt1_vecs):
        assert space.contains(v) and spec.instance_problem(v) is None
    if spec.min_obj_goal_xy is not None:
        for vs in (vecs, mt1_vecs):
            assert np.linalg.norm(vs[:, :2] - vs[:, 3:5], axis=1).min() >= spec.min_obj_goal_xy

    # reset(seed) starts sample_instance(seed); plain resets continue from it reproducibly.
    _, info = env.reset(seed=9)
    assert info["instance"] == sample_instance(task, 9)
    nxt = [env.reset()[1]["instance"] for _ in range(2)]
    env.reset(seed=9)
    assert [env.reset()[1]["instance"] for _ in range(2)] == nxt
    assert nxt[0] != nxt[1]

    d = json.loads(json.dumps(a.to_dict()))
    c = MetaWorldInstance.from_dict(d)
    assert c == a and c.seed == 42 and np.array_equal(c.rand_vec, a.rand_vec)
    with pytest.raises(ValueError, match="shape"):
        MetaWorldInstance(task, np.zeros(spec.rand_dim + 1))
    with pytest.raises(ValueError, match="outside"):
        MetaWorldInstance(task, np.array(spec.reset_high) + 1.0)
    with pytest.raises(ValueError, match="non-negative"):
        sample_instance(task, -1)
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"bogus": 1})
    with pytest.raises(ValueError, match="task"):
        env.reset(options={"instance": sample_instance(TASKS[TASKS.index(task) - 1], 0)})


def test_instance_validity_rule():
    """An instance Meta-World's reset would redraw for ever is refused."""
    with pytest.raises(ValueError, match="closer"):
        MetaWorldInstance("mw_push", [0.0, 0.7, 0.02, 0.05, 0.8, 0.015])
    MetaWorldInstance("mw_push", [0.0, 0.6, 0.02, 0.0, 0.8, 0.015])


@pytest.mark.parametrize("task", TASKS)
def test_bad_actions(task):
    env = MetaWorldEnv(task)
    env.reset(seed=0)
    for bad, match in (
        (np.zeros(3), r"shape \(4,\), got \(3,\)"),
        (np.zeros((4, 1)), "shape"),
        ([0.0, np.nan, 0.0, 0.0], "non-finite.*nan"),
        ([0.0, 0.0, np.inf, 0.0], "non-finite.*inf"),
    ):
        with pytest.raises(ValueError, match=match):
            env.advance(bad)
    assert env.steps == 0
    # Out-of-range actions are clipped to [-1, 1].
    snap = env.snapshot()
    s1, _, _ = env.advance([5.0, -5.0, 2.0, 3.0])
    env.restore(snap)
    s2, _, _ = env.advance(np.array([1.0, -1.0, 1.0, 1.0], dtype=np.float32))
    np.testing.assert_array_equal(s1, s2)


@pytest.mark.parametrize("task", TASKS)
def test_spaces_and_state_rule(task, produced_states):
    """The observation space holds every state the tests produced; the specs' state rule
    agrees with the env's success on them (exactly, but for reach's approximation)."""
    env = MetaWorldEnv(task)
    states = produced_states[task]
    if not states:
        pytest.skip("run with the tests above")
    space = env.observation_space
    assert space.shape == (STATE_DIM,) and space.dtype == np.float64
    for s in states:
        assert s.dtype == np.float64 and space.contains(s), s
    # Fresh states with their exact success, for the state rule.
    rule = state_success(task)
    expert = make_expert(task)
    agree, total = 0, 0
    for seed in range(3):
        s, _ = env.reset(seed=500 + seed)
        for _ in range(env.max_steps):
            s, solved, _ = env.advance(expert(s))
            agree += rule(s) == solved
            total += 1
    if get_spec(task).state_success_exact:
        assert agree == total
    else:
        assert agree >= 0.95 * total


def test_quaternion_matches_scipy():
    """The scalar from_matrix is scipy's, bit for bit, over random and degenerate rotations."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    quats = [rng.normal(size=4) for _ in range(3000)]
    quats += [np.array(q, dtype=float) for q in ([1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0])]
    quats += [np.array([0, 0, 0, 1.0]), np.array([1, 1e-9, 0, 0])]
    for q in quats:
        mat = np.empty(9)
        mujoco.mju_quat2Mat(mat, q / np.linalg.norm(q))
        ref = Rotation.from_matrix(mat.reshape(3, 3)).as_quat().tolist()
        assert quat_from_matrix(mat.tolist()) == ref
    # Matrices far from orthogonal are first projected with an SVD, as scipy does: the same.
    for _ in range(200):
        skew = (np.eye(3) + rng.normal(0.0, 0.05, (3, 3))).ravel()
        mat = np.empty(9)
        mujoco.mju_quat2Mat(mat, rng.normal(size=4) / 2.0)
        skew = (skew.reshape(3, 3) @ mat.reshape(3, 3)).ravel().tolist()
        if np.linalg.det(np.reshape(skew, (3, 3))) <= 0:
            continue
        ref = Rotation.from_matrix(np.reshape(skew, (3, 3))).as_quat().tolist()
        assert quat_from_matrix(skew) == ref


@pytest.mark.parametrize("task", TASKS)
def test_expert_copies_and_clips(task):
    env = MetaWorldEnv(task)
    expert = make_expert(task)
    s, _ = env.reset(seed=3)
    for _ in range(30):
        before = s.copy()
        a = expert(s)
        np.testing.assert_array_equal(s, before)
        assert a.dtype == np.float64 and a.shape == (4,) and np.all(np.abs(a) <= 1.0)
        s, _, _ = env.advance(a)


@pytest.mark.parametrize("task", ["mw_push", "mw_pick_place"])
def test_reopen_recovery(task):
    """The closed-fingers-above-the-puck recovery never fires from reset, and fires there."""
    env = MetaWorldEnv(task)
    robust, plain = make_expert(task), make_expert(task, recover=False)
    for seed in range(3):
        s, _ = env.reset(seed=seed)
        for _ in range(env.max_steps):
            a = robust(s)
            np.testing.assert_array_equal(a, plain(s))
            s, solved, _ = env.advance(a)
            if solved:
                break
    s = env.reset(seed=0)[0]
    s[0:4] = (s[4] + 0.005, s[5], s[6] + 0.06, 0.3)  # above the puck, fingers closed
    assert robust(s)[3] == -1.0 and robust(s)[2] == 0.0 and plain(s)[3] > 0.0


def test_door_closed_quaternion():
    """The door expert's closed-door pose is the reset pose of every instance."""
    env = MetaWorldEnv("mw_door_open")
    for seed in range(3):
        s, _ = env.reset(seed=seed)
        np.testing.assert_allclose(s[7:11], DOOR_CLOSED_QUAT, atol=1e-6)


def test_render():
    env = MetaWorldEnv("mw_reach", render_mode="rgb_array", width=64, height=48)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8 and frame.std() > 0
    env.close()
    with pytest.raises(RuntimeError, match="render_mode"):
        MetaWorldEnv("mw_reach").render()


def _imports(path: Path) -> list[str]:
    names: list[str] = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            names.append(node.module or "")
    return names


def test_package_imports_only_allowed_modules():
    """The family sits at the bottom: its env modules import nothing else of aril but the
    helpers every family shares (``aril.tasks.snapshot``, ``aril.tasks.reset``,
    ``aril.tasks.step_timer``, which import no aril module themselves), and the task modules
    (``task.py``, ``tasks.py``) only the registry's ``Task``, the standard sizes and the
    settings they are built from; never envs, networks, loops or the runner."""
    allowed = {"numpy", "mujoco", "gymnasium", "metaworld", "aril"}
    above = ("aril.tasks.registry", "aril.tasks.sizes", "aril.settings")
    shared = ("aril.tasks.snapshot", "aril.tasks.reset", "aril.tasks.step_timer")
    tasks = Path(__file__).parents[1] / "src" / "aril" / "tasks"
    for helper in shared:
        names = _imports(tasks / f"{helper.rsplit('.', 1)[1]}.py")
        assert not [n for n in names if n.split(".")[0] == "aril"], helper
    pkg = tasks / "metaworld"
    for path in sorted(pkg.glob("*.py")):
        for name in _imports(path):
            top = name.split(".")[0]
            assert top in allowed or top in sys.stdlib_module_names, (path.name, name)
            if top == "aril" and not name.startswith("aril.tasks.metaworld") and name not in shared:
                assert path.name in ("task.py", "tasks.py") and name in above, (path.name, name)
