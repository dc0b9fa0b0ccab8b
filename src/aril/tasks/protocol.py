"""The family interface: what the env of every task family gives aril, written down once.

A task family (:mod:`aril.tasks.fetch`, :mod:`aril.tasks.metaworld`, :mod:`aril.tasks.gym`,
or a user's) subclasses :class:`aril.tasks.Task` and builds envs that satisfy
:class:`TaskEnv`. aril's data collection, loops, evaluation, renderer, browser session and
benchmark call only these members, so a family that gives them runs everywhere.
:func:`aril.tasks.register_task` builds one env of a new family's task and checks it with
:func:`missing_members`, naming in one line what is missing.
"""

from __future__ import annotations

import inspect
from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class TaskEnv(Protocol):
    """The env a task family builds (``Task.make_env``).

    States are flat float64 vectors in the order of the task's ``state_layout`` (the desired
    goal last); actions are ``(task.action_dim,)`` vectors, clipped by the env to the task's
    bounds. An episode ends at the first solved step or after :attr:`max_steps` steps.
    """

    task: Any
    """The :class:`aril.tasks.Task` the env runs."""
    max_steps: int
    """Control steps in an episode (:meth:`advance` reports ``out_of_time`` at this count)."""
    steps: int
    """Control steps taken in the current episode."""
    physics_steps: int
    """Control steps simulated since construction (``aril bench`` and the job records count
    simulator work with it)."""
    instance: Any
    """The instance of the current episode (``None`` before the first reset)."""

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Start an episode: ``options={"instance": inst}`` starts a given instance,
        ``seed=s`` the instance drawn from ``s``. Returns the env's observation and an info
        dict with the ``instance``."""
        ...

    def advance(self, action: np.ndarray) -> tuple[np.ndarray, bool, bool]:
        """The lean step aril's loops use: ``(flat state, solved, out_of_time)``. It gives the
        simulator's own numbers bit for bit, skipping what only a reward needs."""
        ...

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Gymnasium's step: ``(observation, reward, terminated, truncated, info)``, where
        terminated means solved and truncated out of time."""
        ...

    def flat_state(self) -> np.ndarray:
        """The current flat learner state, a fresh float64 array ``(task.state_dim,)``."""
        ...

    def is_success(self) -> bool:
        """Whether the current simulator state solves the task."""
        ...

    def snapshot(self) -> Any:
        """Everything that fixes the env's future (MuJoCo's integration state and the Python
        state the env keeps, see :mod:`aril.tasks.snapshot`), and the step count."""
        ...

    def restore(self, snap: Any) -> None:
        """Return exactly to a :meth:`snapshot` of an env of the same task: the same actions
        then give bit-identical states."""
        ...

    def render(self) -> np.ndarray:
        """An RGB frame ``(height, width, 3)`` (the env built with ``render_mode="rgb_array"``)."""
        ...

    def configure_camera(self, cam: dict[str, Any]) -> None:
        """Render from the free camera ``cam`` (``distance``, ``azimuth``, ``elevation``,
        ``lookat``), or accept and ignore it where the family films from a camera of its own
        scene."""
        ...

    def close(self) -> None:
        """Release the simulator and any renderer."""
        ...

    @property
    def model(self) -> Any:
        """The scene's ``mujoco.MjModel`` (``aril serve``'s camera renders it; read only)."""
        ...

    @property
    def data(self) -> Any:
        """The scene's ``mujoco.MjData`` (read only)."""
        ...

    def prepare_render(self) -> None:
        """Put into :attr:`model` what a picture shows and the physics does not (a goal
        marker); called after a reset, it changes no simulator state."""
        ...


MEMBERS: tuple[str, ...] = (
    "reset",
    "advance",
    "step",
    "flat_state",
    "is_success",
    "snapshot",
    "restore",
    "render",
    "configure_camera",
    "close",
    "model",
    "data",
    "prepare_render",
    "task",
    "max_steps",
    "steps",
    "physics_steps",
    "instance",
)
"""Every member of :class:`TaskEnv`, in the order the docs list them."""

_ATTRIBUTES = frozenset(
    {"model", "data", "task", "max_steps", "steps", "physics_steps", "instance"}
)
_METHODS = frozenset(MEMBERS) - _ATTRIBUTES
"""The members that must be callable (the rest are attributes or properties)."""


def missing_members(env: object) -> list[str]:
    """The members of :class:`TaskEnv` that ``env`` lacks (a method that is not callable
    counts as missing), in :data:`MEMBERS` order; empty when it satisfies the protocol.

    Properties are looked up without being called (``inspect.getattr_static``), so an env
    whose ``instance`` or ``model`` cannot be read before a reset still counts as having it.
    """
    missing = []
    for name in MEMBERS:
        try:
            value = inspect.getattr_static(env, name)
        except AttributeError:
            value = getattr(env, name, _ABSENT)  # a dynamic attribute (``__getattr__``)
        if value is _ABSENT:
            missing.append(name)
        elif name in _METHODS:
            if isinstance(value, staticmethod | classmethod):
                value = value.__func__
            if not callable(value):
                missing.append(name)
    return missing


_ABSENT = object()


__all__ = ["MEMBERS", "TaskEnv", "missing_members"]
