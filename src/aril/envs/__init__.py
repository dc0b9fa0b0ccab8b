"""Fetch envs for aril's tasks: :func:`make_env` and the stored-file task check.

Every task (:mod:`aril.tasks`) runs in a MuJoCo Fetch scene wrapped by
:class:`aril.envs.task_env.TaskEnv`, which adds task instances, exact snapshots, the flat
learner state and the episode rules. aril's own scene, two-cube stacking, is
:mod:`aril.envs.stack`.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Callable

import gymnasium as gym

with contextlib.redirect_stderr(io.StringIO()):
    # gymnasium-robotics prints a notice at import about Adroit reward versions, which aril
    # never uses; keep it out of every aril command's output.
    import gymnasium_robotics

gym.register_envs(gymnasium_robotics)

from aril.envs.task_env import TaskEnv  # noqa: E402  (after the Fetch envs are registered)
from aril.tasks import Task, get_task  # noqa: E402


def check_stored_task(
    header: dict, expected: str | None, what: str, fail: Callable[[str], Exception]
) -> Task:
    """Validate the task and state layout recorded in a saved file's header.

    Args:
        header: the file's metadata, with ``task``, ``state_dim`` and ``state_layout``.
        expected: the task the caller needs, or ``None`` for any.
        what: what the file is, for the message (``"dataset"``, ``"model bundle"``).
        fail: builds the exception to raise from a one-line problem description.

    Returns:
        The stored task.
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


def make_env(task: str, **kwargs) -> TaskEnv:
    """Build the :class:`~aril.envs.task_env.TaskEnv` of ``task``.

    Args:
        task: a registered task name (:func:`aril.tasks.get_task`).
        **kwargs: passed to :class:`~aril.envs.task_env.TaskEnv` (``randomize_gripper``,
            ``render_mode``, ``max_steps``).
    """
    return TaskEnv(get_task(task), **kwargs)


__all__ = ["TaskEnv", "check_stored_task", "make_env"]
