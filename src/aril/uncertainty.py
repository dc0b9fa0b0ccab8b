"""Uncertainty estimators (one batched interface, a plain registry) and alarm thresholds.

Every estimator scores raw flat states: ``score(states (B, D)) -> (B,)``, higher meaning less
familiar. In every case the policy that *acts* is the bundle's main policy; ``mc_dropout``
and ``ensemble`` only score the states that policy visits, so that failure-prediction
comparisons between estimators are paired on the same episodes.

===============  ==============================================================================
name             score of a state ``s_t``
===============  ==============================================================================
``dae``          the DAE's denoising error ``sum_i (x_i - g(x)_i)^2`` on the normalised state
``dae_rollout``  Algorithm 2: imagine ``horizon`` steps with the bundle's own policy and
                 dynamics, average the DAE error over the imagined states
``mc_dropout``   std over K stochastic passes of a dropout-trained policy, averaged over the
                 4 action dimensions (DropoutDAgger's baseline; K=5, p=0.2 by default)
``ensemble``     variance of B bootstrap policies' actions, averaged over action dimensions
                 (EnsembleDAgger's baseline; B=5 by default)
===============  ==============================================================================

Cost (numpy inference, one core, 60-demo ``pick_and_place`` bundle; ``score`` of 1 / 1000
states; ``aril bench`` times the whole monitor step): ``dae`` 10 us / 0.13 ms;
``dae_rollout`` T=5 81 us / 7 ms; ``mc_dropout`` K=5 27 us / 5 ms, K=20 41 us / 18 ms;
``ensemble`` B=5 21 us / 1.8 ms. The K passes and the B members are independent, so they run
as one batched call. A rollout's T steps depend on each other and cannot: at batch 1 each
imagined step is ~16 small numpy calls (3 policy and 5 dynamics layers), each costing a
fixed ~0.3-1.4 us whatever its size, which is why the rollout costs more than either
baseline there, though fewer multiplications than K=20 passes. At large batches the
multiplications dominate and it is cheaper than K=20 dropout passes.

Thresholds (:class:`Threshold`): ``multiple`` is the paper's rule, k times the mean score
of the same estimator on the training states (Table 3: 1.5x / 6x for 1 cube, 1.1x for
2 cubes); ``quantile`` is a conformal-style calibration on held-out expert states.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from aril.settings import DEFAULT_HORIZON, Gate, params_key

if TYPE_CHECKING:
    from aril.bundle import ModelBundle
    from aril.inference import FastNets


class Estimator(Protocol):
    """Scores states: higher is less familiar.

    The built-in estimators also have ``act_and_score(states) -> (actions, scores)``: the
    bundle's actions (bit-identical to :meth:`aril.bundle.ModelBundle.act`) and the scores in one
    pass, sharing the normalised state and, for ``dae_rollout``, the first imagined step's
    policy call. :class:`aril.monitor.Monitor` uses it when an estimator has it; an estimator
    without it only needs :meth:`score`.
    """

    name: str
    """Registry name."""
    params: dict[str, Any]
    """The parameters it was made with (``make_estimator(name, bundle, **params)``)."""

    @property
    def key(self) -> str:
        """Name plus the parameters that change the score's distribution (train-set
        statistics are stored under it)."""
        ...

    def score(self, states: np.ndarray) -> np.ndarray:
        """Scores ``(B,)`` float64 of raw flat states ``(B, state_dim)``."""
        ...


class _RowScorer:
    """What the per-state estimators share: they score the bundle's work rows
    (:meth:`aril.inference.FastNets.rows`), so that acting and scoring a state normalise it once."""

    name: str
    params: dict[str, Any]
    bundle: ModelBundle

    @property
    def key(self) -> str:
        """See :class:`Estimator`."""
        return params_key(self.name, self.params)

    def _score_rows(self, rows: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def score(self, states: np.ndarray) -> np.ndarray:
        """See :class:`Estimator`."""
        return self._score_rows(self.bundle.fast.rows(self.bundle.check_states(states)))

    def act_and_score(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """See :class:`Estimator`."""
        f = self.bundle.fast
        rows = f.rows(self.bundle.check_states(states))
        return f.act_rows(rows).astype(np.float64), self._score_rows(rows)


class _DaeError:
    """The DAE error of work rows, optionally on a noise-corrupted input.

    Shared by ``dae`` and ``dae_rollout`` so that a rollout of horizon 0 is exactly ``dae``.
    """

    def __init__(self, fast: FastNets, noise_std: float, seed: int) -> None:
        self.fast = fast
        self.noise_std = float(noise_std)
        if self.noise_std < 0:
            raise ValueError(f"noise_std must be >= 0, got {noise_std}")
        self.rng = np.random.default_rng(seed)

    def __call__(self, rows: np.ndarray) -> np.ndarray:
        return self.fast.dae_error_rows(rows, self.rng, self.noise_std)


class DaeScore(_RowScorer):
    """``dae``: the DAE error on the current state.

    Args:
        bundle: the trained bundle.
        noise_std: input noise at scoring time; default the config's ``dae_score_noise_std``
            (0: score the clean state, as the paper does).
        seed: seed of that noise.
    """

    name = "dae"

    def __init__(self, bundle: ModelBundle, noise_std: float | None = None, seed: int = 0):
        self.bundle = bundle
        noise = bundle.config.dae_score_noise_std if noise_std is None else noise_std
        self.params: dict[str, Any] = {"noise_std": float(noise)} if noise else {}
        self._err = _DaeError(bundle.fast, noise, seed)

    def _score_rows(self, rows: np.ndarray) -> np.ndarray:
        return self._err(rows).astype(np.float64)


class DaeRolloutScore:
    """``dae_rollout``: Algorithm 2, the mean DAE error along an imagined rollout.

    From each state the bundle's own policy (the one that acts) and dynamics model imagine
    ``horizon`` steps ahead (:meth:`aril.inference.FastNets.rollout`); all states of the batch roll
    forward together, and the DAE then scores every imagined state of every row in one
    batched call (it does not feed back into the rollout).

    Which states are averaged: with ``include_current`` (default) ``s_t .. s_{t+T}``, T + 1
    states, so that ``horizon=0`` is exactly ``dae``. Without it ``s_{t+1} .. s_{t+T}``, only
    imagined states (``horizon=0`` then falls back to ``dae``). Algorithm 2 as printed
    averages ``s_t .. s_{t+T-1}``, which never scores the last state it imagines; we score it.

    Args:
        bundle: the trained bundle.
        horizon: imagined steps T (Table 3 uses 5).
        include_current: include the current, real state in the average.
        noise_std, seed: DAE scoring noise, as for :class:`DaeScore`.
    """

    name = "dae_rollout"

    def __init__(
        self,
        bundle: ModelBundle,
        horizon: int = DEFAULT_HORIZON,
        include_current: bool = True,
        noise_std: float | None = None,
        seed: int = 0,
    ) -> None:
        if not isinstance(horizon, int | np.integer) or isinstance(horizon, bool) or horizon < 0:
            raise ValueError(f"horizon must be an integer >= 0, got {horizon!r}")
        if horizon > 0 and bundle.dynamics is None:
            # Not at the top: aril.inference loads torch, which importing this module (and
            # aril.monitor, aril.evaluate) does not; with a bundle in hand it is loaded anyway.
            from aril.inference import NO_DYNAMICS

            raise ValueError(NO_DYNAMICS)
        self.bundle = bundle
        self.horizon = int(horizon)
        self.include_current = bool(include_current)
        noise = bundle.config.dae_score_noise_std if noise_std is None else noise_std
        self.params: dict[str, Any] = {"horizon": self.horizon}
        if not self.include_current:
            self.params["include_current"] = False
        if noise:
            self.params["noise_std"] = float(noise)
        self._err = _DaeError(bundle.fast, noise, seed)

    @property
    def key(self) -> str:
        """See :class:`Estimator`."""
        return params_key(self.name, self.params)

    def _run(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = self.bundle.check_states(states)
        f = self.bundle.fast
        b, T = s.shape[0], self.horizon
        x = f.rollout(s, T)
        if T == 0:
            f.act_rows(x[0])  # the monitor's action; a rollout of 0 steps does not need it
        skip = 0 if (T == 0 or self.include_current) else 1
        scored = x[skip:].reshape(-1, f.width)
        err = self._err(scored).reshape(T + 1 - skip, b)
        # float64 accumulation over the imagined steps, in step order.
        return x[0], err.sum(axis=0, dtype=np.float64) / (T + 1 - skip)

    def score(self, states: np.ndarray) -> np.ndarray:
        """See :class:`Estimator`."""
        return self._run(states)[1]

    def act_and_score(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """See :class:`Estimator`: the action is the first imagined step's."""
        first, u = self._run(states)
        return self.bundle.fast.action_part(first).astype(np.float64), u


