"""Scripted experts: state-feedback controllers that can take over from any state.

Each expert maps the current flat state (which includes the goal) to an action, with no time
index and no memory: every decision (approach, descend, grasp, carry, release) is re-derived
from where the gripper, the fingers and the cubes are *now*. That is what lets an expert take
over halfway, from whatever state a learner left it in, including a cube held or dropped.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from aril.tasks.fetch.layout import TABLE_CUBE_Z

Expert = Callable[[np.ndarray], np.ndarray]
"""An expert: flat state ``(state_dim,)`` -> action ``(4,)`` in [-1, 1]."""

PICK_GAIN = 15.0
"""``pick_and_place``: proportional gain from position error (m) to action (the env moves
0.05 m per action unit)."""

STACK_GAIN = 40.0
"""``stack2``: a stiffer gain. Stacking needs 1 cm alignment four times per episode; the
stiffer loop corrects a cloned policy's small action errors before they add up. On the
validation stream a policy cloned from 200 demonstrations solved 0.533 of 60 validation
instances at gain 40 and 0.244 at gain 15 (3 seeds, 40 better on each), while on
``pick_and_place`` gain 15 clones better (N=60, 5 seeds x 100: 0.834 vs 0.736 at gain 40,
15 better on each): ``aril validate-choices --check stack2_expert_gain --check
pick_expert_gain``. Above about 60 the expert itself starts to oscillate."""

ALIGN_XY = 0.008
"""Horizontal error (m) under which the gripper descends all the way onto its cube."""

FUNNEL_XY = 0.03
"""Horizontal error (m) over which the descent height blends from the travel height down
to the cube (and, carrying, from the carry height down to the spot). A funnel rather than a
step keeps the action a continuous function of the state: easier to imitate, and forgiving
of a learner that is a little off the expert's path."""

GRASP_XY = 0.012
"""Horizontal error (m) within which the gripper may close on its cube (the open fingers
leave 2.5 cm either side of a 5 cm cube)."""

LIFT_RAMP = 0.03
"""Height (m) over which a lifted cube's sideways speed ramps up from zero."""

APPROACH_DZ = 0.07
"""Height (m) above a cube's centre from which the gripper descends onto it."""

GRASP_DZ = 0.008
"""Height error (m) at which the gripper is low enough to close on a cube."""

HELD_REL = 0.02
"""A cube is held when its centre is within this (m) of the grip site, per axis..."""

HELD_WIDTH = (0.03, 0.075)
"""...and the summed finger opening (m) lies in this range: closed on a 5 cm cube (about
0.048; up to 0.071 for a cube turned 45 degrees), not fully open (0.1) nor closed on air (0)."""

OPEN_WIDTH = 0.085
"""Summed finger opening (m) that counts as open enough to descend over a cube."""

CARRY_CLEARANCE = 0.035
"""While carrying a cube towards a spot on the table or on the other cube, keep it at least
this much (m) above the spot until it is horizontally aligned over it..."""

CARRY_HEIGHT = 0.075
"""...and at least this much (m) above table height, so that it passes over the other cube
(whose top is 0.025 m above table height) instead of sweeping into it."""

PLACE_TOL = (0.008, 0.008)
"""(horizontal, vertical) error (m) at which a carried cube counts as placed and is released."""

ON_TABLE_DZ = 0.01
"""A cube whose centre is within this (m) of table height rests on the table."""

AT_GOAL_XY = 0.02
"""Stacking: a cube on the table within this (m) of the goal counts as placed at the goal."""

ON_TOP_XY, ON_TOP_DZ = 0.02, 0.01
"""Stacking: horizontal offset and height error (m) under which a cube sits on the other."""


def _move(grip: np.ndarray, target: np.ndarray, gripper: float, gain: float) -> np.ndarray:
    a = np.empty(4)
    a[:3] = np.clip(gain * (target - grip), -1.0, 1.0)
    a[3] = gripper
    return a


def _held(grip: np.ndarray, width: float, cube: np.ndarray) -> bool:
    return bool(np.all(np.abs(cube - grip) < HELD_REL) and HELD_WIDTH[0] < width < HELD_WIDTH[1])


