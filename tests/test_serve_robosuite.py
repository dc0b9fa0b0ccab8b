"""``aril serve`` on robosuite's Panda (issue 32): a person drives the 7-d OSC_POSE action
from the same keys as on Fetch (translation on the keys, the rotation held at zero, the
gripper on Space and G), in a real browser (Debian's Chromium through Playwright, with
``tests/test_serve.py``'s server and browser helpers)."""

from __future__ import annotations

import numpy as np
import pytest

from aril.data.demos import DemoDataset, collect
from aril.experiments.presets import SMOKE
from aril.gate.fitting import fit
from aril.learn.config import TrainConfig
from aril.serve.teleop import task_controls
from aril.tasks import get_task
from test_serve import (  # the same server, browser and page helpers
    CERTAIN_ALARM,
    _open,
    _wait,
    browser,  # noqa: F401  (a fixture)
    servers,  # noqa: F401  (a fixture)
)
from test_serve_metaworld import check_key_runs

TASK = "rs_lift"
RAMP = get_task(TASK).state_layout.index("gripper_ramp")
EEF = list(get_task(TASK).gripper_xyz)

# Lift's camera faces the robot from the far side of the table (+x): away from the camera is
# -x, screen right +y. Each press must record the 7-d action below (0.3 of a unit: 15 mm of
# the OSC's target a step; the rotation 0) and move the hand along (axis, sign).
MOVE = 0.3
PRESSES = [
    ("g", [0.0] * 6 + [1.0], None),
    *[("ArrowUp", [-MOVE, 0, 0, 0, 0, 0, 1.0], (0, -1))] * 4,
    *[("ArrowRight", [0, MOVE, 0, 0, 0, 0, 1.0], (1, 1))] * 4,
    *[("r", [0, 0, MOVE, 0, 0, 0, 1.0], (2, 1))] * 4,
    ("Space", [0.0] * 6 + [-1.0], None),
    *[("ArrowLeft", [0, -MOVE, 0, 0, 0, 0, -1.0], (1, -1))] * 6,
]


@pytest.fixture(scope="module")
def tiny_rs(tmp_path_factory):
    d = tmp_path_factory.mktemp("tiny_rs")
    ds = collect(TASK, 3, seed=0)
    ds.save(d / "demos.npz")
    fit(ds, TrainConfig.for_task(TASK, **SMOKE.train_overrides)).save(d / "model")
    return d


def test_the_lift_keys_name_its_camera_axes_and_drive_seven_numbers():
    c = task_controls(TASK)
    assert c.action_dim == 7 and c.open == -1.0
    assert c.keymap["ArrowUp"].label == "away from the camera (-x)"
    assert c.keymap["ArrowRight"].label == "right (+y)"
    a = c.action({"ArrowUp", "r"}, False, 1.0)
    np.testing.assert_array_equal(a, [-MOVE, 0, MOVE, 0, 0, 0, 1.0])


def test_robosuite_keys_in_a_real_browser_move_the_hand_and_the_gripper(
    tmp_path,
    tiny_rs,
    browser,  # noqa: F811
    servers,  # noqa: F811
):
    session = tmp_path / "session"
    srv = servers(
        session,
        tmp_path / "serve.log",
        "--model",
        str(tiny_rs / "model"),
        "--demos",
        str(tiny_rs / "demos.npz"),
        *CERTAIN_ALARM,
        "--mu",
        "100",
        task=TASK,
    )
    page = _open(browser, srv.url)
    hello = page.evaluate("window.aril.hello")
    assert hello["task"] == TASK and hello["max_steps"] == get_task(TASK).max_steps
    _wait(page, "window.aril.frames >= 1")
    _wait(page, "window.aril.status.mode === 'alarm' && window.aril.alarm !== null")
    page.keyboard.press("t")
    _wait(page, "window.aril.status.mode === 'human'")
    for i, (press, _, _) in enumerate(PRESSES):
        page.keyboard.press(press)  # a tap: exactly one step
        _wait(page, f"window.aril.status.human_steps >= {i + 1}")
    page.keyboard.press("Enter")
    _wait(page, "window.aril.saved.length === 1")
    page.close()

    demo = DemoDataset.load(session / "demos.npz").trajectories[-1]
    assert demo.source == "human" and demo.instance.task == TASK
    np.testing.assert_allclose(demo.actions, [a for _, a, _ in PRESSES])
    # Over each run of one movement key the hand moves at least 10 mm the way it says (4
    # steps of 15 mm of the OSC's target; the hand trails it).
    check_key_runs(demo, PRESSES, EEF, 0.01)
    # G ramped the gripper toward closed (+1), Space back toward open.
    space = [p for p, _, _ in PRESSES].index("Space")
    assert demo.next_states[space - 1, RAMP] > demo.states[0, RAMP] + 0.5
    assert demo.next_states[-1, RAMP] < demo.next_states[space - 1, RAMP] - 0.5
    assert "Traceback" not in srv.text()