class McDropoutScore(_RowScorer):
    """``mc_dropout``: spread of K stochastic passes of the dropout-trained baseline policy.

    The K passes run as one batched call (the first layer, the same for every pass, once).
    The score is the (population) std over passes, averaged over the 4 action dimensions.

    Args:
        bundle: a bundle with a ``mc_dropout`` policy.
        passes: K; default the config's ``mc_dropout_passes`` (5, as the authors' baseline).
        seed: seed of the dropout masks.
    """

    name = "mc_dropout"

    def __init__(self, bundle: ModelBundle, passes: int | None = None, seed: int = 0) -> None:
        _require(bundle, "mc_dropout")
        k = bundle.config.mc_dropout_passes if passes is None else passes
        if not isinstance(k, int | np.integer) or isinstance(k, bool) or k < 2:
            raise ValueError(f"passes must be an integer >= 2, got {k!r}")
        self.bundle = bundle
        self.passes = int(k)
        self.params: dict[str, Any] = {"passes": self.passes}
        self.rng = np.random.default_rng(seed)

    def _score_rows(self, rows: np.ndarray) -> np.ndarray:
        f = self.bundle.fast
        a = f.mc_dropout.sample(f.state_part(rows), self.passes, self.rng)  # type: ignore[union-attr]
        return _spread(a, std=True)


