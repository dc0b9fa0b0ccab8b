"""Task instances (what varies between episodes) and exact simulator snapshots."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from aril.tasks.fetch.layout import RANDOM_GRIPPER_STD, RANDOM_GRIPPER_STEPS
from aril.tasks.registry import Task, get_task


def _frozen(a: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    arr = np.array(a, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"TaskInstance.{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"TaskInstance.{name} has non-finite values: {arr.tolist()}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class TaskInstance:
    """One instance of a task: where the cubes start, the goal and the gripper start.

    Build one with :func:`sample_instance` (reproducible from an integer seed) or directly.
    Apply it with ``env.reset(options={"instance": inst})`` on an env from
    :func:`aril.envs.make_env`.
    """

    task: str
    """Task name (:func:`aril.tasks.get_task`)."""
    cube_xy: np.ndarray
    """Start positions of the cube centres on the table, shape ``(n_cubes, 2)`` (m)."""
    goal: np.ndarray
    """Desired goal, shape ``(3,)`` (m)."""
    gripper_actions: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    """Actions run before the instance starts to randomise the gripper, shape ``(k, 4)``;
    ``k = 0`` leaves the gripper at its fixed start."""
    seed: int | None = None
    """The seed it was sampled from, if any (for the record only)."""

    def __post_init__(self) -> None:
        spec = get_task(self.task)
        if not hasattr(spec, "n_cubes"):  # another family's task (its instances differ)
            raise ValueError(f"task {self.task!r} is a {spec.family} task, not a Fetch task")
        object.__setattr__(self, "cube_xy", _frozen(self.cube_xy, (spec.n_cubes, 2), "cube_xy"))
        object.__setattr__(self, "goal", _frozen(self.goal, (3,), "goal"))
        acts = np.array(self.gripper_actions, dtype=np.float64).reshape(-1, 4)
        acts = _frozen(acts, (acts.shape[0], 4), "gripper_actions")
        if np.any(np.abs(acts) > 1.0):
            raise ValueError("TaskInstance.gripper_actions must lie in [-1, 1]")
        object.__setattr__(self, "gripper_actions", acts)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TaskInstance):
            return NotImplemented
        return (
            self.task == other.task
            and np.array_equal(self.cube_xy, other.cube_xy)
            and np.array_equal(self.goal, other.goal)
            and np.array_equal(self.gripper_actions, other.gripper_actions)
        )

    __hash__ = None  # type: ignore[assignment]

    @property
    def pre_steps(self) -> int:
        """Control steps the instance runs before step 0 (the gripper randomisation)."""
        return int(self.gripper_actions.shape[0])

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict; :meth:`from_dict` inverts it exactly (floats round-trip)."""
        return {
            "task": self.task,
            "cube_xy": self.cube_xy.tolist(),
            "goal": self.goal.tolist(),
            "gripper_actions": self.gripper_actions.tolist(),
            "seed": self.seed,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TaskInstance:
        """Rebuild an instance from :meth:`to_dict` output."""
        return cls(
            task=d["task"],
            cube_xy=np.asarray(d["cube_xy"]),
            goal=np.asarray(d["goal"]),
            gripper_actions=np.asarray(d["gripper_actions"]).reshape(-1, 4),
            seed=d.get("seed"),
        )


def sample_instance(task: str | Task, seed: int, randomize_gripper: bool = True) -> TaskInstance:
    """Sample an instance of ``task`` reproducibly from ``seed``.

    The task draws its cube starts and goal
    (:attr:`aril.tasks.fetch.FetchTask.sample_scene`) from
    ``np.random.default_rng(seed)``; the gripper randomisation is then drawn from the same
    generator.

    Args:
        task: a Fetch task, or its name.
        seed: any non-negative integer.
        randomize_gripper: run ``RANDOM_GRIPPER_STEPS`` actions from N(0, 0.3) first, as the
            paper's authors did. ``False`` starts the gripper at its fixed point.
    """
    spec = task if isinstance(task, Task) else get_task(task)
    if not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"instance seed must be a non-negative integer, got {seed!r}")
    rng = np.random.default_rng(int(seed))
    cubes, goal = spec.sample_scene(rng)
    if randomize_gripper:
        acts = np.clip(rng.normal(0.0, RANDOM_GRIPPER_STD, size=(RANDOM_GRIPPER_STEPS, 4)), -1, 1)
    else:
        acts = np.zeros((0, 4))
    return TaskInstance(
        task=spec.name, cube_xy=cubes, goal=goal, gripper_actions=acts, seed=int(seed)
    )


@dataclass(frozen=True, eq=False)
class Snapshot:
    """The full simulator state of a task env, restorable exactly.

    ``physics`` is MuJoCo's ``mjSTATE_INTEGRATION`` vector: time, qpos, qvel, act, warm-start
    accelerations, ctrl, applied forces, mocap pose and equality flags, everything that
    ``mj_step`` reads. With the goal and the episode step count it fixes the future
    bit for bit.
    """

    task: str
    """Task name."""
    physics: np.ndarray
    """``mj_getState(..., mjSTATE_INTEGRATION)``, shape ``(mj_stateSize,)``."""
    goal: np.ndarray
    """Desired goal, shape ``(3,)``."""
    step: int
    """Control steps taken in the current episode."""
