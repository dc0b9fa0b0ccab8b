"""Task instances (what varies between episodes) and exact simulator snapshots."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

GRIPPER_START_XYZ = np.array([1.34193373, 0.74910104, 0.53473238])
"""Where the Fetch gripper sits after the env's set-up, before any randomisation (m). Both
scenes share the robot and table, so both share this point; a test checks it against the env."""

TABLE_CUBE_Z = 0.42489222
"""Height (m) of a cube's centre resting on the table, gymnasium-robotics' ``height_offset``."""

PICK_GOAL_TOL = 0.05
"""FetchPickAndPlace's success distance (m) between the cube and the goal."""

RANDOM_GRIPPER_STEPS = 20
"""Random actions run before an instance starts, to randomise the gripper start. The authors'
code did the same: 20 actions drawn from N(0, 0.3)."""

RANDOM_GRIPPER_STD = 0.3
"""Standard deviation of those actions (in action units; 1 = 5 cm per step)."""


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
    """Task name, a key of :data:`aril.envs.TASKS`."""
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
        from aril.envs import get_task

        spec = get_task(self.task)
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


def sample_instance(task: str, seed: int, randomize_gripper: bool = True) -> TaskInstance:
    """Sample an instance of ``task`` reproducibly from ``seed``.

    The distributions follow gymnasium-robotics' Fetch envs: cubes at the gripper start
    (x, y) + U(-0.15, 0.15), at least 0.1 m from it; on ``pick_and_place`` the goal is at the
    gripper start + U(-0.15, 0.15)^2, on the table, lifted by U(0, 0.45) half of the time, and
    redrawn if the cube already meets it; on ``stack2`` see
    :class:`aril.envs.stack.FetchStack2Env`.

    Args:
        task: a task name.
        seed: any non-negative integer.
        randomize_gripper: run ``RANDOM_GRIPPER_STEPS`` actions from N(0, 0.3) first, as the
            paper's authors did. ``False`` starts the gripper at its fixed point.
    """
    from aril.envs import get_task
    from aril.envs import stack as stack_scene

    spec = get_task(task)
    if not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"instance seed must be a non-negative integer, got {seed!r}")
    rng = np.random.default_rng(int(seed))
    grip_xy = GRIPPER_START_XYZ[:2]
    if task == "pick_and_place":
        while True:
            xy = grip_xy + rng.uniform(-0.15, 0.15, size=2)
            if np.linalg.norm(xy - grip_xy) >= 0.1:
                break
        cubes = xy[None, :]
        cube = np.array([xy[0], xy[1], TABLE_CUBE_Z])
        while True:
            goal = GRIPPER_START_XYZ + rng.uniform(-0.15, 0.15, size=3)
            goal[2] = TABLE_CUBE_Z
            if rng.uniform() < 0.5:
                goal[2] += rng.uniform(0.0, 0.45)
            # gymnasium-robotics would keep a goal the cube already meets (about 1.5% of
            # draws); such an instance needs no demonstration and tests nothing, so redraw.
            if np.linalg.norm(goal - cube) >= PICK_GOAL_TOL:
                break
    else:
        placed: list[np.ndarray] = []
        while len(placed) < spec.n_cubes:
            xy = grip_xy + rng.uniform(-stack_scene.OBJ_RANGE, stack_scene.OBJ_RANGE, size=2)
            if np.linalg.norm(xy - grip_xy) < stack_scene.MIN_GRIPPER_DIST:
                continue
            if any(np.linalg.norm(xy - p) < stack_scene.MIN_CUBE_DIST for p in placed):
                continue
            placed.append(xy)
        cubes = np.array(placed)
        while True:
            gxy = grip_xy + rng.uniform(-stack_scene.TARGET_RANGE, stack_scene.TARGET_RANGE, size=2)
            if all(np.linalg.norm(gxy - p) >= stack_scene.MIN_GOAL_DIST for p in placed):
                break
        goal = np.array([gxy[0], gxy[1], TABLE_CUBE_Z])
    if randomize_gripper:
        acts = np.clip(rng.normal(0.0, RANDOM_GRIPPER_STD, size=(RANDOM_GRIPPER_STEPS, 4)), -1, 1)
    else:
        acts = np.zeros((0, 4))
    return TaskInstance(task=task, cube_xy=cubes, goal=goal, gripper_actions=acts, seed=int(seed))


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