class EnsembleScore(_RowScorer):
    """``ensemble``: variance of the bootstrap ensemble's actions, averaged over dimensions."""

    name = "ensemble"

    def __init__(self, bundle: ModelBundle) -> None:
        _require(bundle, "ensemble")
        self.bundle = bundle
        self.params: dict[str, Any] = {}

    def _score_rows(self, rows: np.ndarray) -> np.ndarray:
        f = self.bundle.fast
        a = f.ensemble.forward(f.state_part(rows))  # type: ignore[union-attr]
        return _spread(a, std=False)


def _spread(a: np.ndarray, std: bool) -> np.ndarray:
    """Population variance (``std``: standard deviation) over axis 0 of ``a`` ``(K, B, A)``,
    averaged over the last axis: ``(B,)`` float64.

    The same two passes as ``np.var`` (mean, then mean squared deviation), written as small
    matrix products: at batch 1 ``np.var`` / ``np.mean`` cost ~10 us of Python each.
    """
    k, b, n = a.shape
    flat = a.reshape(k, b * n)
    w = np.full(k, 1.0 / k, dtype=a.dtype)
    d = flat - w.dot(flat)
    np.multiply(d, d, out=d)
    v = w.dot(d)
    if std:
        np.sqrt(v, out=v)
    return v.reshape(b, n).dot(np.full(n, 1.0 / n, dtype=a.dtype)).astype(np.float64)


def _require(bundle: ModelBundle, net: str) -> None:
    if getattr(bundle, net) is None:
        raise ValueError(
            f"the model bundle has no {net} network; train it with --set train_{net}=true "
            f"(TrainConfig.train_{net}) or add it with aril.train.train_baselines(bundle)"
        )


ESTIMATORS: dict[str, Callable[..., Estimator]] = {
    "dae": DaeScore,
    "dae_rollout": DaeRolloutScore,
    "mc_dropout": McDropoutScore,
    "ensemble": EnsembleScore,
}
"""Estimator constructors by name: ``ctor(bundle, **params)``."""


def make_estimator(name: str, bundle: ModelBundle, **params: Any) -> Estimator:
    """Build estimator ``name`` on ``bundle``.

    Raises:
        ValueError: unknown name (the message lists the valid ones), a parameter the
            estimator does not take, or a bundle without the network it needs.
    """
    try:
        ctor = ESTIMATORS[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown estimator {name!r}; valid estimators: {', '.join(ESTIMATORS)}"
        ) from None
    _call_checked("estimator", name, ctor, 1, params)
    return ctor(bundle, **params)


# --- train-set statistics --------------------------------------------------------------------

STATS_CHUNK = 4096
"""Rows scored per call when computing train-set statistics (bounds the buffers)."""