def pick_and_place(
    grip: np.ndarray,
    width: float,
    cube: np.ndarray,
    target: np.ndarray,
    release: bool,
    clearance: float,
    gain: float,
) -> np.ndarray:
    """One step of "take ``cube`` to ``target``", decided from the current state alone.

    Args:
        grip: grip-site position.
        width: summed finger opening.
        cube: the cube's centre.
        target: where the cube's centre should go.
        release: open the gripper once the cube is at ``target`` (placing) instead of holding
            it there.
        clearance: carry height above ``target`` until aligned over it.
        gain: proportional gain from position error to action.
    """
    if _held(grip, width, cube):
        err = target - cube
        dxy = float(np.linalg.norm(err[:2]))
        if release and dxy < PLACE_TOL[0] and abs(err[2]) < PLACE_TOL[1]:
            return _move(grip, grip, 1.0, gain)
        goal_for_cube = target.copy()
        if clearance > 0:
            # A funnel: carry high while far, come down onto the spot as the cube aligns
            # over it, and move sideways only as fast as the cube clears the table.
            carry_z = max(target[2] + clearance, TABLE_CUBE_Z + CARRY_HEIGHT, cube[2])
            far = _ramp(dxy, PLACE_TOL[0] / 2)
            goal_for_cube[2] = target[2] + (carry_z - target[2]) * far
            clear = _ramp(cube[2] - TABLE_CUBE_Z - 0.02, 0.0, LIFT_RAMP)
            goal_for_cube[:2] = cube[:2] + err[:2] * max(clear, 1.0 - far)
        return _move(grip, grip + (goal_for_cube - cube), -1.0, gain)

    dxy = float(np.linalg.norm(cube[:2] - grip[:2]))
    dz = grip[2] - cube[2]
    if dz < APPROACH_DZ - 0.03 and dxy > 2 * HELD_REL:
        # Low and beside the cube: rise first rather than sweep into it.
        return _move(grip, np.array([grip[0], grip[1], cube[2] + APPROACH_DZ]), 1.0, gain)
    if dxy < GRASP_XY and dz < GRASP_DZ:
        if width < HELD_WIDTH[0]:
            # Closed on nothing at grasp height: back off upwards and try again.
            return _move(grip, np.array([cube[0], cube[1], cube[2] + 0.03]), 1.0, gain)
        return _move(grip, np.array([cube[0], cube[1], grip[2]]), -1.0, gain)
    if width < OPEN_WIDTH and dz > GRASP_DZ:
        # Open before descending; hold the height so closed fingers do not land on the cube.
        return _move(grip, np.array([cube[0], cube[1], grip[2]]), 1.0, gain)
    # A funnel: travel at the approach height (or higher, if already there) while far, and
    # descend onto the cube continuously as the gripper aligns over it.
    travel_z = max(cube[2] + APPROACH_DZ, min(grip[2], 0.7))
    z = cube[2] + (travel_z - cube[2]) * _ramp(dxy, ALIGN_XY / 2)
    return _move(grip, np.array([cube[0], cube[1], z]), 1.0, gain)


def _ramp(x: float, start: float, width: float | None = None) -> float:
    """0 below ``start``, rising linearly to 1 over ``width`` (default ``FUNNEL_XY``)."""
    w = FUNNEL_XY if width is None else width
    return float(min(1.0, max(0.0, (x - start) / w)))


def pick_and_place_expert(state: np.ndarray, gain: float = PICK_GAIN) -> np.ndarray:
    """Expert for ``pick_and_place``: grasp the cube and carry it to the goal.

    ``gain`` is :data:`PICK_GAIN` for every demonstration; :mod:`aril.experiments.validation` passes
    other values to re-check that choice."""
    s = np.asarray(state, dtype=np.float64)
    grip, cube, goal = s[0:3], s[3:6], s[28:31]
    width = s[9] + s[10]
    return pick_and_place(grip, width, cube, goal, release=False, clearance=0.0, gain=gain)


def _on_table(c: np.ndarray) -> bool:
    return abs(c[2] - TABLE_CUBE_Z) < ON_TABLE_DZ


def _on_top(top: np.ndarray, bottom: np.ndarray) -> bool:
    return bool(
        np.linalg.norm(top[:2] - bottom[:2]) < ON_TOP_XY
        and abs(top[2] - bottom[2] - 0.05) < ON_TOP_DZ
    )


def stack2_expert(state: np.ndarray, gain: float = STACK_GAIN) -> np.ndarray:
    """Expert for ``stack2``: put one cube on the goal, then the other on top of it.

    ``gain`` is :data:`STACK_GAIN` for every demonstration; :mod:`aril.experiments.validation`
    passes other values to re-check that choice.

    Which cube goes at the bottom is re-decided every step from the state: a cube already
    on the table at the goal; else a cube being carried; else the upper cube of a stack that
    stands elsewhere; else cube 0.
    """
    s = np.asarray(state, dtype=np.float64)
    grip = s[0:3]
    cubes = (s[3:6], s[6:9])
    width = s[15] + s[16]
    goal = s[46:49]

    def at_goal(c: np.ndarray) -> bool:
        return _on_table(c) and np.linalg.norm(c[:2] - goal[:2]) < AT_GOAL_XY

    held = [_held(grip, width, c) for c in cubes]
    if at_goal(cubes[0]):
        base = 0
    elif at_goal(cubes[1]):
        base = 1
    elif held[0] or held[1]:
        base = 0 if held[0] else 1
    elif _on_top(cubes[1], cubes[0]):
        base = 1
    else:
        base = 0
    top = 1 - base
    b, t = cubes[base], cubes[top]

    if not at_goal(b):
        if held[top]:  # carrying the wrong cube: let go of it
            return _move(grip, grip + np.array([0.0, 0.0, 0.03]), 1.0, gain)
        return pick_and_place(
            grip, width, b, goal, release=True, clearance=CARRY_CLEARANCE, gain=gain
        )
    if not _on_top(t, b):
        if held[base]:  # the base is placed: let go of it
            return _move(grip, grip + np.array([0.0, 0.0, 0.05]), 1.0, gain)
        spot = b + np.array([0.0, 0.0, 0.05])
        return pick_and_place(
            grip, width, t, spot, release=True, clearance=CARRY_CLEARANCE, gain=gain
        )
    return _move(grip, grip + np.array([0.0, 0.0, 0.05]), 1.0, gain)
