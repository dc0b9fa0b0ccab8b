"""``aril serve`` on the Meta-World family: the camera, the keys and the whole session.

Nothing in :mod:`aril.serve` knows a family: the camera reads the env's render surface
(``model``, ``data``, ``prepare_render()``) and the task's free camera; the keys take their
directions from that camera (screen up and right as the nearest world axes), their step from
``Task.move_scale`` and the gripper commands from ``Task.gripper_open``. These tests pin the
Fetch keys as they were, check the directions against MuJoCo's own camera frame, and drive a
Meta-World session unattended (``--expert scripted``) and from a real browser's keys
(Debian's Chromium through Playwright, as ``tests/test_serve.py`` does, whose server and
browser helpers they share).
"""

from __future__ import annotations

import copy
import io
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest
from PIL import Image

from aril.data.demos import DemoDataset, collect
from aril.envs import make_env, sample_instance
from aril.experiments.presets import SMOKE
from aril.gate.fitting import fit
from aril.learn.bundle import ModelBundle
from aril.learn.config import TrainConfig
from aril.serve.camera import CAMERA, Camera, screen_axes
from aril.serve.teleop import (
    FETCH_CONTROLS,
    FINE_SPEED,
    KEYMAP,
    MOVE_SPEED,
    KeyBinding,
    KeyTeleop,
    key_action,
    make_keymap,
    task_controls,
)
from aril.tasks import get_task
from aril.tasks.metaworld.tasks import TASKS as METAWORLD_TASKS
from test_serve import (  # the same server, browser and page helpers
    CERTAIN_ALARM,
    CERTAIN_DAE_ALARM,
    _open,
    _wait,
    browser,  # noqa: F401  (a fixture)
    servers,  # noqa: F401  (a fixture)
)

# --- the keys -----------------------------------------------------------------------------------

FETCH_KEYMAP = {
    "ArrowUp": KeyBinding("away from the camera (-x)", move=(-1.0, 0.0, 0.0)),
    "w": KeyBinding("away from the camera (-x)", move=(-1.0, 0.0, 0.0)),
    "ArrowDown": KeyBinding("towards the camera (+x)", move=(1.0, 0.0, 0.0)),
    "s": KeyBinding("towards the camera (+x)", move=(1.0, 0.0, 0.0)),
    "ArrowLeft": KeyBinding("left (-y)", move=(0.0, -1.0, 0.0)),
    "a": KeyBinding("left (-y)", move=(0.0, -1.0, 0.0)),
    "ArrowRight": KeyBinding("right (+y)", move=(0.0, 1.0, 0.0)),
    "d": KeyBinding("right (+y)", move=(0.0, 1.0, 0.0)),
    "r": KeyBinding("up (+z)", move=(0.0, 0.0, 1.0)),
    "f": KeyBinding("down (-z)", move=(0.0, 0.0, -1.0)),
    " ": KeyBinding("open the gripper", gripper=1.0),
    "g": KeyBinding("close the gripper", gripper=-1.0),
    "Shift": KeyBinding("hold for fine moves", fine=True),
}
"""The Fetch keys as ``aril serve`` had them before its keys were derived from the camera."""

# Meta-World, from its camera on the far side of the table (+y), facing the robot: away from
# the camera is -y, screen right is -x; Space sends -1 (open), G +1 (Meta-World's grab effort).
MW_MOVES = {
    "ArrowUp": ("away from the camera (-y)", (0.0, -1.0, 0.0)),
    "ArrowDown": ("towards the camera (+y)", (0.0, 1.0, 0.0)),
    "ArrowLeft": ("left (+x)", (1.0, 0.0, 0.0)),
    "ArrowRight": ("right (-x)", (-1.0, 0.0, 0.0)),
    "r": ("up (+z)", (0.0, 0.0, 1.0)),
    "f": ("down (-z)", (0.0, 0.0, -1.0)),
}


