"""The reset rule every family's env shares: how ``reset(seed=..., options=...)`` picks the
episode's instance.

``options={"instance": inst}`` starts that instance (checked against the env's task).
Otherwise ``seed=s`` starts the instance drawn from ``s`` and reseeds the env's stream of
instance seeds, and a reset with neither draws the next seed from that stream (gymnasium's
rule: seed once, then reset freely).
"""

from __future__ import annotations

from typing import Any

import numpy as np


def split_options(
    options: dict[str, Any] | None, allowed: tuple[str, ...] = ()
) -> tuple[Any, dict[str, Any]]:
    """``(the "instance" option or None, the other options)``. An option that is neither
    ``instance`` nor in ``allowed`` is an error naming it."""
    rest = dict(options or {})
    inst = rest.pop("instance", None)
    unknown = sorted(k for k in rest if k not in allowed)
    if unknown:
        raise ValueError(f"unknown reset options: {unknown}")
    return inst, rest


class InstanceSeeds:
    """An env's stream of instance seeds."""

    def __init__(self) -> None:
        self._rng = np.random.default_rng()

    def next(self, seed: int | None) -> int:
        """The instance seed of a reset given ``seed`` (``None``: the stream's next)."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            return int(seed)
        return int(self._rng.integers(0, 2**31 - 1))


def check_instance(inst: object, cls: type, task: str) -> None:
    """Raise unless ``inst`` is a ``cls`` of ``task``."""
    if not isinstance(inst, cls):
        raise TypeError(f"options['instance'] must be a {cls.__name__}, got {type(inst)}")
    if inst.task != task:  # type: ignore[attr-defined]
        raise ValueError(f"instance is for task {inst.task!r}, but this env runs {task!r}")  # type: ignore[attr-defined]


__all__ = ["InstanceSeeds", "check_instance", "split_options"]
