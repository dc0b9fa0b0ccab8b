"""The two Fetch tasks: a plain task registry, ``make_env`` and gymnasium registration.

``pick_and_place`` is gymnasium-robotics' ``FetchPickAndPlace-v4``; ``stack2`` is
``aril/FetchStack2-v0`` (:mod:`aril.envs.stack`). Both are wrapped by
:class:`aril.envs.task_env.TaskEnv`, which adds task instances, exact snapshots, the flat
learner state and the episode rules.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym

with contextlib.redirect_stderr(io.StringIO()):
    # gymnasium-robotics prints a notice at import about Adroit reward versions, which aril
    # never uses; keep it out of every aril command's output.
    import gymnasium_robotics

gym.register_envs(gymnasium_robotics)

STACK2_ID = "aril/FetchStack2-v0"

if STACK2_ID not in gym.registry:
    gym.register(
        id=STACK2_ID,
        entry_point="aril.envs.stack:FetchStack2Env",
        max_episode_steps=100,
    )


def _layout(n_cubes: int) -> tuple[str, ...]:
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


@dataclass(frozen=True)
class TaskSpec:
    """What aril needs to know about a task."""

    name: str
    """Task name used on the command line and in files."""
    gym_id: str
    """The gymnasium id of the underlying env."""
    n_cubes: int
    """Number of free cubes in the scene."""
    max_steps: int
    """Control steps in an episode (and an expert's step budget from a takeover)."""
    obs_dim: int
    """Size of the gymnasium ``observation`` vector."""

    @property
    def achieved_dim(self) -> int:
        """Size of ``achieved_goal``: 3 per cube."""
        return 3 * self.n_cubes

    @property
    def state_dim(self) -> int:
        """Size of the flat learner state: observation + achieved goal + desired goal."""
        return self.obs_dim + self.achieved_dim + 3

    @property
    def goal_slice(self) -> slice:
        """Where the desired goal sits in the flat state (the last 3 numbers)."""
        return slice(self.state_dim - 3, self.state_dim)

    @property
    def state_layout(self) -> tuple[str, ...]:
        """One name per flat-state index."""
        return _layout(self.n_cubes)


TASKS: dict[str, TaskSpec] = {
    "pick_and_place": TaskSpec(
        name="pick_and_place",
        gym_id="FetchPickAndPlace-v4",
        n_cubes=1,
        max_steps=50,
        obs_dim=25,
    ),
    "stack2": TaskSpec(
        name="stack2",
        gym_id=STACK2_ID,
        n_cubes=2,
        max_steps=100,
        obs_dim=40,
    ),
}


def get_task(name: str) -> TaskSpec:
    """The spec of task ``name``; raises ``ValueError`` naming the valid tasks."""
    try:
        return TASKS[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown task {name!r}; valid tasks: {', '.join(sorted(TASKS))}"
        ) from None


def check_stored_task(
    header: dict, expected: str | None, what: str, fail: Callable[[str], Exception]
) -> TaskSpec:
    """Validate the task and state layout recorded in a saved file's header.

    Args:
        header: the file's metadata, with ``task``, ``state_dim`` and ``state_layout``.
        expected: the task the caller needs, or ``None`` for any.
        what: what the file is, for the message (``"dataset"``, ``"model bundle"``).
        fail: builds the exception to raise from a one-line problem description.

    Returns:
        The stored task's spec.
    """
    stored = header.get("task")
    try:
        spec = get_task(stored)
    except ValueError:
        raise fail(f"unknown task {stored!r} in the {what}") from None
    if expected is not None and stored != expected:
        raise fail(f"{what} is for task {stored!r}, expected {expected!r}")
    if header.get("state_dim") != spec.state_dim or tuple(header.get("state_layout", ())) != (
        spec.state_layout
    ):
        raise fail(f"state layout does not match task {stored!r} ({spec.state_dim} numbers)")
    return spec


def make_env(task: str, **kwargs):
    """Build the :class:`~aril.envs.task_env.TaskEnv` of ``task``.

    Args:
        task: a key of :data:`TASKS`.
        **kwargs: passed to :class:`~aril.envs.task_env.TaskEnv` (``randomize_gripper``,
            ``render_mode``, ``max_steps``).
    """
    from aril.envs.task_env import TaskEnv

    return TaskEnv(get_task(task), **kwargs)


__all__ = ["STACK2_ID", "TASKS", "TaskSpec", "check_stored_task", "get_task", "make_env"]