STANDARD_ESTIMATORS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("dae", {}),
    ("dae_rollout", {"horizon": 5}),
    ("mc_dropout", {}),
    ("ensemble", {}),
)
"""Estimators whose train-set statistics :func:`aril.train.fit` records in every bundle (the
baselines only when trained). Others are computed on first use and cached in the bundle."""


def score_all(estimator: Estimator, states: np.ndarray, chunk: int = STATS_CHUNK) -> np.ndarray:
    """Score many states in chunks of ``chunk`` rows."""
    s = np.asarray(states)
    return np.concatenate(
        [estimator.score(s[i : i + chunk]) for i in range(0, len(s), chunk)] or [np.zeros(0)]
    )


def train_score_stats(bundle: ModelBundle, estimator: Estimator) -> dict[str, float]:
    """Statistics of ``estimator``'s score on the bundle's training states (cached).

    A fresh estimator with the same parameters and seed 0 computes them, so the statistics
    do not depend on what the given estimator scored before.

    Returns:
        ``{"mean", "std", "median", "q95", "max", "n"}``.
    """
    key = estimator.key
    if key not in bundle.score_stats:
        fresh = make_estimator(estimator.name, bundle, **estimator.params)
        u = score_all(fresh, bundle.train_states)
        bundle.score_stats[key] = {
            "mean": float(u.mean()),
            "std": float(u.std()),
            "median": float(np.median(u)),
            "q95": float(np.quantile(u, 0.95)),
            "max": float(u.max()),
            "n": int(u.size),
        }
    return bundle.score_stats[key]


def record_train_stats(bundle: ModelBundle) -> None:
    """Compute the train-set statistics of :data:`STANDARD_ESTIMATORS` into the bundle."""
    for name, params in STANDARD_ESTIMATORS:
        if name in ("mc_dropout", "ensemble") and getattr(bundle, name) is None:
            continue
        if name == "dae_rollout" and bundle.dynamics is None:
            continue
        train_score_stats(bundle, make_estimator(name, bundle, **params))


# --- thresholds ------------------------------------------------------------------------------


def alarms(scores: np.ndarray, value: float) -> np.ndarray:
    """The one alarm rule: a score alarms when it is not at or below ``value``.

    Every alarm decision of aril goes through here (or :func:`is_alarm`), so that they all
    agree: a score above the threshold alarms, and so does a NaN score (fail-safe: a state
    the estimator cannot vouch for is never waved through).
    """
    return ~(np.asarray(scores, dtype=np.float64) <= value)


def is_alarm(score: float, value: float) -> bool:
    """:func:`alarms` for one score."""
    return not score <= value


