"""Teleop sources: where the actions of a takeover come from.

A session asks its teleop source for one action per control step of a human segment. Two
sources share that interface, so that the page's keys and the scripted expert drive the very
same session code:

- :class:`KeyTeleop`: the keys held on the page (sent over the websocket);
- :class:`ScriptedTeleop`: ``aril.tasks.make_expert(task)``, which also answers every
  takeover request by itself, so the whole loop runs unattended.

Keys. Movement keys move the gripper 1.5 cm a step (:data:`MOVE_STEP_M`), 5 mm with Shift
held (:data:`FINE_STEP_M`), in action units of the task (:attr:`aril.tasks.Task.move_scale`
metres a unit, the step clipped to the task's action bounds): 0.3 and 0.1 on Fetch (5 cm a
unit), 1 and 0.5 on Meta-World (1 cm a unit). Their directions are those of the task's camera
(:attr:`aril.tasks.Task.camera`, :func:`aril.serve.camera.screen_axes`): up and down on the
screen are the world axis nearest the camera's horizontal forward, left and right the other
one, R and F world up and down. A press moves exactly one step, whatever the timing of the
control loop. A key that stays down :data:`REPEAT_DELAY_S` by the page's own clock keeps
stepping at the control rate, like a keyboard's auto-repeat, until it is released: the page
then sends its down message again, marked ``held``. The page times the hold, not the server,
so that a tap whose keyup reaches a busy server late is still one step. Space opens and G
closes the gripper (the task's :attr:`aril.tasks.Task.gripper_open` command and its
negative); the gripper keeps that command on every later step (the Fetch fingers are
position-controlled relative to where they are, so a zero command would let go of a cube).
No key, no step: the simulation waits for the person.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from aril.serve.camera import CAMERA, screen_axes
from aril.tasks import get_task, make_expert

MOVE_STEP_M = 0.015
"""Metres the gripper's target moves per step of a movement key."""

FINE_STEP_M = 0.005
"""Metres per step with Shift held."""

DEFAULT_MOVE_SCALE = 0.05
"""Metres per action unit of a task that states no other (``Task.move_scale``: Fetch)."""

MOVE_SPEED = 0.3
"""Action units per step of a movement key at :data:`DEFAULT_MOVE_SCALE` (1.5 cm a step)."""

FINE_SPEED = 0.1
"""Action units per step with Shift held, at :data:`DEFAULT_MOVE_SCALE` (5 mm a step)."""

REPEAT_DELAY_S = 0.15
"""A movement key held this long on the page keeps stepping; a shorter tap is one step (the
page times it and says so: :meth:`KeyTeleop.key`)."""

OPEN, CLOSE = 1.0, -1.0
"""Gripper commands (the action's last number) of a task that states no other
(``Task.gripper_open``: the Fetch fingers)."""


@dataclass(frozen=True)
class KeyBinding:
    """What one key does."""

    label: str
    """Shown on the page."""
    move: tuple[float, float, float] | None = None
    """Unit direction in world x, y, z (``None``: not a movement key)."""
    gripper: float | None = None
    """Gripper command it sets (the task's open or close command)."""
    fine: bool = False
    """The fine-speed modifier."""


def _axis_name(v: tuple[float, float, float]) -> str:
    i = next(k for k, c in enumerate(v) if c)
    return f"{'+' if v[i] > 0 else '-'}{'xyz'[i]}"


def _neg(v: tuple[float, float, float]) -> tuple[float, float, float]:
    return (-v[0], -v[1], -v[2])