@pytest.mark.parametrize("task", ["pick_and_place", "stack2"])
def test_the_fetch_keys_are_the_ones_they_always_were(task):
    controls = task_controls(task)
    assert get_task(task).camera is None  # the default camera, serve's CAMERA
    for keymap in (KEYMAP, controls.keymap):
        assert list(keymap.items()) == list(FETCH_KEYMAP.items())  # the page lists them in order
    assert controls == FETCH_CONTROLS
    assert (controls.move_speed, controls.fine_speed) == (MOVE_SPEED, FINE_SPEED) == (0.3, 0.1)
    assert (controls.open, controls.close) == (1.0, -1.0)
    np.testing.assert_array_equal(
        key_action({"ArrowUp", "d"}, False, -1.0, controls), [-0.3, 0.3, 0.0, -1.0]
    )
    np.testing.assert_array_equal(key_action({"s"}, True, 1.0), [0.1, 0.0, 0.0, 1.0])
    assert controls.is_open(1.0) and not controls.is_open(-1.0)


@pytest.mark.parametrize("task", [t.name for t in METAWORLD_TASKS])
def test_metaworld_keys_follow_its_camera_its_scale_and_its_gripper(task):
    controls = task_controls(task)
    for key, (label, move) in MW_MOVES.items():
        assert controls.keymap[key] == KeyBinding(label, move=move), key
    assert controls.keymap[" "].gripper == -1.0 and controls.keymap["g"].gripper == 1.0
    # 1.5 cm a step is 1.5 units at 1 cm a unit: clipped to the action bound, 1 cm a step.
    assert (controls.move_speed, controls.fine_speed) == (1.0, 0.5)
    assert controls.is_open(-1.0) and not controls.is_open(1.0)


def test_the_metaworld_task_states_its_envs_scale_and_gripper_sign():
    """``move_scale`` is Meta-World's ``action_scale``; ``gripper_open`` opens the fingers."""
    task = "mw_push"
    spec = get_task(task)
    openings = {}
    for g in (spec.gripper_open, -spec.gripper_open):
        env = make_env(task)
        s, _ = env.reset(options={"instance": sample_instance(task, 0)})
        assert env.mw.action_scale == spec.move_scale
        env.advance(np.array([0.0, 0.0, 0.0, -g]))  # the other way first: then this command
        for _ in range(15):
            s, _, _ = env.advance(np.array([0.0, 0.0, 0.0, g]))
        openings[g] = s[3]  # the gripper opening, 0 (closed) to 1 (open)
        env.close()
    assert openings[spec.gripper_open] > 0.9 > 0.5 > openings[-spec.gripper_open], openings


@pytest.mark.parametrize(
    ("azimuth", "up", "right"),
    [
        (0.0, (1, 0, 0), (0, -1, 0)),
        (90.0, (0, 1, 0), (1, 0, 0)),
        (180.0, (-1, 0, 0), (0, 1, 0)),
        (-90.0, (0, -1, 0), (-1, 0, 0)),
        (155.0, (-1, 0, 0), (0, 1, 0)),  # the Fetch camera
        (-115.0, (0, -1, 0), (-1, 0, 0)),  # the Meta-World camera
        (45.0, (1, 0, 0), (0, -1, 0)),  # a tie: x, and right is still the other axis
        (-135.0, (-1, 0, 0), (0, 1, 0)),  # another tie
        (-140.0, (-1, 0, 0), (0, 1, 0)),
        (-130.0, (0, -1, 0), (-1, 0, 0)),
    ],
)
def test_screen_axes_are_the_nearest_world_axes(azimuth, up, right):
    got = screen_axes({"azimuth": azimuth})
    assert got == (tuple(map(float, up)), tuple(map(float, right)))
    keys = make_keymap({"azimuth": azimuth})
    assert keys["ArrowUp"].move == got[0] and keys["ArrowRight"].move == got[1]
    assert keys["ArrowDown"].move == tuple(-c for c in got[0])


