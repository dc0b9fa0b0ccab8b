"""``aril serve`` end to end, in a real browser: headless Chromium driven by Playwright.

The end-to-end tests start the server as a subprocess (``python -m aril.serve``, on a free
port of 127.0.0.1) on a session made from a tiny real model (4 expert demonstrations,
smoke-size training); the websocket protocol's limits are checked on the same app served
by uvicorn in the test process (:func:`app_server`). Chromium is Debian's
``/usr/bin/chromium``; nothing is downloaded. A machine without it fails these tests
(``.ci/run`` installs it), it never skips them.

The gate has k = 0.01: the threshold is 1% of the mean score of the training states, so the
very first state of every episode alarms (a DAE's error on a real state is never that far
below its training mean). That makes the takeover certain and immediate, without making the
test depend on how good the tiny policy is. The human test gives it by parts (``--multiple``
on the task's default estimator, ``dae_rollout`` with 5 steps), the scripted one whole
(``--gate dae:/multiple:k=0.01``, the current state's DAE error).
"""

from __future__ import annotations

import base64
import http.client
import io
import json
import logging
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
import pytest

from aril.cli import build_parser
from aril.cli.serve import serve_gate
from aril.data.demos import DemoDataset, Trajectory, collect
from aril.experiments.presets import SMOKE
from aril.gate.fitting import fit
from aril.learn.bundle import ModelBundle
from aril.learn.config import TrainConfig
from aril.serve.app import MAX_MESSAGE_BYTES, MAX_QUEUED_EVENTS, Hub, create_app
from aril.serve.browser import CHROMIUM, launch
from aril.serve.server import bind, prepare
from aril.serve.session import Session, training_set
from aril.serve.store import SessionDir
from aril.serve.teleop import (
    FINE_SPEED,
    KEYMAP,
    MOVE_SPEED,
    REPEAT_DELAY_S,
    KeyTeleop,
    TeleopError,
    key_action,
    make_teleop,
)
from aril.settings import Gate

CERTAIN_ALARM = ["--multiple", "0.01"]
CERTAIN_DAE_ALARM = ["--gate", "dae:/multiple:k=0.01"]
TIMEOUT_MS = 30_000


@pytest.fixture(scope="module")
def browser():
    if not CHROMIUM.is_file():  # a failure, never a skip: make install installs it
        pytest.fail(
            "aril: the browser tests need Debian's chromium: run  sudo sh -c "
            "'apt-get update && apt-get install -y --no-install-recommends chromium'"
        )
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = launch(p)
        yield b
        b.close()


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    """A directory with ``demos.npz`` (4 expert demonstrations) and ``model/`` trained on them."""
    d = tmp_path_factory.mktemp("tiny")
    ds = collect("pick_and_place", 4, seed=0)
    ds.save(d / "demos.npz")
    fit(ds, TrainConfig.for_task("pick_and_place", **SMOKE.train_overrides)).save(d / "model")
    return d


