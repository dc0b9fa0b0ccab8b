"""State-feedback experts for the robosuite Panda tasks: flat state -> action in [-1, 1].

Each expert is a stateless phase machine: every call reads the phase from the current flat
state alone (where the object is against the gripper, the fingers' opening, the gripper
ramp), so it can take over from any state a learner leaves. The phases, in order of priority:

- **release / done** (Stack, Can): the object rests where it must; open, then rise.
- **hold**: the object sits between closed fingers (the ramp fully closed, the fingers
  stopped on it, not shut): carry it (Lift: up; Stack: above cube B, then down onto it; Can:
  up to the carry height, over the place point, down into the bin).
- **close**: the gripper is round the object, or was closing round it (the ramp rising and
  the object still near): close, holding position. The ramp hysteresis keeps a closing grasp
  closing while the fingers nudge the object.
- **descend**: above the object, yaw aligned, fingers open: go down to the grasp height.
- **approach**: otherwise: rise first if low and off to the side (so as not to sweep the
  object away), then go above the object with the fingers opening.

Orientation. The hand is held pointing down, its yaw turned to the cube's nearest face
(Lift, Stack: the cubes' yaw is drawn at random; a quarter-turn symmetry keeps the turn within
45 degrees) or to the start yaw (Can, a cylinder). Every step corrects the whole rotation
error, so a wrist tilted by a disturbance comes back.

Actions are robosuite's OSC_POSE deltas in the robot base frame (world-aligned for these
scenes): 0.05 m and 0.5 rad per unit, clipped to [-1, 1], and the gripper (-1 open, +1 close).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from aril.tasks.robosuite.specs import EEF_POS, EEF_QUAT, GRIPPER_QPOS, RobosuiteSpec, get_spec

Expert = Callable[[np.ndarray], np.ndarray]

POS_GAIN = 1.0
"""Fraction of the position error each step's OSC target covers (before the 5 cm clip)."""
ROT_GAIN = 1.0
"""Fraction of the rotation error each step's OSC target covers (before the 0.5 rad clip)."""
MOVE_UNIT = 0.05
"""Metres per action unit (robosuite's OSC output limit)."""
ROT_UNIT = 0.5
"""Radians per action unit."""
SMALL_ERROR = 0.01
"""Position errors (m) up to this size get a second push (:func:`move_action`)."""

OPEN, CLOSE = -1.0, 1.0

XY_TOL = 0.012
"""Horizontal distance (m) from the grasp point within which the gripper descends and closes
(the open fingers leave about 2 cm either side of a cube)."""
YAW_TOL = 0.1
"""Yaw error (rad) within which the gripper descends and closes."""
CLOSE_ABOVE = 0.02
"""Height (m) above the grasp point at which the descending gripper starts closing."""
NEIGHBOUR_NEAR = 0.12
"""Stack: cube B within this distance (m) of cube A turns the grasp's fingers away from it."""
NEIGHBOUR_MARGIN = 0.3
"""Stack: how much more (cosine) the nearest faces' finger axis must point at cube B than the
other faces' before the grasp turns to those (a margin, so the choice does not flip)."""
HOLD_RAMP = 0.6
"""The gripper ramp from which closed fingers on the object count as holding it (the ramp
rises 0.2 a step; the fingers squeeze harder as it rises)."""

# The hand pointing down with zero yaw (the Panda's start: its x axis along world x, the
# fingers closing along world y): hand frame = diag(1, -1, -1) in world coordinates.
_DOWN = np.diag([1.0, -1.0, -1.0])


# --- rotation helpers (quaternions are robosuite's x y z w) ---------------------------------------


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = (float(v) for v in q)
    n = x * x + y * y + z * z + w * w
    s = 2.0 / n if n > 0 else 0.0
    return np.array(
        [
            [1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
            [s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)],
            [s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)],
        ]
    )


