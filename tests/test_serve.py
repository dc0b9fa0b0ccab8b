"""``aril serve`` end to end, in a real browser: headless Chromium driven by Playwright.

Each test starts the server as a subprocess (``python -m aril.serve``, on a free port of
127.0.0.1) on a session made from a tiny real model (4 expert demonstrations, smoke-size
training). Chromium is Debian's ``/usr/bin/chromium``; nothing is downloaded. A machine
without it fails these tests (``.ci/run`` installs it), it never skips them.

The gate has k = 0.01: the threshold is 1% of the mean score of the training states, so the
very first state of every episode alarms (a DAE's error on a real state is never that far
below its training mean). That makes the takeover certain and immediate, without making the
test depend on how good the tiny policy is. The human test gives it by parts (``--multiple``
on the task's default estimator, ``dae_rollout`` with 5 steps), the scripted one whole
(``--gate dae:/multiple:k=0.01``, the current state's DAE error).
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from aril.bundle import ModelBundle
from aril.cli import build_parser
from aril.cli.serve import serve_gate
from aril.config import TrainConfig
from aril.data import DemoDataset, Trajectory, collect
from aril.presets import SMOKE
from aril.serve.browser import CHROMIUM, launch
from aril.serve.session import training_set
from aril.serve.store import SessionDir
from aril.serve.teleop import (
    FINE_SPEED,
    KEYMAP,
    MOVE_SPEED,
    REPEAT_DELAY_S,
    KeyTeleop,
    TeleopError,
    key_action,
)
from aril.settings import Gate
from aril.train import fit

CERTAIN_ALARM = ["--multiple", "0.01"]
CERTAIN_DAE_ALARM = ["--gate", "dae:/multiple:k=0.01"]
TIMEOUT_MS = 30_000


@pytest.fixture(scope="module")
def browser():
    if not CHROMIUM.is_file():  # a failure, never a skip: .ci/run installs it
        pytest.fail(f"{CHROMIUM} is missing: apt-get install chromium (see .ci/run)")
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

    def __init__(self, session: Path, log: Path, *args: str) -> None:
        self.log = log
        cmd = [sys.executable, "-m", "aril.serve", "--task", "pick_and_place"]
        cmd += ["--session", str(session), "--port", "0", *args]
        with open(log, "ab") as err:
            self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=err, stderr=err)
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
    assert _mode(page) == "human"  # the segment waits for someone to press Done
    assert (session / "demos.npz").read_bytes() == on_disk

    # A page served by another site cannot open the robot's websocket.
    from websockets.exceptions import InvalidStatus

    with pytest.raises(InvalidStatus):
        websockets.sync.client.connect(ws_url, origin="http://elsewhere.example")
    srv.wait_log(r"refused a websocket from 127\.0\.0\.1:\d+: foreign origin")
    assert (session / "demos.npz").read_bytes() == on_disk

    # The session is none the worse: Done records the segment, with the dropped key's steps.
    page.keyboard.press("Enter")
    _wait(page, f"window.aril.saved.length === {saved + 1}")
    demo = DemoDataset.load(session / "demos.npz").trajectories[-1]
    assert len(demo) == steps and demo.source == "human"
    np.testing.assert_array_equal(demo.actions[:, :3], np.tile([0.0, MOVE_SPEED, 0.0], (steps, 1)))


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
    # The robot moves on every step here, so every frame is a new picture: the page must
    # get at least 10 of them a second at the 25 Hz control rate.
    assert page.evaluate("window.aril.fps") >= 10
    status = page.evaluate("window.aril.status")
    # The control loop kept going through the retrain (25 Hz nominal; a loaded 2-core
    # machine may cost it some ticks).
    assert status["rate_hz"] > 12.5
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
    now = [0.0]
    t = KeyTeleop(lambda: now[0])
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
    now[0] = REPEAT_DELAY_S / 2
    assert t.action(None) is None  # held, but not yet repeating
    now[0] = REPEAT_DELAY_S
    np.testing.assert_array_equal(t.action(None), [0, MOVE_SPEED, 0, -1])
    assert t.release("page") == ["d"]
    now[0] = 1.0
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