class Server:
    """``python -m aril.serve`` in a subprocess, its stderr in a log file."""

    def __init__(
        self,
        session: Path,
        log: Path,
        *args: str,
        env: dict | None = None,
        task: str = "pick_and_place",
    ) -> None:
        self.log = log
        cmd = [sys.executable, "-m", "aril.serve", "--task", task]
        cmd += ["--session", str(session), "--port", "0", *args]
        with open(log, "ab") as err:
            self.proc = subprocess.Popen(
                cmd, stdin=subprocess.DEVNULL, stdout=err, stderr=err, env=env
            )
        self.url = self._wait_for_url()

    def text(self) -> str:
        return self.log.read_text()

    def _wait_for_url(self) -> str:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            m = re.search(r"serving .* on (http://\S+/)", self.text())
            if m:
                return m.group(1)
            if self.proc.poll() is not None:
                pytest.fail(f"aril serve exited with {self.proc.returncode}:\n{self.text()}")
            time.sleep(0.1)
        self.kill()
        pytest.fail(f"aril serve did not start:\n{self.text()}")

    def wait_log(self, pattern: str, timeout: float = 10.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = re.search(pattern, self.text())
            if m:
                return m.group(0)
            time.sleep(0.05)
        pytest.fail(f"no log line matching {pattern!r}:\n{self.text()}")

    def kill(self) -> None:
        """SIGKILL: no chance to clean up, as in a crash."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.kill()


@pytest.fixture
def servers():
    started: list[Server] = []

    def start(*args, **kw) -> Server:
        s = Server(*args, **kw)
        started.append(s)
        return s

    yield start
    for s in started:
        s.stop()


def _open(browser, url: str):
    page = browser.new_page(viewport={"width": 1140, "height": 1000})
    page.set_default_timeout(TIMEOUT_MS)
    page.goto(url)
    page.wait_for_function("window.aril && window.aril.hello !== null")
    return page


def _wait(page, js: str) -> None:
    page.wait_for_function(js)


def _mode(page) -> str:
    return page.evaluate("window.aril.status && window.aril.status.mode")


def _human_steps(page) -> int:
    return page.evaluate("window.aril.status.human_steps")


# The keys the human test presses, in order, and the action each one must record. Shift
# makes the next move a fine one; the gripper keys set the command of every later step.
PRESSES = ["g", "ArrowRight", "ArrowUp", "r", "Shift+ArrowLeft", "s", "Space"]


def _expected_actions() -> np.ndarray:
    out, gripper = [], None
    for press in PRESSES:
        *mods, key = press.split("+")
        b = KEYMAP[" " if key == "Space" else key]  # Playwright's Space is KeyboardEvent.key " "
        if b.gripper is not None:
            gripper = b.gripper
            out.append(key_action(set(), False, gripper))
        else:
            out.append(key_action({key}, "Shift" in mods, gripper))
    return np.array(out)


def test_human_takeover_is_recorded_survives_a_kill_and_bad_input(tmp_path, tiny, browser, servers):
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
    )
    assert srv.url.startswith("http://127.0.0.1:")  # loopback unless --host says otherwise
    page = _open(browser, srv.url)

    # A first frame, the trace, the alarm at step 0 and its imagined rollout (5 steps: 6
    # states). The robot waits at the alarm, so no new frame comes until someone acts.
    _wait(page, "window.aril.frames >= 1")
    first = page.get_attribute("#frame", "src")
    _wait(page, "window.aril.trace.size >= 1")
    _wait(page, "window.aril.status.mode === 'alarm' && window.aril.alarm !== null")
    alarm = page.evaluate("window.aril.alarm")
    assert alarm["step"] == 0 and alarm["u"] > alarm["threshold"]
    assert len(alarm["rollout"]["states"]) == 6
    assert "ALARM" in page.inner_text("#banner")
    assert "imagined" in page.inner_text("#rollout-info")

    n0 = len(DemoDataset.load(session / "demos.npz"))
    page.keyboard.press("t")
    _wait(page, "window.aril.status.mode === 'human'")
    for i, press in enumerate(PRESSES):
        page.keyboard.press(press)  # a tap: exactly one step (teleop.REPEAT_DELAY_S)
        _wait(page, f"window.aril.status.human_steps >= {i + 1}")
    assert _human_steps(page) == len(PRESSES)
    # The live camera: the <img> shows new frames as the gripper moves.
    _wait(page, f"document.getElementById('frame').src !== {json.dumps(first)}")
    assert page.evaluate("window.aril.frames") >= 2
    page.keyboard.press("Enter")
    _wait(page, "window.aril.saved.length === 1")  # sent only once it is on disk

    ds = DemoDataset.load(session / "demos.npz")
    assert len(ds) == n0 + 1
    demo = ds.trajectories[-1]
    np.testing.assert_array_equal(demo.actions, _expected_actions())
    assert (demo.source, demo.takeover_step, demo.success) == ("human", 0, False)
    info = demo.info
    assert info["trigger"] == "alarm" and info["ended"] == "handed_back"
    assert info["uncertainty"] == pytest.approx(alarm["u"])
    assert info["gate"]["spec"] == Gate("dae_rollout", {}, "multiple", {"k": 0.01}).to_dict()
    assert "calib_demos" not in info["gate"]
    assert info["gate"]["estimator"] == "dae_rollout(horizon=5)"
    assert info["gate"]["threshold"]["value"] == pytest.approx(alarm["threshold"])

    # Killed without warning and restarted on the same directory: nothing acknowledged lost.
    on_disk = (session / "demos.npz").read_bytes()
    page.close()
    srv.kill()
    assert (session / "demos.npz").read_bytes() == on_disk
    srv2 = servers(session, tmp_path / "serve2.log", *CERTAIN_ALARM)
    assert "resuming session" in srv2.text()
    page = _open(browser, srv2.url)
    assert page.evaluate("window.aril.hello.demos.total") == n0 + 1
    back = DemoDataset.load(session / "demos.npz")
    np.testing.assert_array_equal(back.trajectories[-1].actions, _expected_actions())
    assert ModelBundle.load(session / "model").info["serve"] == {"version": 1, "demos": n0}
    # The restarted server goes on: bad input there leaves the dataset as it was.
    _check_bad_input(page, srv2, session)
    page.close()


def _check_bad_input(page, srv: Server, session: Path) -> None:
    """Malformed messages, an unknown key and a dropped websocket, in a human segment."""
    import websockets.sync.client

    _wait(page, "window.aril.status.mode === 'alarm'")
    page.keyboard.press("t")
    _wait(page, "window.aril.status.mode === 'human'")
    saved = page.evaluate("window.aril.saved.length")
    on_disk = (session / "demos.npz").read_bytes()

    # From the browser, on a websocket of its own: six messages outside the protocol.
    errors = page.evaluate(
        """async () => {
            const ws = new WebSocket(`ws://${location.host}/ws`);
            const errors = [];
            ws.onmessage = (e) => {
                if (typeof e.data !== "string") return;
                const m = JSON.parse(e.data);
                if (m.type === "error") errors.push(m.message);
            };
            await new Promise((r) => (ws.onopen = r));
            for (const m of ["garbage", "[1, 2]", '{"type": "dance"}',
                             '{"type": "key", "key": "q", "down": true}',
                             '{"type": "key", "key": "ArrowUp"}']) ws.send(m);
            ws.send(new Uint8Array([1, 2, 3]));
            for (let i = 0; i < 50 && errors.length < 6; i++)
                await new Promise((r) => setTimeout(r, 100));
            ws.close();
            return errors;
        }"""
    )
    assert len(errors) == 6, errors
    for pattern in (
        r"ignored a malformed message from 127\.0\.0\.1:\d+: not JSON",
        r"ignored a malformed message from 127\.0\.0\.1:\d+: not a JSON object",
        r"ignored a malformed message from .*: unknown message type 'dance'",
        r"ignored a key from 127\.0\.0\.1:\d+: unknown key 'q'",
        r"ignored a malformed message from .*: a key message needs \"key\"",
        r"ignored a malformed message from .*: a binary message",
    ):
        srv.wait_log(pattern)
    assert _human_steps(page) == 0

    # A client holding a key whose connection is cut (no close frame): its key is let go.
    ws_url = srv.url.replace("http://", "ws://") + "ws"
    with websockets.sync.client.connect(ws_url) as ws:
        ws.send(json.dumps({"type": "key", "key": "ArrowRight", "down": True}))
        ws.send(json.dumps({"type": "key", "key": "ArrowRight", "down": True, "held": True}))
        _wait(page, "window.aril.status.human_steps >= 3")  # held: it keeps stepping
        ws.socket.shutdown(socket.SHUT_RDWR)
        ws.socket.close()
    srv.wait_log(
        r"websocket from 127\.0\.0\.1:\d+ disconnected .*released its keys \['ArrowRight'\]"
    )
    time.sleep(0.3)
    steps = _human_steps(page)
    time.sleep(0.5)
    assert _human_steps(page) == steps  # no key held: no more steps
    # A key held on the page past the repeat delay (the page's clock): it keeps stepping
    # until its keyup, and then stops.
    right = steps
    page.keyboard.down("ArrowLeft")
    _wait(page, f"window.aril.status.human_steps >= {right + 3}")
    page.keyboard.up("ArrowLeft")
    time.sleep(0.3)
    steps = _human_steps(page)
    time.sleep(0.5)
    assert _human_steps(page) == steps
    assert _mode(page) == "human"  # the segment waits for someone to press Done
    assert (session / "demos.npz").read_bytes() == on_disk

    # A page served by another site cannot open the robot's websocket.
    from websockets.exceptions import InvalidStatus

    with pytest.raises(InvalidStatus):
        websockets.sync.client.connect(ws_url, origin="http://elsewhere.example")
    srv.wait_log(r"refused a websocket from 127\.0\.0\.1:\d+: foreign origin")
    assert (session / "demos.npz").read_bytes() == on_disk

    # The session is none the worse: Done records the segment, with the dropped key's steps
    # and then the held key's.
    page.keyboard.press("Enter")
    _wait(page, f"window.aril.saved.length === {saved + 1}")
    demo = DemoDataset.load(session / "demos.npz").trajectories[-1]
    assert len(demo) == steps and demo.source == "human"
    np.testing.assert_array_equal(
        demo.actions[:right, :3], np.tile([0.0, MOVE_SPEED, 0.0], (right, 1))
    )
    left = np.tile([0.0, -MOVE_SPEED, 0.0], (steps - right, 1))
    np.testing.assert_array_equal(demo.actions[right:, :3], left)


def test_scripted_expert_answers_alarms_unattended_and_retrains(tmp_path, tiny, browser, servers):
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
        "2",
        "--pause",
        "0.2",
    )
    # --gate reaches the session: the page and the log name it, and it imagines no rollout.
    assert "gate dae/multiple(k=0.01);" in srv.text()
    page = _open(browser, srv.url)
    assert page.evaluate("window.aril.hello.gate") == "dae/multiple(k=0.01)"
    assert page.evaluate("window.aril.hello.horizon") == 0
    assert "imagines no rollout" in page.inner_text("#rollout-info")
    # Every episode alarms at step 0; the expert takes over through the page's own request
    # path and demonstrates; after 2 of them the networks retrain in the background.
    _wait(page, "window.aril.model !== null && window.aril.model.version >= 2")
    srv.wait_log(r"model v2 is live")
    assert "scripted expert took over (alarm" in srv.text()
    ds = DemoDataset.load(session / "demos.npz")
    experts = [t for t in ds.trajectories if t.source == "active"]
    assert len(experts) >= 2
    for t in experts:
        assert t.success and t.takeover_step == 0
        assert t.info["teleop"] == "scripted expert" and t.info["trigger"] == "alarm"
        assert t.info["gate"]["spec"] == Gate("dae", {}, "multiple", {"k": 0.01}).to_dict()
        assert t.info["gate"]["estimator"] == "dae"
        assert t.info["gate"]["threshold"]["params"]["k"] == 0.01
    assert ModelBundle.load(session / "model").info["serve"]["version"] >= 2
    # The robot moves on every step here, so every frame is a new picture: the page got
    # them (the frame rate is a speed target: `aril bench`'s camera_frame_ms).
    assert page.evaluate("window.aril.frames") >= 2
    status = page.evaluate("window.aril.status")
    assert status["camera_fps"] is not None and status["render_ms"] > 0
    # The control loop kept going through the retrain: it ticked while the model trained.
    assert status["retrain_ticks"] > 0
    page.close()


def _serve_gate(*flags: str) -> Gate:
    args = build_parser().parse_args(["serve", "--task", "pick_and_place", *flags])
    return serve_gate(args)


def test_serve_gate_flags_whole_by_parts_and_the_task_default():
    rollout = {"horizon": 5}
    assert _serve_gate() == Gate("dae_rollout", rollout, "multiple", {"k": 6.0})
    assert _serve_gate("--task", "stack2") == Gate("dae_rollout", rollout, "multiple", {"k": 1.1})
    assert _serve_gate("--gate", "dae_rollout:horizon=5/multiple:k=6") == Gate(
        "dae_rollout", rollout, "multiple", {"k": 6}
    )
    assert _serve_gate("--gate", "dae/multiple:k=0.01") == Gate("dae", {}, "multiple", {"k": 0.01})
    # By parts: without --estimator, the flags apply to the default gate's estimator.
    assert _serve_gate("--multiple", "3") == Gate("dae_rollout", {}, "multiple", {"k": 3.0})
    assert _serve_gate("--horizon", "10") == Gate(
        "dae_rollout", {"horizon": 10}, "multiple", {"k": 6.0}
    )
    assert _serve_gate("--quantile", "0.05") == Gate("dae_rollout", {}, "quantile", {"alpha": 0.05})
    assert _serve_gate("--estimator", "ensemble", "--multiple", "2") == Gate(
        "ensemble", {}, "multiple", {"k": 2.0}
    )
    assert _serve_gate("--estimator", "mc_dropout", "--passes", "4", "--multiple", "2") == Gate(
        "mc_dropout", {"passes": 4, "seed": 0}, "multiple", {"k": 2.0}
    )
    with pytest.raises(ValueError, match="--estimator dae needs a threshold rule"):
        _serve_gate("--estimator", "dae")
    with pytest.raises(ValueError, match="--gate replaces --multiple"):
        _serve_gate("--gate", "dae/multiple:k=1", "--multiple", "2")
    with pytest.raises(ValueError, match="unknown estimator 'dea'"):
        _serve_gate("--gate", "dea/multiple:k=1")
    with pytest.raises(ValueError, match="unknown threshold rule 'mutliple'"):
        _serve_gate("--gate", "dae/mutliple:k=1")


def test_refuses_a_directory_it_did_not_create(tmp_path, tiny):
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    r = subprocess.run(
        [sys.executable, "-m", "aril.serve", "--task", "pick_and_place"]
        + ["--session", str(foreign), "--model", str(tiny / "model")],
        capture_output=True,
        text=True,
        timeout=120,
        env=dict(os.environ),
    )
    assert r.returncode == 2
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "was not created by aril serve" in err[0], r.stderr
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]


def test_key_teleop_tap_is_one_step_a_held_key_repeats_and_a_drop_lets_go():
    t = KeyTeleop()
    t.begin(gripper=-1.0)
    assert t.action(None) is None  # no key, no step
    t.key("page", "ArrowUp", True)
    t.key("page", "ArrowUp", False)
    np.testing.assert_array_equal(t.action(None), [-MOVE_SPEED, 0, 0, -1])
    assert t.action(None) is None  # the tap is spent
    t.key("page", "Shift", True)
    t.key("page", "d", True)
    t.key("page", "Shift", False)  # released before the step: the tap stays a fine one
    np.testing.assert_array_equal(t.action(None), [0, FINE_SPEED, 0, -1])
    time.sleep(2 * REPEAT_DELAY_S)
    assert t.action(None) is None  # down, however long, until the page says it is held
    t.key("page", "d", True)  # a repeated down: nothing new
    assert t.action(None) is None
    t.key("page", "d", True, held=True)
    for _ in range(3):  # held: a step at every control step
        np.testing.assert_array_equal(t.action(None), [0, MOVE_SPEED, 0, -1])
    assert t.release("page") == ["d"]
    assert t.action(None) is None
    t.key("page", "ArrowUp", True, held=True)  # held, but it went down before this segment
    assert t.action(None) is None
    with pytest.raises(TeleopError, match="unknown key 'q'"):
        t.key("page", "q", True)


def test_session_dir_refuses_foreign_dirs_other_tasks_and_a_second_server(tmp_path):
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "x").write_text("")
    with pytest.raises(FileExistsError, match="not created by aril serve"):
        SessionDir.open(foreign, "pick_and_place")
    s = SessionDir.open(tmp_path / "s", "pick_and_place")
    assert s.created and (tmp_path / "s" / "aril-session.json").is_file()
    with pytest.raises(FileExistsError, match="another aril serve"):
        SessionDir.open(tmp_path / "s", "pick_and_place")
    s.close()
    with pytest.raises(ValueError, match="for task 'pick_and_place', not 'stack2'"):
        SessionDir.open(tmp_path / "s", "stack2")
    again = SessionDir.open(tmp_path / "s", "pick_and_place")
    assert not again.created
    again.close()


def test_training_set_keeps_successes_and_handed_back_corrections(tiny):
    ds = DemoDataset.load(tiny / "demos.npz")
    t = ds.trajectories[0]

    def seg(success: bool, ended: str) -> Trajectory:
        return Trajectory(
            t.states, t.actions, t.next_states, t.instance, success, "human", 2, {"ended": ended}
        )

    mixed = DemoDataset(
        ds.task,
        [t, seg(True, "solved"), seg(False, "handed_back"), seg(False, "out_of_steps")],
    )
    kept = training_set(mixed).trajectories
    assert [k.info.get("ended") for k in kept] == [None, "solved", "handed_back"]


# --- a headless machine ---------------------------------------------------------------------


def _headless_env(**extra: str) -> dict[str, str]:
    """The environment of a shell on a machine without a display: this one's without
    ``MUJOCO_GL`` (which conftest sets), ``DISPLAY`` and the like, plus ``extra``."""
    gone = ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY", "PYOPENGL_PLATFORM", "MUJOCO_EGL_DEVICE_ID")
    env = {k: v for k, v in os.environ.items() if k not in gone}
    return {**env, **extra}


def test_serves_camera_frames_on_a_headless_machine_without_mujoco_gl(tmp_path, tiny, servers):
    import websockets.sync.client
    from PIL import Image

    from aril.serve.camera import FRAME_SIZE

    srv = servers(
        tmp_path / "session",
        tmp_path / "serve.log",
        "--model",
        str(tiny / "model"),
        *CERTAIN_DAE_ALARM,
        env=_headless_env(),
    )
    with websockets.sync.client.connect(srv.url.replace("http://", "ws://") + "ws") as ws:
        assert json.loads(ws.recv(timeout=10))["type"] == "hello"
        # Events (a status every tick) and the frames, the first one the scene as it was
        # when the page connected.
        frame = ws.recv(timeout=10)
        for _ in range(100):
            if isinstance(frame, bytes):
                break
            frame = ws.recv(timeout=10)
    assert isinstance(frame, bytes)
    image = Image.open(io.BytesIO(frame))
    assert image.format == "JPEG" and image.size == FRAME_SIZE
    assert np.asarray(image).std() > 10  # a picture of the scene, not a blank buffer
    assert "Traceback" not in srv.text()


@pytest.mark.parametrize(
    ("env", "says"),
    [
        (
            {"MUJOCO_GL": "glfw"},
            "aril serve: error: the camera cannot render with MUJOCO_GL=glfw: an OpenGL "
            "platform library has not been loaded",
        ),
        (
            {"MUJOCO_EGL_DEVICE_ID": "99"},
            "aril serve: error: the camera cannot render with MUJOCO_GL=egl: The "
            "MUJOCO_EGL_DEVICE_ID environment variable must be",
        ),
        ({"MUJOCO_GL": "off"}, "aril serve: error: the camera cannot render with MUJOCO_GL=off"),
        # mujoco itself refuses this at import, before any serve code runs.
        ({"MUJOCO_GL": "bogus"}, "aril: error: invalid MUJOCO_GL='bogus'"),
    ],
    ids=["glfw-without-a-display", "egl-fails", "rendering-off", "bogus"],
)
def test_a_renderer_failure_is_one_line_and_exit_2(tmp_path, tiny, env, says):
    session = tmp_path / "session"
    r = subprocess.run(
        [sys.executable, "-m", "aril.serve", "--task", "pick_and_place", "--port", "0"]
        + ["--session", str(session), "--model", str(tiny / "model")],
        capture_output=True,
        text=True,
        timeout=60,
        env=_headless_env(**env),
    )
    assert r.returncode == 2, r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(says), r.stderr
    assert not session.exists()  # refused before a session directory was made


# --- the websocket's limits, on the app in this process -------------------------------------


@pytest.fixture
def app_server(tmp_path, tiny):
    """The app of a real session (the tiny model; not started: no robot, no camera, so no
    events but the replies to what a page sends) served by uvicorn on a free port of
    127.0.0.1, in a thread of this process. Yields ``(port, hub)``."""
    import uvicorn

    store = SessionDir.open(tmp_path / "session", "pick_and_place")
    prepare(store, str(tiny / "model"), None, [])
    hub = Hub()
    session = Session(
        store,
        Gate("dae", {}, "multiple", {"k": 0.01}),
        make_teleop("human", "pick_and_place"),
        publish=hub.publish,
        publish_frame=hub.publish_frame,
        wants_frames=hub.watching,
    )
    sock = bind("127.0.0.1", 0)
    config = uvicorn.Config(
        create_app(session, hub),
        log_config=None,  # leave this process's logging as it is (caplog reads it)
        log_level="warning",
        ws_max_size=MAX_MESSAGE_BYTES,
        timeout_graceful_shutdown=2,
    )
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while not server.started:
        assert thread.is_alive() and time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.02)
    yield sock.getsockname()[1], hub
    server.should_exit = True
    thread.join(10)
    store.close()


def _wait_until(condition, what: str, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.02)


def _logged(caplog, pattern: str) -> list[logging.LogRecord]:
    return [r for r in list(caplog.records) if re.search(pattern, r.getMessage())]


def test_a_deeply_nested_message_is_refused_in_one_line_and_the_websocket_stays(app_server, caplog):
    import websockets.sync.client

    port, _ = app_server
    caplog.set_level(logging.INFO)
    # json's parser recurses once per level: both exhaust the stack, within the size limit.
    nested = ["[" * 1500, "[" * 1500 + "]" * 1500]
    assert all(len(m) <= MAX_MESSAGE_BYTES for m in nested)
    with websockets.sync.client.connect(f"ws://127.0.0.1:{port}/ws") as ws:
        assert json.loads(ws.recv(timeout=10))["type"] == "hello"
        for m in nested:
            ws.send(m)
            reply = json.loads(ws.recv(timeout=10))
            assert reply["type"] == "error", reply
            assert "ignored a malformed message: not JSON (nested too deeply)" in reply["message"]
        # Still connected, and still answering.
        ws.send('{"type": "dance"}')
        assert "unknown message type 'dance'" in json.loads(ws.recv(timeout=10))["message"]
        for held in ('"yes"', "true"):  # not a bool; true on a keyup
            ws.send(f'{{"type": "key", "key": "ArrowUp", "down": false, "held": {held}}}')
            why = json.loads(ws.recv(timeout=10))["message"]
            assert '"held" is true or false, and true only with "down"' in why, why
    lines = _logged(caplog, r"ignored a malformed message from 127\.0\.0\.1:\d+: not JSON \(nested")
    assert len(lines) == 2
    assert all("\n" not in r.getMessage() and r.exc_info is None for r in lines)
    assert [r.getMessage() for r in caplog.records if r.exc_info] == []  # no traceback at all
    _wait_until(lambda: _logged(caplog, r"websocket from .* disconnected \(code 1000\)"), "close")


def _raw_websocket(port: int) -> socket.socket:
    """A websocket to ``/ws`` opened by hand (RFC 6455) on a socket with a small receive
    buffer, of which nothing past the handshake is ever read: a page that stopped reading."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.settimeout(10)
    sock.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall(
        (
            f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    response = b""
    while not response.endswith(b"\r\n\r\n"):
        response += sock.recv(1)  # the handshake, and not a byte more
    assert response.startswith(b"HTTP/1.1 101"), response
    return sock


def _text_frame(text: str) -> bytes:
    """One masked client text frame of a short ``text`` (RFC 6455 section 5.2)."""
    data = text.encode()
    assert len(data) < 126
    mask = os.urandom(4)
    return bytes([0x81, 0x80 | len(data), *mask]) + bytes(
        b ^ mask[i % 4] for i, b in enumerate(data)
    )


def test_a_page_that_sends_garbage_and_never_reads_is_let_go_at_the_queue_bound(app_server, caplog):
    port, hub = app_server
    caplog.set_level(logging.INFO)
    sock = _raw_websocket(port)
    try:
        _wait_until(lambda: len(hub._clients) == 1, "the page to be connected")
        (client,) = hub._clients  # the server's side of this page, to see its queue
        batch = _text_frame("garbage") * 200
        sent = 0
        # Every message queues an error for the page; once the socket buffers between are
        # full, nothing leaves the queue. Send until the server lets the page go, or its
        # queue passes the bound (then it would grow without limit), or enough for either.
        while not client.overflowed and len(client.events) <= MAX_QUEUED_EVENTS:
            if sent >= 50 * MAX_QUEUED_EVENTS:
                break
            try:
                sock.sendall(batch)
            except OSError:  # the server stopped reading, or closed it
                break
            sent += 200
            time.sleep(0.005)
        _wait_until(
            lambda: client not in hub._clients or len(client.events) > MAX_QUEUED_EVENTS,
            "the server to let the page go",
        )
        assert len(client.events) <= MAX_QUEUED_EVENTS, (len(client.events), sent)
        assert client.overflowed
        assert _logged(caplog, r"page at 127\.0\.0\.1:\d+ stopped reading; disconnecting it")
        assert _logged(caplog, r"websocket from 127\.0\.0\.1:\d+ let go \(it stopped reading\)")
    finally:
        sock.close()


# --- off loopback: a token ------------------------------------------------------------------


def _get(port: int, path: str, host: str | None = None) -> int:
    """The status of ``GET path`` from the server at ``port``, with ``host`` as the Host."""
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        c.request("GET", path, headers={"Host": host} if host else {})
        r = c.getresponse()
        r.read()
        return r.status
    finally:
        c.close()


def test_off_loopback_the_page_and_its_websocket_need_the_printed_token(
    tmp_path, tiny, browser, servers
):
    import websockets.sync.client
    from websockets.exceptions import InvalidStatus

    srv = servers(
        tmp_path / "session",
        tmp_path / "serve.log",
        "--model",
        str(tiny / "model"),
        *CERTAIN_DAE_ALARM,
        "--host",
        "0.0.0.0",
    )
    printed = re.search(r"serving .* on (http://\S+)", srv.text()).group(1)
    url = urlsplit(printed)
    m = re.fullmatch(r"token=([A-Za-z0-9_-]{32,})", url.query)
    assert url.path == "/" and m, printed
    token, port = m.group(1), url.port
    assert _get(port, f"/?token={token}") == 200
    assert _get(port, f"/api/state?token={token}") == 200
    assert _get(port, "/static/app.js") == 200  # the package's code, no secret in it
    for path in ("/", "/?token=", f"/?token={token[:-1]}", "/api/state"):
        assert _get(port, path) == 403, path
    # A page elsewhere whose name is made to resolve to this server (DNS rebinding): its
    # Host and Origin agree, as they would for the person's own page, but it has no token.
    rebound = f"attacker.example:{port}"
    assert _get(port, "/", host=rebound) == 403
    srv.wait_log(r"refused / to 127\.0\.0\.1:\d+: no token")
    for query in ("", f"?token={token}x"):
        with pytest.raises(InvalidStatus) as refused:
            websockets.sync.client.connect(
                f"ws://{rebound}/ws{query}",
                sock=socket.create_connection(("127.0.0.1", port)),
                origin=f"http://{rebound}",
            )
        assert refused.value.response.status_code == 403
    srv.wait_log(r"refused a websocket from 127\.0\.0\.1:\d+: no token")
    srv.wait_log(r"refused a websocket from 127\.0\.0\.1:\d+: wrong token")

    # The person's page, opened at the printed URL: it connects with the token.
    page = browser.new_page()
    page.set_default_timeout(TIMEOUT_MS)
    assert page.goto(f"http://127.0.0.1:{port}/").status == 403
    page.goto(f"http://127.0.0.1:{port}/?token={token}")
    page.wait_for_function("window.aril && window.aril.hello !== null")
    _wait(page, "window.aril.frames >= 1")
    page.close()
    assert "Traceback" not in srv.text()
