"""The server-side session: one robot, one monitor, one teleop source, one dataset.

States of an episode::

    AUTONOMOUS --alarm--> ALARM --takeover--> HUMAN --done--> AUTONOMOUS (or DONE)
        |                   |                   |
        +--takeover---------)------------------>+--solved / out of steps--> DONE
        +--solved / out of steps----------------)---------------------------> DONE
                            +--done (decline)---------------------------------> DONE

DONE waits ``pause`` seconds, then the next episode starts on a fresh instance.

- **AUTONOMOUS**: the bundle's policy acts under the :class:`~aril.gate.monitor.Monitor`, one
  step per control tick. An alarm stops the robot before the alarming action runs.
- **ALARM**: the robot waits; the page asks the person to take over. The scripted teleop
  source answers here by itself, through the same :meth:`Session.request_takeover` the
  page's message calls.
- **HUMAN**: the teleop source gives the actions (no key, no step). Every step is recorded;
  when the segment ends (done, solved, or out of its step budget) it becomes one
  demonstration, written into the session's dataset before the page is told.
- After every ``mu`` new demonstrations the networks retrain in a background thread; the
  new model is saved atomically into the session and goes live at the next episode.

One control thread owns the MuJoCo env and steps it; the camera thread
(:mod:`aril.serve.camera`) renders copies of its state, so that rendering never slows the
robot. Other threads (the web server's event loop, the retrain thread) only leave requests
for the control thread under a lock.
"""

from __future__ import annotations

import enum
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from aril.data.demos import DemoDataset, Trajectory, instance_seeds, register_stream
from aril.envs import make_env, sample_instance
from aril.serve import core
from aril.serve.camera import Camera
from aril.serve.store import SessionDir
from aril.serve.teleop import COMMAND_KEYS, REPEAT_DELAY_S, Teleop, TeleopError
from aril.settings import Gate
from aril.tasks import get_task

log = logging.getLogger(__name__)

INSTANCE_STREAM = register_stream("serve").name
"""Instance-seed stream of the session's episodes (even seeds: disjoint from the test
stream)."""


class Mode(enum.StrEnum):
    """Where an episode is."""

    AUTONOMOUS = "autonomous"
    ALARM = "alarm"
    HUMAN = "human"
    DONE = "done"


@dataclass
class _Segment:
    """A human segment being recorded."""

    trigger: str
    """``alarm`` (the gate stopped the robot) or ``takeover`` (the person chose to)."""
    step: int
    """Episode step of the takeover."""
    uncertainty: float
    """The gate's score of the state where it was taken over."""
    origin: str
    """Who asked for the takeover (a page's address, or the scripted expert)."""
    budget: int
    """Steps allowed (a full episode's worth, as for an expert takeover in aril's loops)."""
    states: list[np.ndarray] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    nexts: list[np.ndarray] = field(default_factory=list)


@dataclass
class _Model:
    """The live model: bundle, monitor and where it came from."""

    bundle: Any
    monitor: Any
    version: int
    demos: int
    """Demonstrations of the session dataset it was trained on."""


def training_set(dataset: DemoDataset) -> DemoDataset:
    """The demonstrations a retrain learns from.

    Successful ones, as in aril's loops, plus human segments handed back to the policy
    before the task was solved: those are HG-DAgger's corrections, labels of the states the
    policy got wrong, though they did not finish the task. A segment that ran out of steps
    or whose episode ended without success is left out, like a failed expert demonstration.
    """
    keep = [t for t in dataset.trajectories if t.success or t.info.get("ended") == "handed_back"]
    return DemoDataset(dataset.task, keep, dict(dataset.metadata))


def _num(x: float) -> float | None:
    """JSON-ready: a non-finite number becomes ``None``."""
    return float(x) if math.isfinite(x) else None