def make_keymap(camera: Mapping[str, Any], gripper_open: float = OPEN) -> dict[str, KeyBinding]:
    """The teleop keys as seen from the free camera ``camera``: screen up, down, left and
    right are the nearest world axes (:func:`~aril.serve.camera.screen_axes`), each label
    naming its axis; Space sends ``gripper_open`` and G its negative."""
    up, right = screen_axes(camera)
    z = (0.0, 0.0, 1.0)
    moves = [
        (("ArrowUp", "w"), "away from the camera", up),
        (("ArrowDown", "s"), "towards the camera", _neg(up)),
        (("ArrowLeft", "a"), "left", _neg(right)),
        (("ArrowRight", "d"), "right", right),
        (("r",), "up", z),
        (("f",), "down", _neg(z)),
    ]
    keys: dict[str, KeyBinding] = {}
    for names, words, v in moves:
        for k in names:
            keys[k] = KeyBinding(f"{words} ({_axis_name(v)})", move=v)
    keys[" "] = KeyBinding("open the gripper", gripper=float(gripper_open))
    keys["g"] = KeyBinding("close the gripper", gripper=-float(gripper_open))
    keys["Shift"] = KeyBinding("hold for fine moves", fine=True)
    return keys


@dataclass(frozen=True)
class Controls:
    """How the keys drive one task: the keymap, the speeds and the gripper commands."""

    keymap: Mapping[str, KeyBinding]
    """Teleop keys by ``KeyboardEvent.key`` (letters lower-case)."""
    move_speed: float
    """Action units per step of a movement key."""
    fine_speed: float
    """Action units per step with Shift held."""
    open: float
    """The gripper command that opens the gripper (Space)."""
    screen_up: tuple[float, float, float] = (-1.0, 0.0, 0.0)
    """The world axis of screen up (the camera's horizontal forward, rounded)."""
    screen_right: tuple[float, float, float] = (0.0, 1.0, 0.0)
    """The world axis of screen right."""
    action_dim: int = 4
    """Numbers in the task's action: the x, y, z move first, the gripper command last, and
    any between (a wrist rotation: robosuite's Panda) held at zero."""

    @property
    def close(self) -> float:
        """The gripper command that closes the gripper (G)."""
        return -self.open

    def is_open(self, gripper: float) -> bool:
        """Whether the gripper command ``gripper`` opens the gripper (0 counts as open)."""
        return gripper * self.open >= 0

    def command(self, gripper: float) -> float:
        """The key command nearest ``gripper``: :attr:`open` or :attr:`close`."""
        return self.open if self.is_open(gripper) else self.close

    def action(self, move_keys: set[str], fine: bool, gripper: float) -> np.ndarray:
        """The action of the movement keys ``move_keys`` with gripper command ``gripper``.

        Opposite keys cancel; the direction is clipped per axis to [-1, 1] before scaling.
        """
        v = np.zeros(3)
        for k in move_keys:
            v += self.keymap[k].move  # type: ignore[arg-type]
        v = np.clip(v, -1.0, 1.0) * (self.fine_speed if fine else self.move_speed)
        return np.array([*v, *([0.0] * (self.action_dim - 4)), gripper])


def make_controls(
    camera: Mapping[str, Any] | None = None,
    gripper_open: float = OPEN,
    move_scale: float = DEFAULT_MOVE_SCALE,
    action_bound: float = 1.0,
    action_dim: int = 4,
) -> Controls:
    """The controls of a task with free camera ``camera`` (``None``: :data:`CAMERA`),
    gripper command ``gripper_open``, ``move_scale`` metres per action unit and actions
    bounded by ``action_bound`` in magnitude. The defaults are the Fetch tasks'.

    Raises:
        ValueError: a ``move_scale`` or ``action_bound`` that is not positive and finite, or
            a ``gripper_open`` of 0.
    """
    for name, v in (("move_scale", move_scale), ("action bound", action_bound)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"teleop needs a positive, finite {name}, got {v!r}")
    if not (math.isfinite(gripper_open) and gripper_open != 0):
        raise ValueError(f"teleop needs a non-zero gripper_open, got {gripper_open!r}")

    def speed(metres: float) -> float:
        # Rounded, so that 0.015 m at 0.05 m a unit is 0.3, not 0.29999999999999993.
        return min(round(metres / move_scale, 9), action_bound)

    cam = CAMERA if camera is None else camera
    up, right = screen_axes(cam)
    return Controls(
        keymap=make_keymap(cam, gripper_open),
        move_speed=speed(MOVE_STEP_M),
        fine_speed=speed(FINE_STEP_M),
        open=float(gripper_open),
        screen_up=up,
        screen_right=right,
        action_dim=int(action_dim),
    )


