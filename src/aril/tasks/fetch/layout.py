"""What every Fetch task shares: the robot and table geometry, the flat-state layout, and the
success rule of a cube at its goal.

Every Fetch scene shares the robot and the table. The gripper start below is that of
pick and place and of aril's stacking scene (a test checks it against both envs); a scene
built with another ``gripper_extra_height``, such as ``FetchPush-v4``, starts elsewhere and
says so in its task module.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

GRIPPER_START_XYZ = np.array([1.34193373, 0.74910104, 0.53473238])
"""Where the gripper sits after the set-up of ``FetchPickAndPlace`` and ``aril/FetchStack2``,
before any randomisation (m)."""

TABLE_CUBE_Z = 0.42489222
"""Height (m) of a cube's centre resting on the table, gymnasium-robotics' ``height_offset``."""

RANDOM_GRIPPER_STEPS = 20
"""Random actions run before an instance starts, to randomise the gripper start. The authors'
code did the same: 20 actions drawn from N(0, 0.3)."""

RANDOM_GRIPPER_STD = 0.3
"""Standard deviation of those actions (in action units; 1 = 5 cm per step)."""

ACTION_DIM = 4
"""A Fetch action: cartesian gripper velocity (x, y, z) and the finger command."""


def fetch_layout(n_cubes: int) -> tuple[str, ...]:
    """One name per index of a Fetch task's flat state with ``n_cubes`` free cubes:
    the gymnasium observation (15 numbers per cube), the achieved goal (the cube positions),
    then the desired goal."""
    cubes = range(n_cubes)
    xyz = ("x", "y", "z")
    names = [f"grip_pos_{a}" for a in xyz]
    names += [f"cube{k}_pos_{a}" for k in cubes for a in xyz]
    names += [f"cube{k}_rel_{a}" for k in cubes for a in xyz]
    names += ["finger_r", "finger_l"]
    names += [f"cube{k}_rot_{a}" for k in cubes for a in xyz]
    names += [f"cube{k}_velp_{a}" for k in cubes for a in xyz]
    names += [f"cube{k}_velr_{a}" for k in cubes for a in xyz]
    names += [f"grip_velp_{a}" for a in xyz]
    names += ["finger_r_vel", "finger_l_vel"]
    names += [f"achieved{k}_{a}" for k in cubes for a in xyz]
    names += [f"goal_{a}" for a in xyz]
    return tuple(names)


def cube_at_goal(achieved_at: int, radius: float) -> Callable[[np.ndarray], bool]:
    """The success rule "the cube is within ``radius`` of the goal" on a flat state whose
    achieved goal (one cube's position) starts at index ``achieved_at`` and whose last three
    numbers are the goal.

    This is gymnasium-robotics' ``np.linalg.norm(ag - goal) < distance_threshold`` in scalar
    form: numpy's norm of 3 numbers sums the squares left to right, so it is the same float,
    bit for bit, at a fraction of the cost.
    """
    o = int(achieved_at)
    r = float(radius)

    def success(state: np.ndarray) -> bool:
        ax, ay, az, gx, gy, gz = state[o : o + 3].tolist() + state[-3:].tolist()
        dx, dy, dz = ax - gx, ay - gy, az - gz
        return math.sqrt(dx * dx + dy * dy + dz * dz) < r

    return success


def cube_start_xy(rng: np.random.Generator, obj_range: float, min_dist: float) -> np.ndarray:
    """A cube start on the table: the gripper start (x, y) plus U(-range, range)^2, redrawn
    until it is at least ``min_dist`` from the gripper (gymnasium-robotics' rule)."""
    grip_xy = GRIPPER_START_XYZ[:2]
    while True:
        xy = grip_xy + rng.uniform(-obj_range, obj_range, size=2)
        if np.linalg.norm(xy - grip_xy) >= min_dist:
            return xy


__all__ = [
    "ACTION_DIM",
    "GRIPPER_START_XYZ",
    "RANDOM_GRIPPER_STD",
    "RANDOM_GRIPPER_STEPS",
    "TABLE_CUBE_Z",
    "cube_at_goal",
    "cube_start_xy",
    "fetch_layout",
]
