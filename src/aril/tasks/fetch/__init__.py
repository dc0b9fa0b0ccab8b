"""The Fetch family: tasks in gymnasium-robotics' MuJoCo Fetch scenes.

- :mod:`~aril.tasks.fetch.task`: :class:`FetchTask`, what a Fetch task states;
- :mod:`~aril.tasks.fetch.env`: :class:`TaskEnv`, the env with instances, exact snapshots,
  the flat state and a lean step;
- :mod:`~aril.tasks.fetch.instances`: :class:`TaskInstance`, :class:`Snapshot`,
  :func:`sample_instance`;
- :mod:`~aril.tasks.fetch.layout`: the robot and table geometry, the state layout and the
  cube-at-goal rule that every Fetch task shares;
- :mod:`~aril.tasks.fetch.experts`: the scripted state-feedback experts;
- :mod:`~aril.tasks.fetch.stack_scene`: aril's own two-cube scene, ``aril/FetchStack2-v0``;
- :mod:`~aril.tasks.fetch.pick_and_place`, :mod:`~aril.tasks.fetch.stack2`: the tasks.

The env module (which loads gymnasium-robotics) is imported only when an env is built.
"""

from __future__ import annotations

from aril.tasks.fetch.layout import (
    ACTION_DIM,
    GRIPPER_START_XYZ,
    RANDOM_GRIPPER_STD,
    RANDOM_GRIPPER_STEPS,
    TABLE_CUBE_Z,
    cube_at_goal,
    cube_start_xy,
    fetch_layout,
)
from aril.tasks.fetch.task import FetchTask

__all__ = [
    "ACTION_DIM",
    "GRIPPER_START_XYZ",
    "RANDOM_GRIPPER_STD",
    "RANDOM_GRIPPER_STEPS",
    "TABLE_CUBE_Z",
    "FetchTask",
    "cube_at_goal",
    "cube_start_xy",
    "fetch_layout",
]