class Session:
    """The robot, its gate, the teleop source and the session's data.

    Args:
        store: the session directory (dataset and model are read from it).
        gate: the estimator and threshold rule (built again on every retrained model).
        teleop: where human-segment actions come from.
        calib_demos: held-out expert demonstrations a calibrated rule is set on (collected
            at ``seed``, once per process).
        rate: control ticks per second (the Fetch control rate is 25).
        mu: new demonstrations between retrains.
        pause: seconds between the end of an episode and the next.
        seed: seed of the episode instances (and of the calibration demonstrations).
        publish: called with each event for the page (from any thread).
        publish_frame: called with each JPEG frame (from the camera thread).
        wants_frames: whether anyone is watching (frames are rendered only then).
        clock: monotonic time source.
    """

    def __init__(
        self,
        store: SessionDir,
        gate: Gate,
        teleop: Teleop,
        *,
        calib_demos: int = 30,
        rate: float = 25.0,
        mu: int = 5,
        pause: float = 1.0,
        seed: int = 0,
        publish: Callable[[dict[str, Any]], None] = lambda event: None,
        publish_frame: Callable[[bytes], None] = lambda jpeg: None,
        wants_frames: Callable[[], bool] = lambda: True,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not rate > 0:
            raise ValueError(f"--rate must be positive, got {rate}")
        if mu < 1:
            raise ValueError(f"--mu must be >= 1, got {mu}")
        if not pause >= 0:
            raise ValueError(f"--pause must be >= 0 seconds, got {pause}")
        self.store = store
        self.task = store.task
        self.spec = get_task(self.task)
        self.gate = gate
        self.calib_demos = int(calib_demos)
        self.teleop = teleop
        self.rate = float(rate)
        self.mu = int(mu)
        self.pause = float(pause)
        self.seed = int(seed)
        self._publish = publish
        self._publish_frame = publish_frame
        self._wants_frames = wants_frames
        self._clock = clock

        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

        self.dataset = store.load_dataset()
        bundle = core.load_bundle(store.model_path, self.task)
        info = core.bundle_info(bundle).get("serve", {})
        bundle, monitor = core.build_monitor(bundle, gate, self.calib_demos, self.seed)
        self._model = _Model(
            bundle,
            monitor,
            int(info.get("version", 1)),
            int(info.get("demos", len(self.dataset))),
        )
        self._pending: _Model | None = None
        self._retraining: threading.Thread | None = None
        self._next_retrain_at = self._model.demos + self.mu

        # Inbox: requests from other threads, taken by the control thread at its next tick.
        self._want_takeover: str | None = None
        self._want_done: str | None = None

        # What the page shows; written by the control thread under the lock.
        self.mode = Mode.DONE
        self.episode = 0
        self.instance_seed: int | None = None
        self._trace: dict[int, tuple[float, str]] = {}  # step -> (uncertainty, who)
        self._alarm: dict[str, Any] | None = None
        self._alarm_u = math.nan
        self._alarm_action = np.zeros(self.spec.action_dim)
        self._segment: _Segment | None = None
        self._done_until = 0.0
        self._outcome: str | None = None
        self._tick_times: list[float] = []
        self.late_ticks = 0
        """Ticks that started more than one period late (the loop then skips ahead)."""
        self.max_late_s = 0.0
        """Largest lateness of a tick's start."""
        self.retrain_ticks = 0
        """Ticks run while a retrain was in progress (the control loop does not wait for it)."""
        self.env: Any = None
        self._camera: Camera | None = None

    # --- requests from other threads ------------------------------------------------------

    def request_takeover(self, origin: str) -> None:
        """Ask for a takeover (the page's button or key; the scripted expert at an alarm)."""
        with self._lock:
            self._want_takeover = origin

    def request_done(self, origin: str) -> None:
        """End the human segment (or, at an alarm, decline it and end the episode)."""
        with self._lock:
            self._want_done = origin

    def key(self, client: str, key: str, down: bool, held: bool = False) -> None:
        """A teleop key from the page of ``client`` (``held``: :meth:`KeyTeleop.key`).

        Raises:
            TeleopError: the key is unknown, or the teleop source takes no keys.
        """
        self.teleop.key(client, key, down, held)

    def release_keys(self, client: str) -> list[str]:
        """Let go of the keys held by ``client`` (its websocket is gone)."""
        return self.teleop.release(client)

    # --- what the page needs --------------------------------------------------------------

    def hello(self) -> dict[str, Any]:
        """Everything a page that just connected needs to draw the current state."""
        spec = self.spec
        controls = self.teleop.controls
        with self._lock:
            m = self._model
            return {
                "type": "hello",
                "task": self.task,
                "session": str(self.store.path),
                "teleop": self.teleop.name,
                "takes_keys": self.teleop.takes_keys,
                "repeat_delay_ms": REPEAT_DELAY_S * 1000,
                "rate": self.rate,
                "max_steps": spec.max_steps,
                "keys": [
                    {"key": k, "label": b.label, "kind": _kind(b)}
                    for k, b in controls.keymap.items()
                ],
                "commands": [
                    {"key": k, "type": t, "label": label} for k, (t, label) in COMMAND_KEYS.items()
                ],
                "gate": core.describe_gate(self.gate, self.calib_demos),
                "horizon": core.rollout_steps(m.monitor),
                # Which flat-state indices the rollout plot reads (aril.envs state layout).
                "layout": {
                    "grip": list(spec.gripper_xyz),
                    "cubes": [list(c) for c in spec.object_xyz()],
                    "goal": list(range(spec.state_dim))[spec.goal_slice][:3],
                },
                # The world axes of screen up and right in the camera's view: the top-down
                # rollout plot is drawn the same way round.
                "view": {"up": list(controls.screen_up), "right": list(controls.screen_right)},
                "model": self._model_event(m, "live"),
                "demos": self._demo_counts(),
                "status": self._status_locked(),
                "trace": [[s, _num(u), who] for s, (u, who) in sorted(self._trace.items())],
                "alarm": self._alarm,
            }

    def _status_locked(self) -> dict[str, Any]:
        seg = self._segment
        env = self.env
        return {
            "type": "status",
            "mode": self.mode.value,
            "episode": self.episode,
            "instance_seed": self.instance_seed,
            "step": env.steps if env is not None else 0,
            "threshold": _num(core.threshold_value(self._model.monitor)),
            "human_steps": len(seg.states) if seg is not None else 0,
            "gripper": "open" if self.teleop.controls.is_open(self.teleop.gripper) else "closed",
            "outcome": self._outcome,
            "rate_hz": self._measured_rate(),
            "camera_fps": self._camera.fps if self._camera is not None else None,
            "render_ms": round(self._camera.render_s * 1e3, 1) if self._camera else None,
            "retraining": self._training(),
            "late_ticks": self.late_ticks,
            "retrain_ticks": self.retrain_ticks,
        }

    def _training(self) -> bool:
        """A retrain is running (its model not yet waiting to go live)."""
        return self._retraining is not None and self._pending is None

    def _measured_rate(self) -> float | None:
        t = self._tick_times
        if len(t) < 2:
            return None
        return round((len(t) - 1) / (t[-1] - t[0]), 2)

    def _demo_counts(self) -> dict[str, Any]:
        by: dict[str, int] = {}
        for t in self.dataset.trajectories:
            by[t.source] = by.get(t.source, 0) + 1
        return {"total": len(self.dataset), "by_source": by}

    def _model_event(self, m: _Model, status: str) -> dict[str, Any]:
        return {
            "type": "model",
            "status": status,
            "version": m.version,
            "demos": m.demos,
            "threshold": _num(core.threshold_value(m.monitor)),
            "mu": self.mu,
        }

    # --- the control thread ---------------------------------------------------------------

    def start(self) -> None:
        """Build the env and the camera, start the first episode and the control thread.

        Raises:
            Exception: the camera cannot render (no EGL, say), with the renderer's message.
        """
        self.env = make_env(self.task)
        self._camera = Camera(self.env, self._publish_frame, pose=self.spec.camera)
        self._start_episode()
        self._camera.start()
        self._thread = threading.Thread(target=self._run, name="aril-serve-control", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the control thread and the camera (a retrain in progress is abandoned:
        nothing it would write is half-written)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    def _run(self) -> None:
        self._maybe_retrain()  # a session killed while retraining owes its model one
        period = 1.0 / self.rate
        deadline = self._clock()
        try:
            while not self._stop.is_set():
                now = self._clock()
                late = now - deadline
                self.max_late_s = max(self.max_late_s, late)
                if late > period:  # fell behind (a slow save, a busy core): do not burst
                    self.late_ticks += 1
                    deadline = now
                self._tick_times = [*self._tick_times[-int(self.rate) :], now]
                if self._training():
                    self.retrain_ticks += 1
                try:
                    self._tick(now)
                except Exception:
                    # Fail-safe, as the monitor is: the robot stops, the episode ends, and
                    # the session goes on with the next one (an unfinished segment is lost).
                    log.exception("episode %d: a control step failed; episode ended", self.episode)
                    with self._lock:
                        self._segment = None
                    self._end_episode("stopped on an error")
                if self._wants_frames():
                    self._camera.offer()
                self._publish(self.status())
                deadline += period
                self._stop.wait(max(0.0, deadline - self._clock()))
        except Exception:
            log.exception("the control loop stopped on an error")
            raise
        finally:
            self._camera.stop()
            self.env.close()

    def status(self) -> dict[str, Any]:
        """The status line of the page."""
        with self._lock:
            return self._status_locked()

    def _take_requests(self) -> tuple[str | None, str | None]:
        with self._lock:
            t, d = self._want_takeover, self._want_done
            self._want_takeover = self._want_done = None
            return t, d

    def _tick(self, now: float) -> None:
        """One control tick of the state machine."""
        takeover, done = self._take_requests()
        if self.mode is Mode.DONE:
            for what, origin in (("takeover", takeover), ("done", done)):
                if origin:
                    log.info("ignored %s from %s: between episodes", what, origin)
            if now >= self._done_until:
                self._start_episode()
            return
        env, monitor = self.env, self._model.monitor
        state = env.flat_state()
        if self.mode is Mode.AUTONOMOUS:
            if done:
                log.info("ignored done from %s: the robot is in control", done)
            action, u, alarm = monitor.step(state)
            self._point(env.steps, u, "robot")
            if takeover:
                self._begin_segment("takeover", u, action, takeover)
            elif alarm:
                self._raise_alarm(state, u, action)
            else:
                _, solved, _ = env.advance(action)
                if solved:
                    self._end_episode("solved by the robot")
                elif env.steps >= self.spec.max_steps:
                    self._end_episode("out of steps")
        elif self.mode is Mode.ALARM:
            if takeover:
                self._begin_segment("alarm", self._alarm_u, self._alarm_action, takeover)
            elif done:
                log.info("episode %d: %s declined the takeover; episode ended", self.episode, done)
                self._end_episode("takeover declined")
        elif self.mode is Mode.HUMAN:
            if takeover:
                log.info("ignored takeover from %s: a human segment is running", takeover)
            if done:
                self._finish_segment("handed_back")
                if env.steps >= self.spec.max_steps:
                    self._end_episode("out of steps")
                else:
                    self._set_mode(Mode.AUTONOMOUS)
                    log.info("episode %d step %d: back to the robot", self.episode, env.steps)
                return
            self._human_step(state)

    def _human_step(self, state: np.ndarray) -> None:
        seg = self._segment
        assert seg is not None
        action = self.teleop.action(state)
        if action is None:
            return  # no key held: the simulation waits for the person
        spec = self.spec
        action = np.clip(np.asarray(action, dtype=np.float64), spec.action_low, spec.action_high)
        nxt, solved, _ = self.env.advance(action)
        with self._lock:
            seg.states.append(state)
            seg.actions.append(action)
            seg.nexts.append(nxt)
        self._point(self.env.steps, core.score(self._model.monitor, nxt), "human")
        if solved:
            self._finish_segment("solved")
            self._end_episode(f"solved by the {self.teleop.source} segment")
        elif len(seg.states) >= seg.budget:
            self._finish_segment("out_of_steps")
            self._end_episode("out of steps")

    def _point(self, step: int, u: float, who: str) -> None:
        with self._lock:
            self._trace[step] = (u, who)
        self._publish(
            {"type": "point", "episode": self.episode, "step": step, "u": _num(u), "who": who}
        )

    def _set_mode(self, mode: Mode) -> None:
        with self._lock:
            self.mode = mode

    def _start_episode(self) -> None:
        with self._lock:
            pending, self._pending = self._pending, None
            if pending is not None:
                self._model = pending
                self._retraining = None
        if pending is not None:
            log.info(
                "model v%d is live (trained on %d demonstrations; threshold %.4g)",
                pending.version,
                pending.demos,
                core.threshold_value(pending.monitor),
            )
            self._publish(self._model_event(pending, "live"))
            self._maybe_retrain()
        n = self.store.next_episode()
        inst_seed = instance_seeds(self.seed, n, INSTANCE_STREAM)[n - 1]
        self.env.reset(options={"instance": sample_instance(self.task, inst_seed)})
        self._camera.new_episode()
        self._model.monitor.reset()
        with self._lock:
            self.episode = n
            self.instance_seed = inst_seed
            self._trace = {}
            self._alarm = None
            self._outcome = None
            self.mode = Mode.AUTONOMOUS
        self._publish({"type": "episode", "episode": n, "instance_seed": inst_seed})

    def _end_episode(self, outcome: str) -> None:
        with self._lock:
            self.mode = Mode.DONE
            self._outcome = outcome
            self._done_until = self._clock() + self.pause
        log.info("episode %d ended at step %d: %s", self.episode, self.env.steps, outcome)
        self._publish({"type": "ended", "episode": self.episode, "outcome": outcome})

    def _raise_alarm(self, state: np.ndarray, u: float, action: np.ndarray) -> None:
        monitor = self._model.monitor
        thr = core.threshold_value(monitor)
        # The monitor keeps a reason for every fail-safe alarm but only for the first
        # threshold alarm of an episode: a later one is described here.
        tr = monitor.trace
        now = [r for s, r in tr.reasons if s == tr.steps - 1]
        reason = now[-1] if now else f"uncertainty {u:.4g} above threshold {thr:.4g}"
        alarm: dict[str, Any] = {
            "type": "alarm",
            "episode": self.episode,
            "step": self.env.steps,
            "u": _num(u),
            "threshold": _num(thr),
            "reason": reason,
            "action": [float(a) for a in action],
            "rollout": None,
        }
        T = core.rollout_steps(monitor)
        if T > 0 and math.isfinite(state.sum()):
            states, errors = core.imagine(self._model.bundle, state, T)
            alarm["rollout"] = {
                "states": [[float(v) for v in s] for s in states],
                "errors": [_num(e) for e in errors],
            }
        self._alarm_u, self._alarm_action = u, action
        with self._lock:
            self.mode = Mode.ALARM
            self._alarm = alarm
        log.info(
            "episode %d step %d: alarm (%s); waiting for a takeover",
            self.episode,
            self.env.steps,
            reason,
        )
        self._publish(alarm)
        self.teleop.on_alarm(self.request_takeover)

    def _begin_segment(self, trigger: str, u: float, action: np.ndarray, origin: str) -> None:
        g = float(action[-1])
        gripper = g if math.isfinite(g) else self.teleop.controls.open
        self.teleop.begin(gripper)
        seg = _Segment(trigger, self.env.steps, u, origin, budget=self.spec.max_steps)
        with self._lock:
            self._segment = seg
            self.mode = Mode.HUMAN
        log.info(
            "episode %d step %d: %s took over (%s; uncertainty %s); %s teleoperates",
            self.episode,
            seg.step,
            origin,
            trigger,
            f"{u:.4g}",
            self.teleop.name,
        )
        self._publish(
            {
                "type": "takeover",
                "trigger": trigger,
                "step": seg.step,
                "u": _num(u),
                "origin": origin,
            }
        )

    def _finish_segment(self, ended: str) -> None:
        """Record the human segment as one demonstration, on disk before the page hears."""
        with self._lock:
            seg, self._segment = self._segment, None
        assert seg is not None
        if not seg.states:
            log.info("episode %d: the takeover ended with no step; nothing recorded", self.episode)
            self._publish(
                {"type": "note", "message": "the takeover ended with no step; nothing recorded"}
            )
            return
        m = self._model
        traj = Trajectory(
            states=np.array(seg.states),
            actions=np.array(seg.actions),
            next_states=np.array(seg.nexts),
            instance=self.env.instance,
            success=ended == "solved",
            source=self.teleop.source,
            takeover_step=seg.step,
            info={
                "trigger": seg.trigger,
                "uncertainty": _num(seg.uncertainty),
                "gate": core.gate_record(self.gate, self.calib_demos, m.monitor),
                "ended": ended,
                "teleop": self.teleop.name,
                "origin": seg.origin,
                "episode": self.episode,
                "instance_seed": self.instance_seed,
                "model_version": m.version,
            },
        )
        self.dataset.add(traj)
        try:
            self.store.save_dataset(self.dataset)
        except Exception as e:
            self.dataset.trajectories.pop()
            log.error("could not save the demonstration, which is lost: %s", e)
            self._publish({"type": "error", "message": f"could not save the demonstration: {e}"})
            return
        log.info(
            "saved demonstration %d (%s, %d steps from step %d, %s) to %s",
            len(self.dataset) - 1,
            traj.source,
            len(traj),
            traj.takeover_step,
            ended.replace("_", " "),
            self.store.dataset_path,
        )
        self._publish(
            {
                "type": "saved",
                "index": len(self.dataset) - 1,
                "steps": len(traj),
                "source": traj.source,
                "ended": ended,
                "demos": self._demo_counts(),
            }
        )
        self._maybe_retrain()

    # --- retraining -----------------------------------------------------------------------

    def _maybe_retrain(self) -> None:
        n = len(self.dataset)
        with self._lock:
            if self._retraining is not None or n < self._next_retrain_at:
                return
            self._next_retrain_at = n + self.mu
            version = max(self._model.version, self._pending.version if self._pending else 0) + 1
            snapshot = DemoDataset(
                self.task, list(self.dataset.trajectories), dict(self.dataset.metadata)
            )
            self._retraining = threading.Thread(
                target=self._retrain_job,
                args=(snapshot, version, core.bundle_config(self._model.bundle)),
                name="aril-serve-retrain",
                daemon=True,
            )
            self._retraining.start()

    def _retrain_job(self, snapshot: DemoDataset, version: int, config: Any) -> None:
        """Train, calibrate and save a new model; the control thread makes it live."""
        n = len(snapshot)
        log.info("retraining: model v%d on %d demonstrations, in the background", version, n)
        self._publish(
            {"type": "model", "status": "training", "version": version, "demos": n, "mu": self.mu}
        )
        t0 = time.perf_counter()
        try:
            bundle = core.retrain(training_set(snapshot), config)
            core.bundle_info(bundle)["serve"] = {"version": version, "demos": n}
            bundle, monitor = core.build_monitor(bundle, self.gate, self.calib_demos, self.seed)
            core.save_bundle(bundle, self.store.model_path)
        except Exception as e:
            log.error("retraining model v%d failed, keeping the live model: %s", version, e)
            with self._lock:
                self._retraining = None
            self._publish(
                {"type": "model", "status": "failed", "version": version, "message": str(e)}
            )
            return
        model = _Model(bundle, monitor, version, n)
        with self._lock:
            self._pending = model
        log.info(
            "model v%d trained and saved in %.1f s; live from the next episode",
            version,
            time.perf_counter() - t0,
        )
        self._publish(self._model_event(model, "ready"))


def _kind(b: Any) -> str:
    return "move" if b.move is not None else "gripper" if b.gripper is not None else "modifier"


__all__ = ["Mode", "Session", "TeleopError", "training_set"]
