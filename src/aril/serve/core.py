"""Everything ``aril serve`` takes from aril's core, behind a few module-level functions.

The rest of :mod:`aril.serve` never imports the training, bundle or uncertainty modules: it
calls these. When the core changes shape, this file is the only one to re-point:

- :func:`build_monitor`: a gate (:class:`aril.settings.Gate`) + bundle -> the runtime monitor;
- :func:`describe_gate`, :func:`gate_record`, :func:`rollout_steps`: the gate for the page,
  for the recorded demonstrations and for the rollout plot;
- :func:`retrain` and :func:`train_config`: dataset + config -> a new bundle;
- :func:`load_bundle`, :func:`save_bundle`, :func:`bundle_info`: the bundle on disk;
- :func:`imagine`: the imagined rollout a ``dae_rollout`` gate scored, for the page;
- :func:`score`: the uncertainty of a state the policy does not act in (human steps).
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from aril.data.demos import CALIBRATION_STREAM, DemoDataset, collect
from aril.gate.fitting import fit, train_baselines
from aril.gate.monitor import Monitor
from aril.gate.uncertainty import CALIBRATED_RULES, Calibration, missing_networks
from aril.learn.bundle import ModelBundle
from aril.learn.config import TrainConfig, parse_override
from aril.settings import Gate

log = logging.getLogger(__name__)

ROLLOUT_ESTIMATOR = "dae_rollout"
"""The estimator whose score is an imagined rollout (the page draws it at an alarm)."""


def build_monitor(
    bundle: ModelBundle, gate: Gate, calib_demos: int = 30, seed: int = 0
) -> tuple[ModelBundle, Monitor]:
    """The runtime monitor of ``gate`` on ``bundle``.

    Returns the bundle too: a baseline network the gate's estimator needs (``mc_dropout``,
    ``ensemble``) and the bundle lacks is trained here, in a copy of the bundle. A calibrated
    rule (:data:`aril.gate.uncertainty.CALIBRATED_RULES`) is set on ``calib_demos`` held-out
    expert demonstrations at ``seed``, collected once per process.

    Raises:
        ValueError: an unknown estimator or rule, or a parameter it does not take.
    """
    missing = missing_networks(gate, bundle)
    if missing:
        log.info("the bundle has no %s network; training it now", ", ".join(missing))
        bundle = train_baselines(bundle, missing)
    calib = None
    if gate.rule in CALIBRATED_RULES:
        calib = _calibration(bundle.task, calib_demos, seed)
    return bundle, Monitor(bundle, gate, calib)


@functools.lru_cache(maxsize=4)
def _calibration(task: str, n: int, seed: int) -> Calibration:
    # Collected once per process, then reused by every retrained model.
    return Calibration.from_dataset(collect(task, n, seed, stream=CALIBRATION_STREAM))


def describe_gate(gate: Gate, calib_demos: int) -> str:
    """One line for logs and the page, e.g. ``dae_rollout(horizon=5)/multiple(k=6.0)``."""
    if gate.rule in CALIBRATED_RULES:
        return f"{gate.key} on {calib_demos} held-out expert demos"
    return gate.key


def gate_record(gate: Gate, calib_demos: int, monitor: Monitor) -> dict[str, Any]:
    """What a recorded demonstration keeps of the gate: ``spec`` (:meth:`Gate.to_dict`),
    ``calib_demos`` (a calibrated rule only), and the monitor's estimator key and threshold."""
    out: dict[str, Any] = {"spec": gate.to_dict()}
    if gate.rule in CALIBRATED_RULES:
        out["calib_demos"] = int(calib_demos)
    return {**out, **gate_summary(monitor)}


def rollout_steps(monitor: Monitor) -> int:
    """Imagined steps behind the monitor's score (0 when its gate imagines no rollout).

    Read from the estimator the monitor built: it is the gate's ``horizon`` parameter, or
    the estimator's own horizon, which is also what :attr:`Gate.horizon` says.
    """
    est = monitor.estimator
    if est is None or est.name != ROLLOUT_ESTIMATOR:
        return 0
    return int(est.params["horizon"])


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
    return TrainConfig.for_task(task, **dict(parse_override(o) for o in overrides))


def retrain(dataset: DemoDataset, config: TrainConfig) -> ModelBundle:
    """Train a new bundle on every trajectory of ``dataset`` (the caller has chosen them)."""
    return fit(dataset, config, only_successful=False)


def bundle_config(bundle: ModelBundle) -> TrainConfig:
    """The config a bundle was trained with (a retrain uses it again)."""
    return bundle.config


def bundle_info(bundle: ModelBundle) -> dict[str, Any]:
    """The bundle's free-form training record, saved with it (mutable)."""
    return bundle.info


def load_bundle(path: Path, task: str) -> ModelBundle:
    """Load a model bundle of ``task``; one-line errors name the path."""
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
    "CALIBRATION_STREAM",
    "ROLLOUT_ESTIMATOR",
    "build_monitor",
    "bundle_config",
    "bundle_info",
    "describe_gate",
    "gate_record",
    "gate_summary",
    "imagine",
    "load_bundle",
    "retrain",
    "rollout_steps",
    "save_bundle",
    "score",
    "threshold_value",
    "train_config",
]