def rotvec(r: np.ndarray) -> np.ndarray:
    """Axis-angle vector of a rotation matrix (angle in [0, pi])."""
    tr = float(r[0, 0] + r[1, 1] + r[2, 2])
    # Quaternion from the matrix (Shepperd's branch on the largest component), then the log.
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x = 0.25 * s, (r[2, 1] - r[1, 2]) / s
        y, z = (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        w, x = (r[2, 1] - r[1, 2]) / s, 0.25 * s
        y, z = (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        w, x = (r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s
        y, z = 0.25 * s, (r[1, 2] + r[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        w, x = (r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s
        y, z = (r[1, 2] + r[2, 1]) / s, 0.25 * s
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    v = math.sqrt(x * x + y * y + z * z)
    if v < 1e-12:
        return np.zeros(3)
    angle = 2.0 * math.atan2(v, w)
    return np.array([x, y, z]) * (angle / v)


def yaw_of(r: np.ndarray) -> float:
    """Yaw (about world z) of a frame's x axis."""
    return math.atan2(r[1, 0], r[0, 0])


def quarter_wrap(angle: float) -> float:
    """``angle`` moved by multiples of pi/2 into [-pi/4, pi/4) (a cube's yaw symmetry)."""
    q = math.pi / 2
    return (angle + q / 2) % q - q / 2


def _rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_action(hand_quat: np.ndarray, yaw: float) -> np.ndarray:
    """The rotation part of an action that turns the hand toward pointing down at ``yaw``."""
    current = quat_to_mat(hand_quat)
    target = _rz(yaw) @ _DOWN
    err = rotvec(target @ current.T)  # world frame, what the OSC's delta rotation takes
    return np.clip(ROT_GAIN * err / ROT_UNIT, -1.0, 1.0)


def move_action(eef: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The position part of an action toward ``target``.

    The OSC stops short of its target by several millimetres when its nullspace pull toward
    the start joints opposes the move (after a disturbance has bent the arm), and a stateless
    expert has no integral term: errors under :data:`SMALL_ERROR` are pushed once more.
    """
    err = np.asarray(target) - eef
    push = err + np.clip(err, -SMALL_ERROR, SMALL_ERROR)
    return np.clip(POS_GAIN * push / MOVE_UNIT, -1.0, 1.0)


def _action(eef, target, rot, grip: float) -> np.ndarray:
    return np.concatenate([move_action(eef, target), rot, [grip]])


# --- the grasp, shared by the three tasks ---------------------------------------------------


class _Grasp:
    """The approach-descend-close part of an expert, for one object.

    Args:
        approach: height (m) above the grasp point the approach goes to.
        grasp_dz: the end effector's grasp height relative to the object's centre.
        min_width: a finger opening (m, sum of both fingers) below which the fingers are shut
            on nothing.
        max_width: an opening above which the fingers hold nothing (still open).
    """

    def __init__(
        self, approach: float, grasp_dz: float, min_width: float, max_width: float
    ) -> None:
        self.approach, self.grasp_dz = approach, grasp_dz
        self.min_width, self.max_width = min_width, max_width

    def holding(self, eef: np.ndarray, obj: np.ndarray, ramp: float, width: float) -> bool:
        """The object between closing fingers (the ramp past :data:`HOLD_RAMP`), the fingers
        stopped on it, not shut."""
        d = obj - eef
        near = math.hypot(d[0], d[1]) < 0.02 and abs(d[2] + self.grasp_dz) < 0.025
        return near and ramp >= HOLD_RAMP and self.min_width < width < self.max_width

    def act(
        self, eef: np.ndarray, obj: np.ndarray, rot: np.ndarray, yaw_err: float, ramp: float
    ) -> np.ndarray:
        """Approach, descend or close (the caller handles holding)."""
        grasp = obj + np.array([0.0, 0.0, self.grasp_dz])
        d = grasp - eef
        dxy, dz = math.hypot(d[0], d[1]), d[2]
        # Close: round the object, or closing round it (the ramp above open, the object near).
        # The fingers take about five steps to reach the object: closing starts in the
        # descent's last CLOSE_ABOVE metres.
        if dxy < XY_TOL and -CLOSE_ABOVE < dz < 0.01 and abs(yaw_err) < YAW_TOL:
            return _action(eef, grasp, rot, CLOSE)
        if ramp > -0.95 and dxy < 0.02 and -CLOSE_ABOVE - 0.005 < dz < 0.02:
            return _action(eef, grasp, rot, CLOSE)
        above = grasp + np.array([0.0, 0.0, self.approach])
        # Descend: over the object, aligned and open.
        if dxy < XY_TOL and abs(yaw_err) < YAW_TOL and dz < self.approach + 0.02:
            if ramp <= -0.99:
                return _action(eef, grasp, rot, OPEN)
            return _action(eef, np.array([grasp[0], grasp[1], eef[2]]), rot, OPEN)
        # Approach: rise first when low and off to the side, so as not to sweep the object.
        if eef[2] < grasp[2] + self.approach * 0.6 and dxy > 0.015:
            return _action(eef, np.array([eef[0], eef[1], above[2]]), rot, OPEN)
        return _action(eef, above, rot, OPEN)


def _parts(s: np.ndarray, spec: RobosuiteSpec) -> tuple[np.ndarray, np.ndarray, float, float]:
    eef = s[EEF_POS : EEF_POS + 3]
    hand_q = s[EEF_QUAT : EEF_QUAT + 4]
    width = float(s[GRIPPER_QPOS] - s[GRIPPER_QPOS + 1])
    ramp = float(s[spec.ramp_index])
    return eef, hand_q, width, ramp


def hand_yaw(hand_q: np.ndarray) -> float:
    """The hand's yaw in the pointing-down convention (0 at the Panda's start)."""
    return yaw_of(quat_to_mat(hand_q) @ _DOWN)


def _finger_axis(yaw: float) -> tuple[float, float]:
    """The (x, y) direction the fingers close along, for a hand pointing down at ``yaw``."""
    return math.sin(yaw), -math.cos(yaw)


def _yaws(
    hand_q: np.ndarray,
    obj_q: np.ndarray | None,
    obj: np.ndarray | None = None,
    neighbour: np.ndarray | None = None,
) -> tuple[float, float]:
    """The yaw target and the hand's error from it.

    For a cube, the face nearest the hand's current yaw (not nearest zero: a cube near 45
    degrees would flip the target between +45 and -45 from one step to the next); kept within
    90 degrees of the start yaw, away from the wrist's joint limits. With a ``neighbour``
    object within :data:`NEIGHBOUR_NEAR` of ``obj``, the other pair of faces when that turns
    the fingers clearly away from it (an open finger would land on it). For the can, 0.
    """
    hand = hand_yaw(hand_q)
    if obj_q is None:
        target = 0.0
    else:
        cube = yaw_of(quat_to_mat(obj_q))
        target = hand + quarter_wrap(cube - hand)
        if abs(target) > math.pi / 2:
            target = quarter_wrap(cube)
        if obj is not None and neighbour is not None:
            dx, dy = float(neighbour[0] - obj[0]), float(neighbour[1] - obj[1])
            dist = math.hypot(dx, dy)
            if 1e-9 < dist < NEIGHBOUR_NEAR:
                other = target - math.copysign(math.pi / 2, target)  # stays within 90 degrees

                def toward(yaw: float) -> float:
                    fx, fy = _finger_axis(yaw)
                    return abs(fx * dx + fy * dy) / dist

                if toward(target) - toward(other) > NEIGHBOUR_MARGIN:
                    target = other
    err = (target - hand + math.pi) % (2 * math.pi) - math.pi
    return target, err


# --- the three experts -----------------------------------------------------------------------


LIFT_HEIGHT = 0.10
"""Lift: how far above the goal height (table + 0.04) the expert raises the cube."""


def lift_expert(spec: RobosuiteSpec) -> Expert:
    """Pick the cube up and raise it."""
    i_pos, i_quat = spec.obs_index("cube_pos"), spec.obs_index("cube_quat")
    grasp = _Grasp(approach=0.05, grasp_dz=0.0, min_width=0.03, max_width=0.05)
    goal = spec.state_dim - 3

    def expert(s: np.ndarray) -> np.ndarray:
        eef, hand_q, width, ramp = _parts(s, spec)
        cube, cube_q = s[i_pos : i_pos + 3], s[i_quat : i_quat + 4]
        yaw, yaw_err = _yaws(hand_q, cube_q)
        rot = rotation_action(hand_q, yaw)
        if grasp.holding(eef, cube, ramp, width):
            # Held: keep the yaw (the cube turns with the hand), only point down.
            rot = rotation_action(hand_q, hand_yaw(hand_q))
            target = np.array([eef[0], eef[1], s[goal + 2] + LIFT_HEIGHT])
            return _action(eef, target, rot, CLOSE)
        return grasp.act(eef, cube, rot, yaw_err, ramp)

    return expert


STACK_CLEARANCE = 0.04
"""Stack: how far above its stacked height cube A is carried before it goes down."""
STACK_RELEASE = 0.008
"""Stack: cube A is let go this close (m) above its stacked height."""


def stack_expert(spec: RobosuiteSpec) -> Expert:
    """Pick cube A up, carry it above cube B, put it down on B, let go and rise."""
    i_a, i_aq = spec.obs_index("cubeA_pos"), spec.obs_index("cubeA_quat")
    i_b = spec.obs_index("cubeB_pos")
    # Higher than Lift's: an open hand turning its yaw at Lift's height sweeps cube B aside.
    grasp = _Grasp(approach=0.08, grasp_dz=0.0, min_width=0.03, max_width=0.05)
    stacked_dz = 0.045  # cube A's centre above cube B's, stacked (half-sizes 0.02 + 0.025)

    def expert(s: np.ndarray) -> np.ndarray:
        eef, hand_q, width, ramp = _parts(s, spec)
        a, a_q, b = s[i_a : i_a + 3], s[i_aq : i_aq + 4], s[i_b : i_b + 3]
        ab = a - b
        # The fingers turn away from B only while A is on the table beside it.
        yaw, yaw_err = _yaws(hand_q, a_q, a, b if ab[2] < 0.01 else None)
        rot = rotation_action(hand_q, yaw)
        hdist = math.hypot(ab[0], ab[1])
        over_b = hdist < 0.015 and 0.0 < ab[2] - stacked_dz < STACK_RELEASE
        # Release: A on (or just above) B: open, keeping the yaw; rise once the fingers are open.
        if over_b:
            rot = rotation_action(hand_q, hand_yaw(hand_q))
            target = eef + np.array([0.0, 0.0, 0.05 if ramp < -0.5 else 0.0])
            return _action(eef, target, rot, OPEN)
        if grasp.holding(eef, a, ramp, width):
            rot = rotation_action(hand_q, hand_yaw(hand_q))
            carry = b[2] + stacked_dz + STACK_CLEARANCE
            offset = eef - a  # where the hand is against the cube it holds
            if hdist <= XY_TOL:
                # Over B: down onto it.
                target = np.array([b[0], b[1], b[2] + stacked_dz + STACK_RELEASE * 0.5]) + offset
            elif hdist <= 0.03 and a[2] > b[2] + stacked_dz:
                # Nearly over B and above it: correct sideways at this height (going back
                # up for a few millimetres would never end).
                target = np.array([b[0], b[1], a[2]]) + offset
            elif a[2] < carry - 0.02:
                # Up first: moving sideways low would knock cube B.
                target = np.array([eef[0], eef[1], carry + offset[2]])
            else:
                target = np.array([b[0], b[1], carry]) + offset
            return _action(eef, target, rot, CLOSE)
        return grasp.act(eef, a, rot, yaw_err, ramp)

    return expert


CAN_PLACE = (0.14, 0.34)
"""Can: where (x, y) the expert lowers the can: inside the can's quadrant of bin 2 (x 0.1 to
0.295, y 0.28 to 0.525) in the part the Panda reaches easily, not the quadrant's centre."""
CAN_CARRY_Z = 1.0
"""Can: the can's centre height while carried over the bins' walls (their tops are at 0.9 m; the
can's half-height is 0.04 m)."""
CAN_RELEASE_Z = 0.90
"""Can: the can is let go once its centre is below this height over the place point."""


def can_expert(spec: RobosuiteSpec) -> Expert:
    """Pick the can up, carry it over bin 2, lower it and let go, then rise clear."""
    i_pos = spec.obs_index("Can_pos")
    grasp = _Grasp(approach=0.07, grasp_dz=0.01, min_width=0.035, max_width=0.065)
    place = np.array(CAN_PLACE)

    def expert(s: np.ndarray) -> np.ndarray:
        eef, hand_q, width, ramp = _parts(s, spec)
        can = s[i_pos : i_pos + 3]
        yaw, yaw_err = _yaws(hand_q, None)
        rot = rotation_action(hand_q, yaw)
        to_place = math.hypot(can[0] - place[0], can[1] - place[1])
        # Release: the can low over the place point: open; rise once the fingers are open.
        if to_place < 0.03 and can[2] < CAN_RELEASE_Z:
            rot = rotation_action(hand_q, hand_yaw(hand_q))
            target = eef + np.array([0.0, 0.0, 0.06 if ramp < -0.5 else 0.0])
            return _action(eef, target, rot, OPEN)
        if grasp.holding(eef, can, ramp, width):
            rot = rotation_action(hand_q, hand_yaw(hand_q))
            offset = eef - can
            if to_place <= XY_TOL:
                # Over the place point: down into the bin.
                target = np.array([place[0], place[1], CAN_RELEASE_Z - 0.03]) + offset
            elif to_place <= 0.04 and can[2] > CAN_RELEASE_Z:
                # Nearly there: correct sideways at this height.
                target = np.array([place[0], place[1], can[2]]) + offset
            elif can[2] < CAN_CARRY_Z - 0.03:
                # Up first, over the bins' walls.
                target = np.array([eef[0], eef[1], CAN_CARRY_Z + offset[2]])
            else:
                target = np.array([place[0], place[1], CAN_CARRY_Z]) + offset
            return _action(eef, target, rot, CLOSE)
        return grasp.act(eef, can, rot, yaw_err, ramp)

    return expert


_BUILDERS: dict[str, Callable[[RobosuiteSpec], Expert]] = {
    "rs_lift": lift_expert,
    "rs_stack": stack_expert,
    "rs_can": can_expert,
}


def make_expert(task: str) -> Expert:
    """The scripted expert of a robosuite task.

    Args:
        task: aril name (``rs_lift``) or robosuite name (``Lift``).

    Returns:
        ``expert(state) -> action``, a float64 array of shape ``(7,)`` in [-1, 1].
    """
    spec = get_spec(task)
    inner = _BUILDERS[spec.name](spec)
    dim = spec.state_dim

    def expert(state: np.ndarray) -> np.ndarray:
        s = np.asarray(state, dtype=np.float64)
        if s.shape != (dim,):
            raise ValueError(f"{spec.name} expert: state must have shape ({dim},), got {s.shape}")
        return np.clip(inner(s), -1.0, 1.0)

    expert.__name__ = f"{spec.name}_expert"
    expert.__qualname__ = expert.__name__
    return expert
