""":class:`MetaWorldTask`: a Meta-World v3 task (Sawyer arm) behind aril's task interface.

The env is :class:`~aril.tasks.metaworld.env.MetaWorldEnv` (lean step, exact snapshots),
the instances :class:`~aril.tasks.metaworld.env.MetaWorldInstance` (Meta-World's
``rand_vec``, drawn reproducibly from a seed), the expert Meta-World's scripted policy
(:func:`~aril.tasks.metaworld.experts.make_expert`). Meta-World is imported only when an env
or an expert is first needed, so ``import aril`` does not pay for it, and a machine without
it gets one line naming the install command.
"""

from __future__ import annotations

import importlib.util
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from aril.tasks.metaworld.instances import MetaWorldInstance, sample_instance
from aril.tasks.metaworld.specs import MetaWorldSpec, register_spec
from aril.tasks.registry import Task, TaskSizes

INSTALL = "pip install --no-deps metaworld==3.1.1"
"""How to install Meta-World beside aril (``make install`` does it): ``--no-deps``, since
it pins ``mujoco==3.3.0``, which aril's ``mujoco>=3.3.7,<3.9`` excludes; it runs on 3.8.1."""


CAMERA: Mapping[str, Any] = {
    "distance": 1.35,
    "azimuth": -115.0,
    "elevation": -40.0,
    "lookat": (0.0, 0.7, 0.05),
}
"""The free camera of the Meta-World tasks (:attr:`Task.camera`): from the far side of the
Sawyer's table (world +y), facing the robot, a little from its right and high enough to see
past a drawer, door or button box; screen up is about world -y and screen right world -x.
``aril serve``'s camera and keys use it; ``aril render``'s videos keep Meta-World's own
``corner`` camera (:meth:`MetaWorldEnv.configure_camera` takes no free camera)."""

MOVE_SCALE = 0.01
"""Metres the hand's mocap target moves per action unit: Meta-World's ``action_scale``."""


def require_metaworld() -> None:
    """Raise a one-line ``ValueError`` naming the install command if Meta-World is missing."""
    if importlib.util.find_spec("metaworld") is None:
        raise ValueError(f"Meta-World tasks need metaworld: run  {INSTALL}")


class _LazyExpert:
    """The task's expert, built on its first call (which imports Meta-World)."""

    def __init__(self, spec: MetaWorldSpec) -> None:
        self.spec = spec
        self.__name__ = f"{spec.name}_expert"
        self._expert: Callable[[np.ndarray], np.ndarray] | None = None

    def __call__(self, state: np.ndarray) -> np.ndarray:
        if self._expert is None:
            require_metaworld()
            # Here, not at the top: Meta-World costs about a second to import.
            from aril.tasks.metaworld.experts import make_expert

            self._expert = make_expert(self.spec.name)
        return self._expert(state)


@dataclass(frozen=True, kw_only=True)
class MetaWorldTask(Task):
    """A Meta-World v3 task: what :class:`~aril.tasks.registry.Task` states, and its
    :class:`~aril.tasks.metaworld.specs.MetaWorldSpec` (env name, reset space, budget).

    The flat state is Meta-World's 39-number observation: hand position, gripper opening,
    object position and quaternion (this frame, then the previous one), then the goal. The
    action is the hand's displacement (x, y, z) and the gripper effort, each in [-1, 1].
    Success is Meta-World's ``info["success"]``, computed exactly by the env at each step.
    """

    family: ClassVar[str] = "metaworld"

    spec: MetaWorldSpec
    """The Meta-World facts of the task."""

    def make_env(
        self,
        randomize_start: bool = True,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
        max_steps: int | None = None,
    ) -> Any:
        """A :class:`~aril.tasks.metaworld.env.MetaWorldEnv`. ``randomize_start`` is
        accepted for the interface: a Meta-World instance is its ``rand_vec`` alone (the
        hand always starts where Meta-World's reset puts it)."""
        require_metaworld()
        # Here, not at the top: Meta-World costs about a second to import.
        from aril.tasks.metaworld.env import MetaWorldEnv

        env = MetaWorldEnv(
            self.spec.name,
            max_steps=self.max_steps if max_steps is None else max_steps,
            render_mode=render_mode,
            width=width,
            height=height,
        )
        env.task = self
        return env

    def sample_instance(self, seed: int, randomize_start: bool = True) -> Any:
        """See :func:`aril.tasks.metaworld.instances.sample_instance` (no env needed)."""
        return sample_instance(self.spec.name, seed)

    def instance_from_dict(self, d: Mapping[str, Any]) -> Any:
        """See :meth:`aril.tasks.metaworld.instances.MetaWorldInstance.from_dict`."""
        return MetaWorldInstance.from_dict(dict(d))

    def step_timer(self, steps: int, clock: Callable[[], float] = time.perf_counter) -> Any:
        """:class:`~aril.tasks.metaworld.overhead.MetaWorldStepTimer`."""
        require_metaworld()
        # Here, not at the top: the timer imports Meta-World.
        from aril.tasks.metaworld.overhead import MetaWorldStepTimer

        return MetaWorldStepTimer(self.spec.name, steps, clock)

    def object_xyz(self) -> tuple[tuple[int, int, int], ...]:
        """The object's position (the puck, the drawer handle, the door handle, the button)."""
        return ((4, 5, 6),)


def metaworld_task(
    spec: MetaWorldSpec,
    presets: Mapping[str, TaskSizes],
    train_defaults: Mapping[str, Any] | None = None,
) -> MetaWorldTask:
    """The :class:`MetaWorldTask` of ``spec`` (registering the spec by both its names), with
    Meta-World's scripted policy as its expert; pass it to :func:`aril.tasks.register_task`."""
    register_spec(spec)
    return MetaWorldTask(
        name=spec.name,
        title=spec.title,
        max_steps=spec.max_steps,
        state_layout=spec.state_layout,
        expert=_LazyExpert(spec),
        goal_dim=spec.goal_dim,
        action_dim=spec.action_dim,
        spec=spec,
        presets=dict(presets),
        train_defaults=dict(train_defaults or {}),
        camera=CAMERA,
        gripper_open=-1.0,
        move_scale=MOVE_SCALE,
    )
