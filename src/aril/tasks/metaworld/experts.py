"""Meta-World's scripted policies as aril experts: flat state -> action in [-1, 1].

An aril expert must be able to take over from any state a learner leaves. Meta-World's
policies are functions of the observation alone, but three of them get stuck in states that a
takeover produces and a start from reset rarely does (``scripts/metaworld_expert_stats.py``
measures both); with ``recover=True`` (the default) a small rule handles each:

- ``push-v3``, ``pick-place-v3``: fingers already closed above the puck (a disturbance
  closed them) cannot straddle it, and the policy's descent ends with them resting on top.
  While more than 5 cm above the puck with the gripper less than 0.75 open (never so from
  reset: there the descents stay above 0.78 and 0.94 open), the expert opens the gripper
  and holds its height. Starts from reset are unchanged.
- ``door-open-v3``: a hand that reaches the handle's height on its far (-x) side pushes the
  closed door against its stop. While the door is closed and the hand is near the handle on
  that side and low, the expert goes above the handle's front edge first (the policy's own
  first waypoint). This also fires from reset, where it removes the policy's few failures.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable

import metaworld.policies as mw_policies
import numpy as np

from aril.tasks.metaworld.specs import STATE_DIM, get_spec

Expert = Callable[[np.ndarray], np.ndarray]

REOPEN_GRIPPER = 0.75
"""push, pick-place: below this opening (state index 3) a descending gripper is reopened..."""
REOPEN_ABOVE = 0.05
"""... while the hand is more than this (m) above the puck."""

DOOR_CLOSED_QUAT = (0.6907585, -0.15062095, 0.69087866, 0.15117107)
"""door-open: the handle's quaternion with the door closed (the same for every instance)."""
DOOR_CLOSED_ANGLE = 0.05
"""door-open: the door counts as closed below this angle (rad) from the closed pose."""


def _reopen_above_puck(state: np.ndarray, action: np.ndarray, puck_low: bool) -> np.ndarray:
    # The policies' descent: within 2 cm (x, y) of the puck (with their -5 mm x offset), and
    # for pick-place the puck still on the table; the rule keeps out of the last 5 cm, where
    # the fingers normally close round the puck.
    hx, hy, hz, grip, px, py, pz = state[:7].tolist()
    px -= 0.005
    above = math.hypot(hx - px, hy - py) <= 0.02 and hz - pz > REOPEN_ABOVE
    if above and grip < REOPEN_GRIPPER and (pz < 0.04 or not puck_low):
        return np.array([action[0], action[1], 0.0, -1.0])
    return action


def _push_recover(state: np.ndarray, action: np.ndarray) -> np.ndarray:
    return _reopen_above_puck(state, action, puck_low=False)


def _pick_place_recover(state: np.ndarray, action: np.ndarray) -> np.ndarray:
    return _reopen_above_puck(state, action, puck_low=True)


def _door_recover(state: np.ndarray, action: np.ndarray) -> np.ndarray:
    hx, hy, hz, _, dx, dy, dz = state[:7].tolist()
    dx -= 0.05  # the policy's handle point
    q = state[7:11].tolist()
    cos_half = abs(sum(a * b for a, b in zip(q, DOOR_CLOSED_QUAT, strict=True)))
    closed = 2.0 * math.acos(min(1.0, cos_half)) < DOOR_CLOSED_ANGLE
    near = math.hypot(hx - dx, hy - dy) <= 0.12
    if closed and near and hx < dx and hz < dz + 0.08:
        # The policy's first waypoint (above the front edge), with its gain and grip.
        target = (dx + 0.06, dy + 0.02, dz + 0.2)
        move = [25.0 * (t - h) for t, h in zip(target, (hx, hy, hz), strict=True)]
        return np.clip(np.array([*move, 1.0]), -1.0, 1.0)
    return action


_RECOVER: dict[str, Callable[[np.ndarray, np.ndarray], np.ndarray]] = {
    "mw_push": _push_recover,
    "mw_pick_place": _pick_place_recover,
    "mw_door_open": _door_recover,
}


def make_expert(task: str, recover: bool = True) -> Expert:
    """The scripted expert of a Meta-World task.

    Around Meta-World's policy: each call passes it a fresh copy of the state (door-open and
    button-press write into the array they are given); its action, unclipped (up to about 11
    in magnitude), is returned clipped to [-1, 1], the action the env applies; the warning
    ``metaworld.policies.policy.move`` issues on large responses is silenced.

    Args:
        task: aril name (``mw_push``) or Meta-World name (``push-v3``).
        recover: add the takeover recoveries of the module docstring (push, pick-place,
            door-open);
            ``False`` gives Meta-World's policy alone.

    Returns:
        ``expert(state) -> action``, a float64 array of shape ``(4,)`` in [-1, 1].
    """
    spec = get_spec(task)
    policy = getattr(mw_policies, spec.policy)()
    fix = _RECOVER.get(spec.name) if recover else None

    def expert(state: np.ndarray) -> np.ndarray:
        s = np.array(state, dtype=np.float64)  # a copy: the policy may modify it
        if s.shape != (STATE_DIM,):
            raise ValueError(f"{spec.name} expert: state must have shape (39,), got {s.shape}")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            a = policy.get_action(s.copy())
        a = np.clip(np.asarray(a, dtype=np.float64), -1.0, 1.0)
        return a if fix is None else fix(s, a)

    expert.__name__ = f"{spec.name}_expert"
    expert.__qualname__ = expert.__name__
    return expert