@dataclass(frozen=True)
class Threshold:
    """An alarm threshold: a state alarms when its score is above :attr:`value`."""

    value: float
    """Scores strictly above this raise an alarm (``inf``: never)."""
    rule: str
    """The rule that set it, a key of :data:`THRESHOLD_RULES`."""
    estimator: str
    """Key of the estimator it was calibrated for."""
    params: dict[str, Any] = field(default_factory=dict)
    """How it was set: ``k`` and ``train_mean`` (multiple); ``alpha``, ``n``, ``rank`` and
    ``realised_rate`` on the calibration states (quantile)."""

    def __post_init__(self) -> None:
        if self.rule not in THRESHOLD_RULES:
            raise ValueError(
                f"threshold rule must be one of {', '.join(THRESHOLD_RULES)}, got {self.rule!r}"
            )
        if not isinstance(self.value, int | float) or math.isnan(self.value):
            raise ValueError(f"threshold value must be a number, got {self.value!r}")
        object.__setattr__(self, "value", float(self.value))

    def alarms(self, scores: np.ndarray) -> np.ndarray:
        """Boolean alarms for ``scores`` (:func:`alarms`; a NaN score alarms)."""
        return alarms(scores, self.value)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (``inf`` is stored as the string ``"inf"``)."""
        v = self.value if math.isfinite(self.value) else "inf"
        return {
            "value": v,
            "rule": self.rule,
            "estimator": self.estimator,
            "params": dict(self.params),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Threshold:
        """Inverse of :meth:`to_dict`."""
        v = d["value"]
        return cls(
            math.inf if v == "inf" else float(v),
            d["rule"],
            d["estimator"],
            dict(d.get("params", {})),
        )


@dataclass(frozen=True)
class Calibration:
    """Held-out expert states that a calibrated threshold rule needs (never trained on)."""

    states: np.ndarray
    """Raw flat states ``(n, state_dim)``."""
    episodes: np.ndarray
    """The trajectory index of each state ``(n,)``."""

    @classmethod
    def from_dataset(cls, dataset: Any) -> Calibration:
        """The states of a :class:`aril.data.DemoDataset` and their trajectory indices."""
        arr = dataset.arrays()
        return cls(arr["states"], arr["traj_index"])


def multiple_threshold(bundle: ModelBundle, estimator: Estimator, k: float) -> Threshold:
    """The paper's rule: ``k`` times the mean score of ``estimator`` on the training states.

    Table 3 uses k = 1.5 (1 cube, no rollouts), 6 (1 cube, 5-step rollouts) and 1.1 (2 cubes);
    the authors' failure-prediction code used 8 (1 cube) and 2.2 (2 cubes).
    """
    if isinstance(k, bool) or not isinstance(k, int | float) or not k > 0:
        raise ValueError(f"threshold multiple k must be a positive number, got {k!r}")
    mean = train_score_stats(bundle, estimator)["mean"]
    return Threshold(
        float(k) * mean, "multiple", estimator.key, {"k": float(k), "train_mean": mean}
    )


def quantile_threshold(
    estimator: Estimator,
    states: np.ndarray,
    alpha: float,
    episodes: np.ndarray | None = None,
) -> Threshold:
    """Conformal-style threshold: at most a fraction ``alpha`` of familiar states alarm.

    ``states`` are held-out expert states (not trained on). With their ``n`` scores sorted,
    the threshold is the ``ceil((n + 1)(1 - alpha))``-th smallest; for a fresh state
    exchangeable with them, P(score > threshold) <= alpha. If that rank exceeds ``n`` (too
    few states for this alpha), the threshold is ``inf`` and never alarms. States from one
    trajectory are correlated, so the guarantee holds only approximately for them.

    With ``episodes`` (the trajectory index of each state), the unit is the episode
    instead: each held-out trajectory is reduced to its peak score, and at most a fraction
    ``alpha`` of fresh expert *episodes* raise an alarm anywhere. That is the rate that
    matters when an alarm stops an episode: a per-state rate of alpha compounds over an
    episode's tens of steps into a far larger per-episode rate.

    Returns:
        The threshold (rule ``quantile`` or ``quantile_episode``), with ``realised_rate``:
        the fraction of the calibration states (or episodes) above it.
    """
    if isinstance(alpha, bool) or not isinstance(alpha, int | float) or not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha must be in (0, 1), got {alpha!r}")
    u = score_all(estimator, states)
    rule = "quantile"
    if episodes is not None:
        ep = np.asarray(episodes)
        if ep.shape != u.shape:
            raise ValueError(f"episodes must give one index per state, got shape {ep.shape}")
        _, inverse = np.unique(ep, return_inverse=True)
        peaks = np.full(int(inverse.max()) + 1 if inverse.size else 0, -np.inf)
        np.maximum.at(peaks, inverse, u)
        u, rule = peaks, "quantile_episode"
    u = np.sort(u)
    n = int(u.size)
    if n == 0:
        raise ValueError("quantile_threshold needs at least one calibration state")
    rank = math.ceil((n + 1) * (1.0 - alpha))
    value = float(u[rank - 1]) if rank <= n else math.inf
    realised = float(np.mean(alarms(u, value)))
    return Threshold(
        value,
        rule,
        estimator.key,
        {"alpha": float(alpha), "n": n, "rank": rank, "realised_rate": realised},
    )


def _needs(calibration: Calibration | None, rule: str) -> Calibration:
    if calibration is None:
        raise ValueError(
            f"threshold rule {rule!r} needs calibration states (held-out expert "
            "demonstrations), and none were given"
        )
    return calibration


def _multiple_rule(bundle, estimator, calibration, *, k: float) -> Threshold:
    return multiple_threshold(bundle, estimator, k)


def _quantile_rule(bundle, estimator, calibration, *, alpha: float) -> Threshold:
    return quantile_threshold(estimator, _needs(calibration, "quantile").states, alpha)


def _quantile_episode_rule(bundle, estimator, calibration, *, alpha: float) -> Threshold:
    c = _needs(calibration, "quantile_episode")
    return quantile_threshold(estimator, c.states, alpha, episodes=c.episodes)


CALIBRATED_RULES = frozenset({"quantile", "quantile_episode"})
"""Rules that need :class:`Calibration` states (held-out expert demonstrations)."""

ThresholdRule = Callable[..., Threshold]
"""``rule(bundle, estimator, calibration, **params) -> Threshold``."""

THRESHOLD_RULES: dict[str, ThresholdRule] = {
    "multiple": _multiple_rule,
    "quantile": _quantile_rule,
    "quantile_episode": _quantile_episode_rule,
}
"""Threshold rules by name. ``multiple`` (k): k times the estimator's train-set mean, the
paper's rule; ``quantile`` (alpha): the conformal quantile of held-out expert states;
``quantile_episode`` (alpha): the same over held-out episodes' peak scores."""


