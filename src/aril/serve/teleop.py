"""Teleop sources: where the actions of a takeover come from.

A session asks its teleop source for one action per control step of a human segment. Two
sources share that interface, so that the page's keys and the scripted expert drive the very
same session code:

- :class:`KeyTeleop`: the keys held on the page (sent over the websocket);
- :class:`ScriptedTeleop`: ``aril.tasks.make_expert(task)``, which also answers every
  takeover request by itself, so the whole loop runs unattended.

Keys. Movement keys move the gripper by :data:`MOVE_SPEED` action units a step (the Fetch
env moves 0.05 m per unit), :data:`FINE_SPEED` with Shift held. A tap (a key released within
:data:`REPEAT_DELAY_S`) moves exactly one step, whatever the timing of the control loop; a
key held longer keeps stepping at the control rate, like a keyboard's auto-repeat. Space
opens and G closes the gripper; the gripper keeps that command on every later step (the Fetch
fingers are position-controlled relative to where they are, so a zero command would let go
of a cube). No key, no step: the simulation waits for the person.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from aril.tasks import make_expert

MOVE_SPEED = 0.3
"""Action units per step of a movement key (1.5 cm a step)."""

FINE_SPEED = 0.1
"""Action units per step with Shift held (5 mm a step)."""

REPEAT_DELAY_S = 0.15
"""A movement key held longer than this keeps stepping; a shorter tap is one step."""

OPEN, CLOSE = 1.0, -1.0
"""Gripper commands (the Fetch action's last number)."""


@dataclass(frozen=True)
class KeyBinding:
    """What one key does."""

    label: str
    """Shown on the page."""
    move: tuple[float, float, float] | None = None
    """Unit direction in world x, y, z (``None``: not a movement key)."""
    gripper: float | None = None
    """Gripper command it sets (:data:`OPEN` or :data:`CLOSE`)."""
    fine: bool = False
    """The fine-speed modifier."""


# The camera looks at the table from the far side, facing the robot (see
# session.CAMERA): screen up is world -x (towards the robot), screen right is world +y.
KEYMAP: dict[str, KeyBinding] = {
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
    " ": KeyBinding("open the gripper", gripper=OPEN),
    "g": KeyBinding("close the gripper", gripper=CLOSE),
    "Shift": KeyBinding("hold for fine moves", fine=True),
}
"""Teleop keys by ``KeyboardEvent.key`` (letters lower-case)."""

COMMAND_KEYS: dict[str, tuple[str, str]] = {
    "t": ("takeover", "take over from the robot"),
    "Enter": ("done", "done: hand back to the robot (or end the episode)"),
}
"""Keys the page turns into commands: key -> (message type, label)."""


class TeleopError(ValueError):
    """A key the teleop source cannot take; the message says why, in one line."""


def key_action(move_keys: set[str], fine: bool, gripper: float) -> np.ndarray:
    """The Fetch action of the movement keys ``move_keys`` with gripper command ``gripper``.

    Opposite keys cancel; the direction is clipped per axis to [-1, 1] before scaling.
    """
    v = np.zeros(3)
    for k in move_keys:
        v += KEYMAP[k].move  # type: ignore[arg-type]
    v = np.clip(v, -1.0, 1.0) * (FINE_SPEED if fine else MOVE_SPEED)
    return np.array([*v, gripper])


class KeyTeleop:
    """Actions from the keys pressed on the page (thread-safe: keys arrive on the server's
    event loop, actions are read by the control loop)."""

    name = "keys"
    source = "human"
    takes_keys = True

    def __init__(self, clock: Callable[[], float]) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self._held: dict[tuple[str, str], float] = {}  # (client, key) -> time pressed
        # Movement keys pressed since the last step, each with whether Shift was held as it
        # went down (a quick Shift+key may be released before the step is taken).
        self._taps: dict[str, bool] = {}
        self._gripper_pending = False
        self.gripper = OPEN

    def begin(self, gripper: float) -> None:
        """Start a segment: keys pressed before it do nothing; the gripper keeps ``gripper``."""
        with self._lock:
            self._held.clear()
            self._taps.clear()
            self._gripper_pending = False
            self.gripper = OPEN if gripper >= 0 else CLOSE

    def key(self, client: str, key: str, down: bool) -> None:
        """A key went down or up on the page of ``client``.

        Raises:
            TeleopError: ``key`` is not a teleop key.
        """
        binding = KEYMAP.get(key)
        if binding is None:
            raise TeleopError(f"unknown key {key!r} (teleop keys: {', '.join(map(repr, KEYMAP))})")
        with self._lock:
            if not down:
                self._held.pop((client, key), None)
                return
            if (client, key) in self._held:
                return  # the keyboard's own auto-repeat of a held key: not a new press
            self._held[(client, key)] = self._clock()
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
        now = self._clock()
        with self._lock:
            repeating = {
                k
                for (_, k), t in self._held.items()
                if KEYMAP[k].move is not None and now - t >= REPEAT_DELAY_S
            }
            move = set(self._taps) | repeating
            if not move and not self._gripper_pending:
                return None
            fine = self._fine_held() or any(self._taps.values())
            self._taps.clear()
            self._gripper_pending = False
            return key_action(move, fine, self.gripper)

    def _fine_held(self) -> bool:
        return any(KEYMAP[k].fine for _, k in self._held)

    def on_alarm(self, request_takeover: Callable[[str], None]) -> None:
        """A person answers an alarm from the page; nothing to do here."""


class ScriptedTeleop:
    """The task's scripted expert as a teleop source: it answers every takeover request and
    acts until the task is solved or its step budget runs out."""

    name = "scripted expert"
    source = "active"
    """What aril's loops call an expert takeover at an alarm."""
    takes_keys = False

    def __init__(self, task: str) -> None:
        self._expert = make_expert(task)
        self.gripper = OPEN

    def begin(self, gripper: float) -> None:
        """Start a segment (the expert needs no state of its own)."""
        self.gripper = gripper

    def key(self, client: str, key: str, down: bool) -> None:
        """Keys are not taken while the scripted expert teleoperates."""
        if key not in KEYMAP:
            raise TeleopError(f"unknown key {key!r} (teleop keys: {', '.join(map(repr, KEYMAP))})")
        raise TeleopError(f"{key!r}: the scripted expert teleoperates this session, not the keys")

    def release(self, client: str) -> list[str]:
        """No keys are ever held."""
        return []

    def action(self, state: np.ndarray) -> np.ndarray:
        """The expert's action in ``state``."""
        a = np.asarray(self._expert(state), dtype=np.float64)
        self.gripper = OPEN if a[3] >= 0 else CLOSE
        return a

    def on_alarm(self, request_takeover: Callable[[str], None]) -> None:
        """Answer the alarm the way the page does: ask for the takeover."""
        request_takeover(self.name)


Teleop = KeyTeleop | ScriptedTeleop


def make_teleop(kind: str, task: str, clock: Callable[[], float]) -> Teleop:
    """``human`` (the page's keys) or ``scripted`` (the task's expert)."""
    if kind == "human":
        return KeyTeleop(clock)
    if kind == "scripted":
        return ScriptedTeleop(task)
    raise ValueError(f"unknown --expert {kind!r}; valid: human, scripted")


__all__ = [
    "COMMAND_KEYS",
    "FINE_SPEED",
    "KEYMAP",
    "MOVE_SPEED",
    "REPEAT_DELAY_S",
    "KeyBinding",
    "KeyTeleop",
    "ScriptedTeleop",
    "Teleop",
    "TeleopError",
    "key_action",
    "make_teleop",
]
