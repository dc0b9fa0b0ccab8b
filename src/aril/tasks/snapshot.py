"""Exact snapshots of a MuJoCo scene: the one helper every task family's env uses.

What fixes a MuJoCo scene's future is its *integration state*,
``mj_getState(..., mjSTATE_INTEGRATION)``: time, qpos, qvel, actuator activations, the
warm-start accelerations, ctrl, applied forces, the mocap poses and the equality flags,
everything ``mj_step`` reads. An env that keeps state of its own on the Python side (a
frame-stacking buffer, a path-length counter) adds those attributes; :class:`PhysicsState`
reads and writes both, so that a restored env replays the same actions into bit-identical
states, in the same env object or in another one built the same way.

Nothing here knows a family: the Meta-World family names its attributes in its snapshot
dataclass, the generic gymnasium family (:mod:`aril.tasks.gym`) takes them from the task.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from typing import Any

import mujoco
import numpy as np

INTEGRATION = mujoco.mjtState.mjSTATE_INTEGRATION
"""The state spec a snapshot holds."""


class PhysicsState:
    """Reads and writes a scene's integration state (and named Python attributes).

    Args:
        model: the scene's ``MjModel``.
        data: the scene's ``MjData``.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self.model, self.data = model, data
        self.size = int(mujoco.mj_stateSize(model, INTEGRATION))
        """Numbers in the integration state."""
        self._buf = np.empty(self.size)

    def get(self) -> np.ndarray:
        """A copy of the integration state, ``(size,)`` float64."""
        mujoco.mj_getState(self.model, self.data, self._buf, INTEGRATION)
        return self._buf.copy()

    def set(self, physics: np.ndarray, *, forward: bool = True) -> None:
        """Write an integration state from :meth:`get` (of a scene built the same way).

        Args:
            physics: the state vector.
            forward: run ``mj_forward`` after, so that the derived quantities (poses,
                contacts, sensors) match the state, as they do after a step.

        Raises:
            ValueError: ``physics`` has the wrong shape or non-finite numbers.
        """
        p = np.asarray(physics, dtype=np.float64)
        if p.shape != (self.size,):
            raise ValueError(f"snapshot physics has shape {p.shape}, expected ({self.size},)")
        if not np.all(np.isfinite(p)):
            raise ValueError("snapshot physics has non-finite numbers")
        mujoco.mj_setState(self.model, self.data, p, INTEGRATION)
        if forward:
            mujoco.mj_forward(self.model, self.data)


def check_attributes(obj: Any, names: Sequence[str], what: str) -> None:
    """Raise a one-line ``ValueError`` naming the first of ``names`` that ``obj`` lacks."""
    for name in names:
        if not isinstance(name, str) or not name.isidentifier():
            raise ValueError(f"{what}: snapshot attribute must be an identifier, got {name!r}")
        if not hasattr(obj, name):
            raise ValueError(f"{what} has no attribute {name!r} to snapshot")


def copy_attributes(obj: Any, names: Sequence[str]) -> dict[str, Any]:
    """Deep copies of ``obj``'s attributes ``names`` (what a snapshot keeps of Python state)."""
    return {name: copy.deepcopy(getattr(obj, name)) for name in names}


def set_attributes(obj: Any, values: Mapping[str, Any]) -> None:
    """Write back :func:`copy_attributes`' values, copied again so that the snapshot itself
    stays unchanged by whatever the env does next."""
    for name, value in values.items():
        setattr(obj, name, copy.deepcopy(value))


__all__ = ["INTEGRATION", "PhysicsState", "check_attributes", "copy_attributes", "set_attributes"]
