"""Gates: an estimator (:mod:`aril.gate.estimators`) and a threshold rule
(:mod:`aril.gate.thresholds`) built together on a trained bundle, and what each estimator needs
trained.

This module also re-exports both registries and their helpers, so that
``from aril.gate.uncertainty import ESTIMATORS, THRESHOLD_RULES, Threshold, ...`` keeps working.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from aril.data.holdout import THRIFTY_HOLDOUT
from aril.gate.estimators import (
    ESTIMATORS,
    STANDARD_ESTIMATORS,
    DaeRolloutScore,
    DaeScore,
    EnsembleScore,
    Estimator,
    HazardStepScore,
    McDropoutScore,
    RandomStepScore,
    RndScore,
    StepScore,
    empirical_hazard,
    is_episodic,
    is_temporal,
    make_estimator,
    record_train_stats,
    score_all,
    score_episode,
    train_score_stats,
)
from aril.gate.outcome import (  # registers risk, ponr and novelty_or
    NoveltyOrScore,
    OutcomeLog,
    OutcomeModels,
    PonrScore,
    RiskScore,
    fit_outcomes,
    signals_of,
)
from aril.gate.thresholds import (
    CALIBRATED_RULES,
    THRESHOLD_RULES,
    Calibration,
    Threshold,
    alarms,
    is_alarm,
    make_threshold,
    multiple_threshold,
    quantile_threshold,
    success_band_threshold,
    success_max_threshold,
)
from aril.settings import DEFAULT_HORIZON, Gate

if TYPE_CHECKING:
    from aril.learn.bundle import ModelBundle

ESTIMATOR_NEEDS: dict[str, Callable[[dict[str, Any]], tuple[bool, dict[str, Any]]]] = {
    "dae": lambda params: (False, {}),
    "dae_rollout": lambda params: (int(params.get("horizon", DEFAULT_HORIZON)) > 0, {}),
    "mc_dropout": lambda params: (False, {"train_mc_dropout": True}),
    "ensemble": lambda params: (False, {"train_ensemble": True}),
    "rnd": lambda params: (False, {"train_rnd": True}),
    # Its novelty part's networks, and the hold-out its two thresholds are set on.
    "novelty_or": lambda params: (
        False,
        {
            **ESTIMATOR_NEEDS.get(str(params.get("novelty", "dae")), lambda p: (False, {}))({})[1],
            "baseline_holdout": THRIFTY_HOLDOUT,
            **({"dae_holdout": True} if params.get("novelty", "dae") == "dae" else {}),
        },
    ),
}
"""What each estimator needs trained: ``params -> (dynamics model, TrainConfig changes)``.
An estimator missing here needs nothing beyond the policy and the DAE."""


def missing_networks(gate: Gate, bundle: ModelBundle) -> list[str]:
    """The baseline networks (``mc_dropout``, ``ensemble``, ``rnd``) that ``gate``'s
    estimator scores with and ``bundle`` lacks: what :func:`aril.gate.fitting.train_baselines` must
    add first."""
    _, extra = gate_training(gate)
    nets = [k.removeprefix("train_") for k in extra if k.startswith("train_")]
    return [n for n in nets if getattr(bundle, n, None) is None]


HOLDOUT_RULES = frozenset({"thrifty", "quantile", "quantile_episode", "attempt_rate"})
"""Rules that, inside a learning loop, set the threshold on training states held out from
the networks that score (:func:`aril.data.holdout.baseline_rows`): ``thrifty`` and the
``quantile`` rules always, ``attempt_rate`` until a round has given it the policy's own
attempts (:meth:`aril.loop.algorithms._Learner.calibration`)."""

DAE_ESTIMATORS = frozenset({"dae", "dae_rollout"})
"""Estimators that score with the DAE (so a held-out rule holds the states out of it too)."""


def gate_training(gate: Gate) -> tuple[bool, dict[str, Any]]:
    """Whether ``gate``'s estimator needs the dynamics model, and the
    :class:`~aril.learn.config.TrainConfig` changes that train the networks it scores with.

    A rule of :data:`HOLDOUT_RULES` also asks for ThriftyDAgger's 10% hold-out
    (``baseline_holdout``), and with a DAE estimator for the DAE to skip those states too
    (``dae_holdout``)."""
    need = ESTIMATOR_NEEDS.get(gate.estimator)
    dynamics, extra = (False, {}) if need is None else need(dict(gate.params))
    if gate.rule in HOLDOUT_RULES:
        extra = {**extra, "baseline_holdout": THRIFTY_HOLDOUT}
        if gate.estimator in DAE_ESTIMATORS:
            extra["dae_holdout"] = True
    return dynamics, extra


def build_gate(
    gate: Gate,
    bundle: ModelBundle,
    calibration: Calibration | None = None,
    models: dict[str, Any] | None = None,
) -> tuple[Estimator, Threshold]:
    """The estimator and threshold of ``gate`` on a trained ``bundle``; ``models`` are
    objects the estimator takes beside its params (an outcome signal's ``outcome``,
    :mod:`aril.gate.outcome`)."""
    est = make_estimator(gate.estimator, bundle, **gate.params, **(models or {}))
    return est, make_threshold(gate.rule, bundle, est, calibration, **gate.rule_params)


__all__ = [
    "CALIBRATED_RULES",
    "DAE_ESTIMATORS",
    "ESTIMATORS",
    "ESTIMATOR_NEEDS",
    "HOLDOUT_RULES",
    "STANDARD_ESTIMATORS",
    "THRESHOLD_RULES",
    "Calibration",
    "DaeRolloutScore",
    "DaeScore",
    "EnsembleScore",
    "Estimator",
    "HazardStepScore",
    "McDropoutScore",
    "NoveltyOrScore",
    "OutcomeLog",
    "OutcomeModels",
    "PonrScore",
    "RandomStepScore",
    "RiskScore",
    "RndScore",
    "StepScore",
    "Threshold",
    "alarms",
    "build_gate",
    "empirical_hazard",
    "fit_outcomes",
    "gate_training",
    "is_alarm",
    "is_episodic",
    "is_temporal",
    "make_estimator",
    "make_threshold",
    "missing_networks",
    "multiple_threshold",
    "quantile_threshold",
    "record_train_stats",
    "score_all",
    "score_episode",
    "signals_of",
    "success_band_threshold",
    "success_max_threshold",
    "train_score_stats",
]
