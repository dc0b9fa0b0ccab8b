"""A task's env, its instances and the stored-file task check, whatever the task's family.

:func:`make_env` builds the env of any registered task (:meth:`aril.tasks.Task.make_env`):
a Fetch scene (:class:`aril.tasks.fetch.env.TaskEnv`), a Meta-World Sawyer scene
(:class:`aril.tasks.metaworld.env.MetaWorldEnv`) or a user's. Every such env gives the flat
learner state, takes clipped actions and snapshots and restores exactly; nothing here or
above it knows which simulator is underneath.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from aril.tasks import Task, get_task


def check_stored_task(
    header: dict, expected: str | None, what: str, fail: Callable[[str], Exception]
) -> Task:
    """Validate the task and state layout recorded in a saved file's header.

    Args:
        header: the file's metadata, with ``task``, ``state_dim`` and ``state_layout`` (and
            ``family``, in files written since task families exist).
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
    family = header.get("family", spec.family)
    if expected is not None and stored != expected:
        want = get_task(expected) if isinstance(expected, str) else None
        if want is not None and want.family != family:
            raise fail(
                f"{what} is of the {family} family (task {stored!r}), "
                f"not {want.family} like {expected!r}"
            )
        raise fail(f"{what} is for task {stored!r}, expected {expected!r}")
    if family != spec.family:
        raise fail(f"{what} says family {family!r}, but task {stored!r} is {spec.family!r}")
    if header.get("state_dim") != spec.state_dim or tuple(header.get("state_layout", ())) != (
        spec.state_layout
    ):
        raise fail(f"state layout does not match task {stored!r} ({spec.state_dim} numbers)")
    return spec


def make_env(task: str, **kwargs: Any) -> Any:
    """Build the env of ``task`` (:meth:`aril.tasks.Task.make_env`).

    Args:
        task: a registered task name (:func:`aril.tasks.get_task`).
        **kwargs: ``randomize_start``, ``render_mode``, ``width``, ``height``, ``max_steps``.
    """
    return get_task(task).make_env(**kwargs)


def sample_instance(task: str, seed: int, randomize_start: bool = True) -> Any:
    """The instance of ``task`` drawn reproducibly from ``seed``
    (:meth:`aril.tasks.Task.sample_instance`)."""
    return get_task(task).sample_instance(seed, randomize_start)


def instance_from_dict(d: Mapping[str, Any]) -> Any:
    """Rebuild an instance from its ``to_dict()``, whatever its task's family.

    Raises:
        ValueError: ``d`` names no known task.
    """
    if not isinstance(d, Mapping) or "task" not in d:
        raise ValueError(f"an instance must be a dict with a 'task', got {type(d).__name__}")
    return get_task(d["task"]).instance_from_dict(d)


__all__ = ["check_stored_task", "instance_from_dict", "make_env", "sample_instance"]