def task_controls(task: str) -> Controls:
    """The controls of ``task``: its camera, gripper command, move scale and action bounds.

    Raises:
        ValueError: the task's actions are not a hand displacement (x, y, z) first and a
            gripper command last (:attr:`aril.tasks.Task.teleop` ``"cartesian"``), as the
            keys make them; numbers between (a wrist rotation) are held at zero.
    """
    spec = get_task(task)
    # The page's keys move a gripper: a displacement in world x, y, z and an open / close
    # command. A robot whose actions are something else (joint torques) has no such keys;
    # refusing says so, where binding keys to its numbers would teleoperate nothing a
    # person could steer.
    if spec.teleop != "cartesian" or spec.action_dim < 4:
        what = (
            f"its {spec.action_dim} actions are not one (its Task.teleop is None)"
            if spec.teleop is None
            else f"its actions have {spec.action_dim} numbers"
        )
        raise ValueError(
            f"aril serve cannot teleoperate task {task!r}: the keys make a gripper's x, y, z "
            f"move and grip command, and {what}"
        )
    return make_controls(
        spec.camera,
        spec.gripper_open,
        spec.move_scale,
        min(-float(spec.action_low), float(spec.action_high)),
        spec.action_dim,
    )


FETCH_CONTROLS = make_controls()
"""The controls of the defaults (:data:`CAMERA`, :data:`OPEN`, :data:`DEFAULT_MOVE_SCALE`):
the Fetch tasks'."""

KEYMAP: Mapping[str, KeyBinding] = FETCH_CONTROLS.keymap
"""The Fetch teleop keys: screen up is world -x (towards the robot), screen right +y."""

COMMAND_KEYS: dict[str, tuple[str, str]] = {
    "t": ("takeover", "take over from the robot"),
    "Enter": ("done", "done: hand back to the robot (or end the episode)"),
}
"""Keys the page turns into commands: key -> (message type, label)."""


class TeleopError(ValueError):
    """A key the teleop source cannot take; the message says why, in one line."""


def key_action(
    move_keys: set[str], fine: bool, gripper: float, controls: Controls = FETCH_CONTROLS
) -> np.ndarray:
    """The action of the movement keys ``move_keys`` with gripper command ``gripper``
    (:meth:`Controls.action`; by default the Fetch controls)."""
    return controls.action(move_keys, fine, gripper)


def _unknown(key: str, controls: Controls) -> TeleopError:
    keys = ", ".join(map(repr, controls.keymap))
    return TeleopError(f"unknown key {key!r} (teleop keys: {keys})")


