"""Gymnasium's ``Reacher-v5`` (a 2-joint arm) as an aril task, in one file.

aril's generic family (:mod:`aril.tasks.gym`) supplies the env wrapper, instances from the
env's own ``reset(seed=...)``, exact snapshots, the step timer and a camera; this file states
the rest. Flat state: the observation with the target moved last, ``cos q0, cos q1, sin q0,
sin q1, dq0, dq1, tip_x - tx, tip_y - ty, tx, ty``. Run it with ``aril --plugin``::

    aril --plugin examples/reacher_task.py expert-check --task gym_reacher --episodes 200 --json
    aril --plugin examples/reacher_task.py table1 --task gym_reacher --preset quick --out r
"""

import numpy as np

from aril.tasks import register_task
from aril.tasks.gym import gym_task
from aril.tasks.sizes import standard_presets

L0, L1 = 0.1, 0.11  # link lengths (reacher.xml: body1 at 0.1, the fingertip 0.11 further)


def expert(s: np.ndarray) -> np.ndarray:
    """2-link inverse kinematics to the target (the elbow kept on its side), then joint PD."""
    q = np.arctan2(s[2:4], s[0:2])
    tx, ty = s[8], s[9]
    c1 = np.clip((tx**2 + ty**2 - L0**2 - L1**2) / (2 * L0 * L1), -1.0, 1.0)
    q1 = np.clip(np.arccos(c1) * (1.0 if q[1] >= 0 else -1.0), -3.0, 3.0)  # joint1's range
    q0 = np.arctan2(ty, tx) - np.arctan2(L1 * np.sin(q1), L0 + L1 * np.cos(q1))
    err = np.array([q0, q1]) - q
    err[0] = np.arctan2(np.sin(err[0]), np.cos(err[0]))  # joint0 is unlimited: the short way
    return np.clip(2.0 * err - 0.1 * s[4:6], -1.0, 1.0)


def success(s: np.ndarray) -> bool:
    """The fingertip within 1 cm of the target: on the target sphere (radius 0.009 m)."""
    return bool(np.hypot(s[6], s[7]) < 0.01)


TASK = register_task(
    gym_task(
        name="gym_reacher",
        gym_id="Reacher-v5",
        expert=expert,
        success=success,
        goal=(4, 5),  # the target's x, y in Reacher-v5's observation
        max_steps=30,  # the expert from reset, 200 episodes: max 20 steps -> 25 -> 30
        # PL's N on validation (scripts/task_sizes.py; 2 seeds x 50): N = 10, 20, 40, 80 give
        # 0.19, 0.40, 0.40, 0.38, a plateau below the 0.675 aimed at -> N = 20, the nearest.
        presets=standard_presets(20),
    ),
    replace=True,  # re-running the file (a worker, a test) registers the same task again
)
