"""The learner's action units: every network sees actions scaled to [-1, 1].

A task's actions lie in [``action_low``, ``action_high``] (:class:`aril.tasks.Task`). The
policy's tanh head gives [-1, 1], so the learner works in *unit actions*
``u = (a - mid) / half`` (``mid``, ``half`` the box's centre and half-width): the policy and
its baselines are fit to them, the dynamics model reads them, and the actions that leave the
learner for the env are mapped back, ``a = mid + half * u``. Fetch's and Meta-World's
actions are already [-1, 1]: for them nothing is computed, so their numbers stay bit for bit
what they were before bounds were honoured.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def unit_scale(spec: Any) -> tuple[float, float] | None:
    """``(mid, half)`` of the task's action box, or ``None`` for [-1, 1] (nothing to do)."""
    lo, hi = float(spec.action_low), float(spec.action_high)
    if lo == -1.0 and hi == 1.0:
        return None
    return (hi + lo) / 2.0, (hi - lo) / 2.0


def to_unit(spec: Any, actions: np.ndarray) -> np.ndarray:
    """Env actions -> unit actions (``actions`` itself for a [-1, 1] task)."""
    scale = unit_scale(spec)
    if scale is None:
        return actions
    mid, half = scale
    return (np.asarray(actions, dtype=np.float64) - mid) / half


def from_unit(spec: Any, units: np.ndarray) -> np.ndarray:
    """Unit actions -> env actions, float64 (a float64 copy for a [-1, 1] task)."""
    scale = unit_scale(spec)
    if scale is None:
        return np.asarray(units).astype(np.float64)
    mid, half = scale
    return mid + half * np.asarray(units).astype(np.float64)


__all__ = ["from_unit", "to_unit", "unit_scale"]