class KeyTeleop:
    """Actions from the keys pressed on the page (thread-safe: keys arrive on the server's
    event loop, actions are read by the control loop)."""

    name = "keys"
    source = "human"
    takes_keys = True

    def __init__(self, controls: Controls = FETCH_CONTROLS) -> None:
        self.controls = controls
        """The keymap, speeds and gripper commands of the session's task."""
        self._lock = threading.Lock()
        self._held: dict[tuple[str, str], bool] = {}  # (client, key) -> repeating
        # Movement keys pressed since the last step, each with whether Shift was held as it
        # went down (a quick Shift+key may be released before the step is taken).
        self._taps: dict[str, bool] = {}
        self._gripper_pending = False
        self.gripper = controls.open

    def begin(self, gripper: float) -> None:
        """Start a segment: keys pressed before it do nothing; the gripper keeps ``gripper``
        (as the open or close command)."""
        with self._lock:
            self._held.clear()
            self._taps.clear()
            self._gripper_pending = False
            self.gripper = self.controls.command(gripper)

    def key(self, client: str, key: str, down: bool, held: bool = False) -> None:
        """A key went down or up on the page of ``client``; ``held``: a key that went down
        earlier has stayed down :data:`REPEAT_DELAY_S` on the page, and a movement key then
        steps at every control step until it goes up. A ``held`` for a key not down (it
        went down before this segment began) does nothing.

        Raises:
            TeleopError: ``key`` is not a teleop key.
        """
        binding = self.controls.keymap.get(key)
        if binding is None:
            raise _unknown(key, self.controls)
        with self._lock:
            if not down:
                self._held.pop((client, key), None)
                return
            if (client, key) in self._held:
                if held:
                    self._held[(client, key)] = binding.move is not None
                return  # otherwise a repeated down of a held key: not a new press
            if held:
                return
            self._held[(client, key)] = False
            if binding.move is not None:
                self._taps[key] = self._taps.get(key, False) or self._fine_held()
            elif binding.gripper is not None:
                self.gripper = binding.gripper
                self._gripper_pending = True

    def release(self, client: str) -> list[str]:
        """Let go of every key ``client`` holds (its websocket is gone); returns them."""
        with self._lock:
            mine = [k for c, k in self._held if c == client]
            for k in mine:
                del self._held[(client, k)]
            return mine

    def action(self, state: np.ndarray) -> np.ndarray | None:
        """This step's action, or ``None`` when no key asks for a step."""
        with self._lock:
            repeating = {k for (_, k), rep in self._held.items() if rep}
            move = set(self._taps) | repeating
            if not move and not self._gripper_pending:
                return None
            fine = self._fine_held() or any(self._taps.values())
            self._taps.clear()
            self._gripper_pending = False
            return self.controls.action(move, fine, self.gripper)

    def _fine_held(self) -> bool:
        return any(self.controls.keymap[k].fine for _, k in self._held)

    def on_alarm(self, request_takeover: Callable[[str], None]) -> None:
        """A person answers an alarm from the page; nothing to do here."""


class ScriptedTeleop:
    """The task's scripted expert as a teleop source: it answers every takeover request and
    acts until the task is solved or its step budget runs out."""

    name = "scripted expert"
    source = "active"
    """What aril's loops call an expert takeover at an alarm."""
    takes_keys = False

    def __init__(self, task: str, controls: Controls | None = None) -> None:
        self._expert = make_expert(task)
        self.controls = task_controls(task) if controls is None else controls
        """The task's keymap and gripper commands (the page lists the keys; the status
        line tells open from closed with them)."""
        self.gripper = self.controls.open

    def begin(self, gripper: float) -> None:
        """Start a segment (the expert needs no state of its own)."""
        self.gripper = gripper

    def key(self, client: str, key: str, down: bool, held: bool = False) -> None:
        """Keys are not taken while the scripted expert teleoperates."""
        if key not in self.controls.keymap:
            raise _unknown(key, self.controls)
        raise TeleopError(f"{key!r}: the scripted expert teleoperates this session, not the keys")

    def release(self, client: str) -> list[str]:
        """No keys are ever held."""
        return []

    def action(self, state: np.ndarray) -> np.ndarray:
        """The expert's action in ``state``."""
        a = np.asarray(self._expert(state), dtype=np.float64)
        self.gripper = self.controls.command(float(a[3]))
        return a

    def on_alarm(self, request_takeover: Callable[[str], None]) -> None:
        """Answer the alarm the way the page does: ask for the takeover."""
        request_takeover(self.name)


Teleop = KeyTeleop | ScriptedTeleop


def make_teleop(kind: str, task: str) -> Teleop:
    """``human`` (the page's keys) or ``scripted`` (the task's expert), with the task's
    controls (:func:`task_controls`)."""
    if kind == "human":
        return KeyTeleop(task_controls(task))
    if kind == "scripted":
        return ScriptedTeleop(task, task_controls(task))
    raise ValueError(f"unknown --expert {kind!r}; valid: human, scripted")


__all__ = [
    "CLOSE",
    "COMMAND_KEYS",
    "FETCH_CONTROLS",
    "FINE_SPEED",
    "FINE_STEP_M",
    "KEYMAP",
    "MOVE_SPEED",
    "MOVE_STEP_M",
    "OPEN",
    "REPEAT_DELAY_S",
    "Controls",
    "KeyBinding",
    "KeyTeleop",
    "ScriptedTeleop",
    "Teleop",
    "TeleopError",
    "key_action",
    "make_controls",
    "make_keymap",
    "make_teleop",
    "task_controls",
]
