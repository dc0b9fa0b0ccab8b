""":class:`FetchTask`: a task in a MuJoCo Fetch scene (gymnasium-robotics' ``MujocoFetchEnv``).

The robot, the table and the 4-number action (gripper velocity x, y, z and the finger
command) are shared by every Fetch scene; the cubes, the goal and the rule of success are
the task's. The env is :class:`~aril.tasks.fetch.env.TaskEnv`, the instances
:class:`~aril.tasks.fetch.instances.TaskInstance`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from aril.tasks.fetch.instances import TaskInstance, sample_instance
from aril.tasks.registry import Task


@dataclass(frozen=True, kw_only=True)
class FetchTask(Task):
    """A task in a Fetch scene: what :class:`~aril.tasks.registry.Task` states, and the
    scene's cubes, observation size, instance sampler and success rule.

    The flat state is the gymnasium ``observation`` (``obs_dim`` numbers), the achieved goal
    (3 per cube: the cube positions), then the desired goal (``goal_dim``).
    """

    family: ClassVar[str] = "fetch"

    gym_id: str
    """The gymnasium id of the Fetch env (``FetchPickAndPlace-v4``, ``aril/FetchStack2-v0``)."""
    n_cubes: int
    """Number of free cubes in the scene (joints ``object0:joint``, ``object1:joint``, ...)."""
    obs_dim: int
    """Size of the gymnasium ``observation`` vector."""
    sample_scene: Callable[[np.random.Generator], tuple[np.ndarray, np.ndarray]]
    """Draws an instance's cube starts ``(n_cubes, 2)`` and goal ``(3,)`` from a generator.
    The gripper randomisation is drawn after it from the same generator."""
    success: Callable[[np.ndarray], bool]
    """Whether a flat state solves the task."""
    gym_entry_point: str | None = None
    """If given, the env is registered with gymnasium under :attr:`gym_id` from this entry
    point (``"module:Class"``) when the task is registered."""

    def __post_init__(self) -> None:
        for name in ("n_cubes", "obs_dim"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"FetchTask.{name} must be a positive integer, got {v!r}")
        super().__post_init__()
        want = self.obs_dim + self.achieved_dim + self.goal_dim
        if self.state_dim != want:
            raise ValueError(
                f"task {self.name!r}: state_layout names {self.state_dim} numbers, "
                f"but obs_dim + achieved_dim + goal_dim = {want}"
            )
        for name in ("sample_scene", "success"):
            if not callable(getattr(self, name)):
                raise ValueError(f"Task.{name} must be callable, got {getattr(self, name)!r}")

    @property
    def achieved_dim(self) -> int:
        """Size of ``achieved_goal``: 3 per cube."""
        return 3 * self.n_cubes

    def make_env(
        self,
        randomize_start: bool = True,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
        max_steps: int | None = None,
        randomize_gripper: bool | None = None,
    ) -> Any:
        """A :class:`~aril.tasks.fetch.env.TaskEnv`; ``randomize_start`` (or its Fetch name,
        ``randomize_gripper``) randomises the gripper start of sampled instances, as the
        paper's authors did."""
        from aril.tasks.fetch.env import TaskEnv  # the env loads gymnasium-robotics

        return TaskEnv(
            self,
            randomize_gripper=randomize_start if randomize_gripper is None else randomize_gripper,
            render_mode=render_mode,
            width=width,
            height=height,
            max_steps=max_steps,
        )

    def sample_instance(self, seed: int, randomize_start: bool = True) -> Any:
        """See :func:`aril.tasks.fetch.instances.sample_instance`."""
        return sample_instance(self, seed, randomize_gripper=randomize_start)

    def instance_from_dict(self, d: Mapping[str, Any]) -> Any:
        """See :meth:`aril.tasks.fetch.instances.TaskInstance.from_dict`."""
        return TaskInstance.from_dict(dict(d))

    def observation_parts(self) -> tuple[tuple[str, int], ...]:
        """The Fetch envs' Dict observation: ``observation``, ``achieved_goal``,
        ``desired_goal``."""
        return (
            ("observation", self.obs_dim),
            ("achieved_goal", self.achieved_dim),
            ("desired_goal", self.goal_dim),
        )

    def object_xyz(self) -> tuple[tuple[int, int, int], ...]:
        """The cube positions: 3 numbers per cube after the gripper's."""
        return tuple((3 + 3 * k, 4 + 3 * k, 5 + 3 * k) for k in range(self.n_cubes))

    def step_timer(self, steps: int, clock: Callable[[], float] = time.perf_counter) -> Any:
        """:class:`~aril.tasks.fetch.step_timer.FetchStepTimer`."""
        # Here, not at the top: the timer builds envs, which load gymnasium-robotics.
        from aril.tasks.fetch.step_timer import FetchStepTimer

        return FetchStepTimer(self.name, steps, clock)

    def on_register(self) -> None:
        """Register the scene with gymnasium if it names an entry point."""
        if self.gym_entry_point is not None and self.gym_id not in gym.registry:
            gym.register(
                id=self.gym_id, entry_point=self.gym_entry_point, max_episode_steps=self.max_steps
            )