def _gl_camera(task: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """MuJoCo's own frame of the task's free camera: position, forward, up and right (the
    right of what it renders: forward x up), from ``mjv_updateScene``."""
    env = make_env(task)
    env.reset(seed=0)
    pose = get_task(task).camera or CAMERA
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.distance, cam.azimuth, cam.elevation = pose["distance"], pose["azimuth"], pose["elevation"]
    cam.lookat[:] = pose["lookat"]
    scn = mujoco.MjvScene(env.model, maxgeom=2000)
    mujoco.mjv_updateScene(
        env.model, env.data, mujoco.MjvOption(), None, cam, mujoco.mjtCatBit.mjCAT_ALL, scn
    )
    g = scn.camera[0]
    pos, fwd, up = np.array(g.pos), np.array(g.forward), np.array(g.up)
    env.close()
    return pos, fwd, up, np.cross(fwd, up)


@pytest.mark.parametrize("task", ["pick_and_place", "mw_push"])
def test_each_key_moves_the_way_the_camera_shows_it(task):
    """Against MuJoCo's camera, not the formula: the screen keys are the horizontal axes
    nearest the camera's forward and right, and a step of each moves the gripper's point on
    the picture up, down, left or right."""
    pos, fwd, up, right = _gl_camera(task)
    keymap = task_controls(task).keymap
    axes = [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (-1.0, 0.0, 0.0), (0.0, -1.0, 0.0)]

    def nearest(v: np.ndarray) -> tuple[float, ...]:
        return max(axes, key=lambda a: float(np.dot(a, v * [1, 1, 0])))

    assert keymap["ArrowUp"].move == nearest(fwd)
    assert keymap["ArrowRight"].move == nearest(right)
    env = make_env(task)
    env.reset(seed=0)
    grip = env.flat_state()[list(get_task(task).gripper_xyz)]
    env.close()

    def screen(p: np.ndarray) -> np.ndarray:
        r = p - pos
        return np.array([r @ right, r @ up]) / (r @ fwd)

    for key, (i, sign) in {
        "ArrowUp": (1, 1),
        "ArrowDown": (1, -1),
        "ArrowRight": (0, 1),
        "ArrowLeft": (0, -1),
        "r": (1, 1),
        "f": (1, -1),
    }.items():
        d = screen(grip + 0.05 * np.array(keymap[key].move)) - screen(grip)
        assert sign * d[i] > 0, (key, d)


# --- the camera ---------------------------------------------------------------------------------


@pytest.mark.parametrize("task", ["pick_and_place", *(t.name for t in METAWORLD_TASKS)])
def test_after_prepare_render_a_marker_shows_the_goal(task):
    """The render surface: ``prepare_render()`` puts the goal marker where the goal is (a
    Fetch env does it in gymnasium-robotics' pre-render hook; Meta-World's reset already
    has)."""
    env = make_env(task)
    env.reset(options={"instance": sample_instance(task, 5)})
    goal = env.flat_state()[get_task(task).goal_slice]
    assert isinstance(env.model, mujoco.MjModel) and isinstance(env.data, mujoco.MjData)
    env.prepare_render()
    mujoco.mj_forward(env.model, env.data)
    assert np.linalg.norm(env.data.site_xpos - goal, axis=1).min() < 1e-9
    env.close()


def _direct_render(env, pose, size) -> np.ndarray:
    """The env's scene as it is now, rendered straight from a copy of its model and state."""
    m = copy.deepcopy(env.model)
    m.vis.quality.offsamples = 0
    m.vis.global_.offwidth, m.vis.global_.offheight = size
    d = mujoco.MjData(m)
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    state = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(env.model, env.data, state, spec)
    mujoco.mj_setState(m, d, state, spec)
    mujoco.mj_forward(m, d)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.distance, cam.azimuth, cam.elevation = pose["distance"], pose["azimuth"], pose["elevation"]
    cam.lookat[:] = pose["lookat"]
    r = mujoco.Renderer(m, height=size[1], width=size[0])
    try:
        r.update_scene(d, camera=cam)
        # The camera renders without shadows and reflections (they cost it 8x the time).
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        return r.render().astype(float)
    finally:
        r.close()


def _differs(a: np.ndarray, b: np.ndarray) -> float:
    """The fraction of pixels that differ by more than JPEG's artefacts."""
    return float((np.abs(a - b).max(axis=2) > 60).mean())


@pytest.mark.parametrize(
    ("task", "seeds"),
    # The drawer (moved in the model by each reset, 13 cm apart) and a Fetch goal marker
    # (placed by prepare_render).
    [("mw_drawer_open", (0, 34)), ("pick_and_place", (0, 7))],
)
def test_the_camera_shows_each_instance_from_the_tasks_camera(task, seeds):
    env = make_env(task)
    pose = get_task(task).camera or CAMERA
    frames: list[bytes] = []
    env.reset(options={"instance": sample_instance(task, seeds[0])})
    camera = Camera(env, frames.append, pose=get_task(task).camera)
    assert camera.pose == dict(pose)
    camera.new_episode()
    camera.start()
    try:
        first = _direct_render(env, pose, (camera.width, camera.height))
        env.reset(options={"instance": sample_instance(task, seeds[1])})
        n = len(frames)
        camera.new_episode()
        camera.offer()
        deadline = time.monotonic() + 10
        while len(frames) == n:
            assert time.monotonic() < deadline, "no frame of the new instance"
            time.sleep(0.01)
    finally:
        camera.stop()
    got = np.asarray(Image.open(io.BytesIO(frames[-1])), dtype=float)
    want = _direct_render(env, pose, (camera.width, camera.height))
    env.close()
    assert _differs(want, first) > 0.002  # the two instances look different ...
    assert _differs(got, want) < 0.5 * _differs(want, first)  # ... and the camera shows this one
    assert _differs(got, want) < 0.002


# --- a whole session ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_mw(tmp_path_factory) -> Path:
    """``demos.npz`` (4 expert demonstrations) and ``model/`` of ``mw_reach`` and ``mw_push``,
    in a directory each."""
    root = tmp_path_factory.mktemp("tiny_mw")
    for task in ("mw_reach", "mw_push"):
        d = root / task
        d.mkdir()
        ds = collect(task, 4, seed=0)
        ds.save(d / "demos.npz")
        fit(ds, TrainConfig.for_task(task, **SMOKE.train_overrides)).save(d / "model")
    return root


@pytest.mark.slow  # ~40 s; the browser test below runs a live Meta-World session too
def test_metaworld_scripted_expert_answers_alarms_unattended_and_retrains(
    tmp_path,
    tiny_mw,
    browser,  # noqa: F811
    servers,  # noqa: F811
):
    tiny = tiny_mw / "mw_reach"
    session = tmp_path / "session"
    srv = servers(
        session,
        tmp_path / "serve.log",
        "--model",
        str(tiny / "model"),
        "--demos",
        str(tiny / "demos.npz"),
        "--expert",
        "scripted",
        *CERTAIN_DAE_ALARM,
        "--mu",
        "1",  # the first retrain starts cold (~6 s of warm-up): start it at once
        "--pause",
        "0.2",
        task="mw_reach",
    )
    assert "task mw_reach" in srv.text()
    page = _open(browser, srv.url)
    hello = page.evaluate("window.aril.hello")
    assert hello["task"] == "mw_reach" and hello["max_steps"] == get_task("mw_reach").max_steps
    assert hello["view"] == {"up": [0.0, -1.0, 0.0], "right": [-1.0, 0.0, 0.0]}
    assert hello["layout"] == {"grip": [0, 1, 2], "cubes": [[4, 5, 6]], "goal": [36, 37, 38]}
    # Every episode alarms at step 0; the expert takes over and demonstrates; after each one
    # the networks retrain in the background, and the new model goes live. Model v3 is the
    # one trained after the second demonstration (with mu=1, v2 can go live after the first
    # when the retrain is quick).
    _wait(page, "window.aril.model !== null && window.aril.model.version >= 3")
    srv.wait_log(r"model v3 is live")
    assert "scripted expert took over (alarm" in srv.text()
    ds = DemoDataset.load(session / "demos.npz")
    experts = [t for t in ds.trajectories if t.source == "active"]
    assert len(experts) >= 2
    for t in experts:
        assert t.success and t.takeover_step == 0 and t.instance.task == "mw_reach"
        assert t.info["teleop"] == "scripted expert" and t.info["trigger"] == "alarm"
        assert t.states.shape[1] == get_task("mw_reach").state_dim
    assert ModelBundle.load(session / "model").info["serve"]["version"] >= 2
    # The robot moves on every step here, so every frame is a new picture: the page got
    # them (the frame rate is a speed target: `aril bench`'s camera_frame_ms), and the
    # control loop ticked while the model trained.
    assert page.evaluate("window.aril.frames") >= 2
    status = page.evaluate("window.aril.status")
    assert status["camera_fps"] is not None and status["retrain_ticks"] > 0
    assert "Traceback" not in srv.text()
    page.close()


# The keys the browser presses on a Meta-World page, the action each must record, and the
# world axis and sign the hand must move along over its run of steps (None: a gripper key).
MW_PRESSES = [
    ("g", [0.0, 0.0, 0.0, 1.0], None),
    *[("ArrowUp", [0.0, -1.0, 0.0, 1.0], (1, -1))] * 4,
    *[("ArrowRight", [-1.0, 0.0, 0.0, 1.0], (0, -1))] * 4,
    *[("r", [0.0, 0.0, 1.0, 1.0], (2, 1))] * 4,
    ("Space", [0.0, 0.0, 0.0, -1.0], None),
    *[("ArrowLeft", [1.0, 0.0, 0.0, -1.0], (0, 1))] * 8,
]


def check_key_runs(demo, presses, hand: list[int], min_move: float) -> None:
    """Over each run of one movement key in ``presses`` (key, action, (axis, sign) or None),
    the hand (state entries ``hand``) moves more than ``min_move`` the way the key says."""
    i = 0
    while i < len(presses):
        press, _, axis = presses[i]
        j = i
        while j + 1 < len(presses) and presses[j + 1][0] == press:
            j += 1
        if axis is not None:
            k, sign = axis
            moved = demo.next_states[j, hand[k]] - demo.states[i, hand[k]]
            assert sign * moved > min_move, (press, moved)
        i = j + 1


def test_metaworld_keys_in_a_real_browser_move_the_hand_and_the_gripper(
    tmp_path,
    tiny_mw,
    browser,  # noqa: F811
    servers,  # noqa: F811
):
    tiny = tiny_mw / "mw_push"
    session = tmp_path / "session"
    srv = servers(
        session,
        tmp_path / "serve.log",
        "--model",
        str(tiny / "model"),
        "--demos",
        str(tiny / "demos.npz"),
        *CERTAIN_ALARM,
        "--mu",
        "100",
        task="mw_push",
    )
    page = _open(browser, srv.url)
    # The page lists the Meta-World keys with their own axes.
    keys = {k["key"]: k["label"] for k in page.evaluate("window.aril.hello.keys")}
    for key, (label, _) in MW_MOVES.items():
        assert keys[key] == label
    text = page.inner_text("#keys")
    assert all(label in text for label, _ in MW_MOVES.values())
    assert "(+y)" not in keys["ArrowRight"] + keys["ArrowUp"]  # none of Fetch's axes
    _wait(page, "window.aril.frames >= 1")
    _wait(page, "window.aril.status.mode === 'alarm' && window.aril.alarm !== null")
    assert len(page.evaluate("window.aril.alarm.rollout.states")) == 6
    assert "imagined" in page.inner_text("#rollout-info")

    page.keyboard.press("t")
    _wait(page, "window.aril.status.mode === 'human'")
    for i, (press, _, _) in enumerate(MW_PRESSES):
        page.keyboard.press(press)  # a tap: exactly one step
        _wait(page, f"window.aril.status.human_steps >= {i + 1}")
        if press == "g":
            _wait(page, "window.aril.status.gripper === 'closed'")
        if press == "Space":
            _wait(page, "window.aril.status.gripper === 'open'")
    page.keyboard.press("Enter")
    _wait(page, "window.aril.saved.length === 1")
    page.close()

    demo = DemoDataset.load(session / "demos.npz").trajectories[-1]
    assert demo.source == "human" and demo.instance.task == "mw_push"
    np.testing.assert_array_equal(demo.actions, [a for _, a, _ in MW_PRESSES])
    # Over each run of one movement key, the hand moves at least 5 mm the way the key says
    # (it trails its mocap target, so a run is judged whole).
    check_key_runs(demo, MW_PRESSES, [0, 1, 2], 0.005)
    # G closed the fingers (the opening, state[3], fell), Space opened them again.
    space = [p for p, _, _ in MW_PRESSES].index("Space")
    assert demo.next_states[space - 1, 3] < demo.states[0, 3] - 0.2
    assert demo.next_states[-1, 3] > demo.next_states[space, 3] + 0.1
    assert "Traceback" not in srv.text()


def test_a_key_teleop_made_for_a_metaworld_task_takes_its_commands():
    t = KeyTeleop(task_controls("mw_push"))
    t.begin(gripper=0.6)  # the policy was closing on the puck: the keys keep it closed
    assert t.gripper == 1.0
    t.key("page", "w", True)
    t.key("page", "w", False)
    np.testing.assert_array_equal(t.action(None), [0.0, -1.0, 0.0, 1.0])
    t.key("page", " ", True)
    np.testing.assert_array_equal(t.action(None), [0.0, 0.0, 0.0, -1.0])
    assert t.gripper == -1.0
