"""Everything ``aril serve`` takes from aril's core, behind a few module-level functions.

The rest of :mod:`aril.serve` never imports the training, bundle or uncertainty modules: it
calls these. When the core changes shape (a frozen gate value; ``fit`` split into bundle,
inference and training modules), this file is the only one to re-point:

- :func:`build_monitor`: gate arguments + bundle -> the runtime monitor;
- :func:`retrain` and :func:`train_config`: dataset + config -> a new bundle;
- :func:`load_bundle`, :func:`save_bundle`, :func:`bundle_info`: the bundle on disk;
- :func:`imagine`: the imagined rollout a ``dae_rollout`` gate scored, for the page;
- :func:`score`: the uncertainty of a state the policy does not act in (human steps).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from aril.bundle import ModelBundle
    from aril.config import TrainConfig
    from aril.data import DemoDataset
    from aril.monitor import Monitor

ROLLOUT_ESTIMATOR = "dae_rollout"
"""The estimator whose score is an imagined rollout (the page draws it at an alarm)."""


@dataclass(frozen=True)
class GateArgs:
    """The gate as the command line gives it: an estimator and a threshold rule.

    Exactly one of ``multiple`` and ``quantile`` is set.
    """

    estimator: str = ROLLOUT_ESTIMATOR
    """Estimator name (``dae``, ``dae_rollout``, ``mc_dropout``, ``ensemble``)."""
    horizon: int = 5
    """Imagined steps of ``dae_rollout`` (ignored by the others)."""
    multiple: float | None = 6.0
    """Alarm above this multiple of the train-set mean score."""
    quantile: float | None = None
    """Alarm threshold calibrated so that this fraction of held-out expert states alarm."""
    calib_demos: int = 30
    """Held-out expert demonstrations for ``quantile``."""
    seed: int = 0
    """Seed of the calibration demonstrations (and of ``mc_dropout``'s passes)."""

    def __post_init__(self) -> None:
        from aril.uncertainty import ESTIMATORS

        if self.estimator not in ESTIMATORS:
            raise ValueError(
                f"unknown estimator {self.estimator!r}; valid: {', '.join(sorted(ESTIMATORS))}"
            )
        if (self.multiple is None) == (self.quantile is None):
            raise ValueError("a gate needs exactly one of --multiple and --quantile")
        if self.horizon < 0:
            raise ValueError(f"--horizon must be >= 0, got {self.horizon}")

    @property
    def rollout_steps(self) -> int:
        """Imagined steps behind the score (0 when the gate imagines no rollout)."""
        return self.horizon if self.estimator == ROLLOUT_ESTIMATOR else 0

    def estimator_params(self) -> dict[str, Any]:
        """Keyword arguments of ``make_estimator``."""
        if self.estimator == ROLLOUT_ESTIMATOR:
            return {"horizon": self.horizon}
        if self.estimator == "mc_dropout":
            return {"seed": self.seed}
        return {}

    def describe(self) -> str:
        """One line for logs and the page."""
        est = self.estimator
        if self.estimator == ROLLOUT_ESTIMATOR:
            est += f" T={self.horizon}"
        if self.multiple is not None:
            return f"{est}, k={self.multiple:g} x train-set mean"
        return f"{est}, alpha={self.quantile:g} quantile of {self.calib_demos} held-out demos"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return asdict(self)


def build_monitor(bundle: ModelBundle, gate: GateArgs) -> tuple[ModelBundle, Monitor]:
    """The runtime monitor of ``gate`` on ``bundle``.

    Returns the bundle too: a baseline estimator (``mc_dropout``, ``ensemble``) whose network
    the bundle lacks gets it trained here, in a copy of the bundle.
    """
    from aril.bundle import BASELINES
    from aril.monitor import Monitor
    from aril.train import train_baselines
    from aril.uncertainty import make_estimator, multiple_threshold, quantile_threshold

    if gate.estimator in BASELINES and getattr(bundle, gate.estimator) is None:
        bundle = train_baselines(bundle, [gate.estimator])
    est = make_estimator(gate.estimator, bundle, **gate.estimator_params())
    if gate.multiple is not None:
        threshold = multiple_threshold(bundle, est, gate.multiple)
    else:
        calib = _calibration_states(bundle.task, gate.calib_demos, gate.seed)
        threshold = quantile_threshold(est, calib, float(gate.quantile))  # type: ignore[arg-type]
    return bundle, Monitor.from_parts(bundle, est, threshold)


@functools.lru_cache(maxsize=4)
def _calibration_states(task: str, n: int, seed: int) -> np.ndarray:
    # The same held-out stream as `aril evaluate --quantile`; collected once per process,
    # then reused by every retrained model.
    from aril.data import collect

    return collect(task, n, seed, stream="calibration").arrays()["states"]


def gate_summary(monitor: Monitor) -> dict[str, Any]:
    """The monitor's estimator key and threshold, JSON-ready (for the page and the data)."""
    thr = monitor.threshold
    return {
        "estimator": monitor.estimator.key if monitor.estimator is not None else None,
        "threshold": thr.to_dict() if thr is not None else None,
    }


def threshold_value(monitor: Monitor) -> float:
    """The alarm threshold (``inf`` if none)."""
    return monitor.threshold.value if monitor.threshold is not None else math.inf


def train_config(task: str, overrides: Sequence[str] = ()) -> TrainConfig:
    """The task's default training config with ``key=value`` overrides (``--set``)."""
    from aril.config import TrainConfig, parse_override

    return TrainConfig.for_task(task, **dict(parse_override(o) for o in overrides))


def retrain(dataset: DemoDataset, config: TrainConfig) -> ModelBundle:
    """Train a new bundle on every trajectory of ``dataset`` (the caller has chosen them)."""
    from aril.train import fit

    return fit(dataset, config, only_successful=False)


def bundle_config(bundle: ModelBundle) -> TrainConfig:
    """The config a bundle was trained with (a retrain uses it again)."""
    return bundle.config


def bundle_info(bundle: ModelBundle) -> dict[str, Any]:
    """The bundle's free-form training record, saved with it (mutable)."""
    return bundle.info


def load_bundle(path: Path, task: str) -> ModelBundle:
    """Load a model bundle of ``task``; one-line errors name the path."""
    from aril.bundle import ModelBundle

    return ModelBundle.load(path, task=task)


def save_bundle(bundle: ModelBundle, path: Path) -> None:
    """Write the bundle to ``path`` atomically (readers see the old bundle or the new)."""
    bundle.save(path)


def imagine(bundle: ModelBundle, state: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """The imagined rollout of the bundle's policy through its dynamics model from ``state``.

    It is the rollout a ``dae_rollout`` gate of this horizon averaged: deterministic, so it
    reproduces the path that was scored.

    Returns:
        ``(states (horizon + 1, D), dae_errors (horizon + 1,))``: raw flat states (0: the real
        one) and the DAE's denoising error of each, without scoring noise.
    """
    f = bundle.fast
    s = np.asarray(state, dtype=np.float64).reshape(1, -1)
    rows = f.rollout(s, horizon)[:, 0, :]  # a reused buffer: read it before the next call
    errors = f.dae_error_rows(rows).astype(np.float64)
    xn = np.asarray(f.state_part(rows)[:, :-1], dtype=np.float64)
    states = xn * f.std + f.mean
    states[:, -3:] = s[0, -3:]  # the goal does not move; keep it exact
    return states, errors


def score(monitor: Monitor, state: np.ndarray) -> float:
    """The gate's uncertainty of ``state`` without acting (NaN if it cannot be scored)."""
    est = monitor.estimator
    if est is None:
        return math.nan
    try:
        return float(est.score(np.asarray(state, dtype=np.float64).reshape(1, -1))[0])
    except Exception:  # a score is only shown on the page; the segment goes on without it
        return math.nan


__all__ = [
    "GateArgs",
    "build_monitor",
    "bundle_config",
    "bundle_info",
    "gate_summary",
    "imagine",
    "load_bundle",
    "retrain",
    "save_bundle",
    "score",
    "threshold_value",
    "train_config",
]