def _call_checked(kind: str, name: str, fn: Callable[..., Any], skip: int, params: dict):
    accepted = [
        p.name
        for p in list(inspect.signature(fn).parameters.values())[skip:]
        if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
    ]
    bad = sorted(set(params) - set(accepted))
    if bad:
        raise ValueError(
            f"{kind} {name!r} takes no parameter {', '.join(bad)}; it takes "
            f"{', '.join(accepted) or 'none'}"
        )
    return accepted


def make_threshold(
    rule: str,
    bundle: ModelBundle,
    estimator: Estimator,
    calibration: Calibration | None = None,
    **params: Any,
) -> Threshold:
    """Set a threshold for ``estimator`` on ``bundle`` with rule ``rule``.

    Raises:
        ValueError: an unknown rule (the message lists the valid ones), a parameter the
            rule does not take, or a calibrated rule without calibration states.
    """
    try:
        fn = THRESHOLD_RULES[rule]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown threshold rule {rule!r}; valid rules: {', '.join(THRESHOLD_RULES)}"
        ) from None
    _call_checked("threshold rule", rule, fn, 3, params)
    return fn(bundle, estimator, calibration, **params)


ESTIMATOR_NEEDS: dict[str, Callable[[dict[str, Any]], tuple[bool, dict[str, Any]]]] = {
    "dae": lambda params: (False, {}),
    "dae_rollout": lambda params: (int(params.get("horizon", DEFAULT_HORIZON)) > 0, {}),
    "mc_dropout": lambda params: (False, {"train_mc_dropout": True}),
    "ensemble": lambda params: (False, {"train_ensemble": True}),
}
"""What each estimator needs trained: ``params -> (dynamics model, TrainConfig changes)``.
An estimator missing here needs nothing beyond the policy and the DAE."""


def missing_networks(gate: Gate, bundle: ModelBundle) -> list[str]:
    """The baseline networks (``mc_dropout``, ``ensemble``) that ``gate``'s estimator scores
    with and ``bundle`` lacks: what :func:`aril.train.train_baselines` must add first."""
    _, extra = gate_training(gate)
    nets = [k.removeprefix("train_") for k in extra]
    return [n for n in nets if getattr(bundle, n, None) is None]


def gate_training(gate: Gate) -> tuple[bool, dict[str, Any]]:
    """Whether ``gate``'s estimator needs the dynamics model, and the
    :class:`~aril.config.TrainConfig` changes that train the networks it scores with."""
    need = ESTIMATOR_NEEDS.get(gate.estimator)
    return (False, {}) if need is None else need(dict(gate.params))


def build_gate(
    gate: Gate, bundle: ModelBundle, calibration: Calibration | None = None
) -> tuple[Estimator, Threshold]:
    """The estimator and threshold of ``gate`` on a trained ``bundle``."""
    est = make_estimator(gate.estimator, bundle, **gate.params)
    return est, make_threshold(gate.rule, bundle, est, calibration, **gate.rule_params)


__all__ = [
    "CALIBRATED_RULES",
    "ESTIMATORS",
    "ESTIMATOR_NEEDS",
    "STANDARD_ESTIMATORS",
    "THRESHOLD_RULES",
    "Calibration",
    "DaeRolloutScore",
    "DaeScore",
    "EnsembleScore",
    "Estimator",
    "McDropoutScore",
    "Threshold",
    "alarms",
    "build_gate",
    "gate_training",
    "is_alarm",
    "make_estimator",
    "make_threshold",
    "missing_networks",
    "multiple_threshold",
    "quantile_threshold",
    "record_train_stats",
    "score_all",
    "train_score_stats",
]
