"""robosuite instances and snapshots: what varies between episodes, and an exact state.

Plain data with no simulator in them, so that drawing an instance or reading one from a file
needs neither an env nor robosuite itself.

A robosuite instance is a seed. robosuite draws everything an episode varies (the objects'
placement, Lift's cube size, the Panda's joint noise) from one generator, ``env.rng``, during
``reset()``; :class:`~aril.tasks.robosuite.env.RobosuiteEnv` sets that generator to
``np.random.default_rng(seed)`` before each reset, so the seed alone fixes the episode. The
start the seed produced (object poses, robot joints) is recorded in the instance once an env
has run it, so that an instance read back from a dataset is checked when it is replayed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True, eq=False)
class RobosuiteInstance:
    """One instance of a robosuite task: the seed of robosuite's reset generator.

    Draw one with :meth:`aril.tasks.robosuite.task.RobosuiteTask.sample_instance` (any
    non-negative integer seed); apply it with ``env.reset(options={"instance": inst})``. Two
    instances are equal when their task and seed are; :attr:`start` is a check, not identity.
    """

    task: str
    """aril task name (``rs_lift``)."""
    seed: int
    """The seed of ``env.rng`` before robosuite's ``reset()``."""
    start: np.ndarray | None = None
    """What the seed produced in the env that ran it, float64, read-only: the objects'
    free-joint poses (7 numbers each: position, quaternion w x y z), then the arm's 7 joint
    positions; ``None`` until an env has run the instance. A reset refuses an instance whose
    start differs from what the seed gives (another robosuite or MuJoCo version)."""

    def __post_init__(self) -> None:
        if not isinstance(self.task, str) or not self.task:
            raise ValueError(f"RobosuiteInstance.task must be a task name, got {self.task!r}")
        s = self.seed
        if isinstance(s, bool) or not isinstance(s, int | np.integer) or s < 0:
            raise ValueError(f"instance seed must be a non-negative integer, got {s!r}")
        object.__setattr__(self, "seed", int(s))
        if self.start is not None:
            v = np.array(self.start, dtype=np.float64)
            if v.ndim != 1 or not np.all(np.isfinite(v)):
                raise ValueError(f"RobosuiteInstance.start must be a finite vector, got {v!r}")
            v.setflags(write=False)
            object.__setattr__(self, "start", v)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, RobosuiteInstance):
            return NotImplemented
        return self.task == other.task and self.seed == other.seed

    __hash__ = None  # type: ignore[assignment]

    @property
    def pre_steps(self) -> int:
        """Control steps the instance runs before step 0: none (robosuite's reset places the
        robot and the objects itself)."""
        return 0

    def with_start(self, start: np.ndarray) -> RobosuiteInstance:
        """This instance with :attr:`start` recorded."""
        return RobosuiteInstance(task=self.task, seed=self.seed, start=start)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict; :meth:`from_dict` inverts it exactly (floats round-trip)."""
        return {
            "task": self.task,
            "seed": self.seed,
            "start": None if self.start is None else self.start.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RobosuiteInstance:
        """Rebuild an instance from :meth:`to_dict` output."""
        try:
            start = d.get("start")
            return cls(
                task=d["task"],
                seed=d["seed"],
                start=None if start is None else np.asarray(start, dtype=np.float64),
            )
        except KeyError as e:
            raise ValueError(f"a robosuite instance needs {e.args[0]!r}: {d!r}") from None


@dataclass(frozen=True, eq=False)
class RobosuiteSnapshot:
    """Everything that fixes a :class:`~aril.tasks.robosuite.env.RobosuiteEnv`'s future, bit
    for bit.

    ``physics`` is MuJoCo's ``mjSTATE_INTEGRATION`` vector (time, qpos, qvel, act, warm-start
    accelerations, ctrl, applied forces, mocap, equality flags). The rest is the Python state
    robosuite's step reads: the gripper's command ramp, the observation cache and each
    observable's sampling clock and held value (robosuite samples observations on its own
    clock, and an observation holds poses computed before the last substep, so neither can be
    recomputed from the physics), the OSC's nullspace target, the step counters. The instance
    is recorded so that a restore can refuse an env holding another: a hard reset rebuilds
    the model (Lift's cube size), which no state vector holds.
    """

    task: str
    """aril task name."""
    instance: RobosuiteInstance
    """The instance of the episode."""
    physics: np.ndarray
    """``mj_getState(..., mjSTATE_INTEGRATION)``."""
    step: int
    """aril control steps taken in the episode."""
    rs_timestep: int
    """robosuite's ``env.timestep``."""
    rs_cur_time: float
    """robosuite's ``env.cur_time``."""
    rs_done: bool
    """robosuite's ``env.done``."""
    gripper_action: np.ndarray
    """The Panda gripper's ``current_action`` (the command ramp, 2 numbers)."""
    initial_joint: np.ndarray
    """The OSC's ``initial_joint`` (its nullspace target)."""
    controllers: dict[str, tuple[bool, dict[str, np.ndarray]]]
    """Per part controller (arm, gripper): its ``new_update`` flag and, when that is off (at
    step 0, after the reset's forced update), the values it caches from that update, which
    the first control substep uses instead of reading the simulator."""
    obs_cache: dict[str, np.ndarray]
    """robosuite's ``env._obs_cache``."""
    observables: dict[str, tuple[float, bool, float, Any]]
    """Per observable: ``_time_since_last_sample``, ``_sampled``, ``_current_delay``,
    ``_current_observed_value``."""
    state: np.ndarray
    """The flat state at the snapshot."""
    solved: bool
    """Whether the state solves the task."""
