"""Instances and snapshots of the generic gymnasium family: plain data, no simulator.

An instance is what the env's own ``reset(seed=s)`` produced: the seed, and the integration
state the reset left (``mj_getState(..., mjSTATE_INTEGRATION)``), so that a stored instance
restores exactly even where another gymnasium version would draw another start from the
same seed. A snapshot adds the step count, the declared Python attributes and the flat
state it was taken at.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


def _seed(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        raise ValueError(f"{what} must be a non-negative integer, got {value!r}")
    return int(value)


@dataclass(frozen=True, eq=False)
class GymInstance:
    """One start of a gymnasium MuJoCo env: the seed its ``reset`` took and the state it left.

    Two instances are equal when their task and start state are (the seed is how it was
    drawn, the state what it is).
    """

    task: str
    """aril task name."""
    seed: int
    """The seed passed to the env's ``reset(seed=...)``."""
    physics: np.ndarray
    """The integration state right after that reset, float64, read-only."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "seed", _seed(self.seed, "GymInstance.seed"))
        p = np.array(self.physics, dtype=np.float64)
        if p.ndim != 1 or not np.all(np.isfinite(p)):
            raise ValueError(f"GymInstance({self.task}): physics must be a finite vector")
        p.setflags(write=False)
        object.__setattr__(self, "physics", p)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, GymInstance):
            return NotImplemented
        return self.task == other.task and np.array_equal(self.physics, other.physics)

    __hash__ = None  # type: ignore[assignment]

    @property
    def pre_steps(self) -> int:
        """Control steps run before step 0: none (the reset itself places the start)."""
        return 0

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict; :meth:`from_dict` inverts it exactly (floats round-trip)."""
        return {"task": self.task, "seed": self.seed, "physics": self.physics.tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GymInstance:
        """Rebuild an instance from :meth:`to_dict` output."""
        try:
            return cls(task=d["task"], seed=d["seed"], physics=np.asarray(d["physics"]))
        except KeyError as e:
            raise ValueError(f"a gym instance needs {e.args[0]!r}") from None


@dataclass(frozen=True, eq=False)
class GymSnapshot:
    """Everything that fixes a :class:`~aril.tasks.gym.env.GymEnv`'s future, bit for bit."""

    task: str
    """aril task name."""
    instance: GymInstance
    """The episode's instance."""
    physics: np.ndarray
    """``mj_getState(..., mjSTATE_INTEGRATION)``."""
    attributes: dict[str, Any]
    """Deep copies of the task's declared Python attributes of the unwrapped env."""
    step: int
    """aril control steps taken in the episode."""
    state: np.ndarray
    """The flat state at the snapshot."""
    solved: bool
    """Whether that state solved the task."""
