"""Alarm thresholds: the one alarm rule, :class:`Threshold`, calibration states and the
threshold-rule registry.

``multiple`` is the paper's rule, k times the mean score of the same estimator on the
training states (Table 3: 1.5x / 6x for 1 cube, 1.1x for 2 cubes); ``quantile`` and
``quantile_episode`` are conformal-style calibrations on held-out expert states; ``thrifty``
is ThriftyDAgger's quantile on states held out from the baselines' training; ``fixed`` and
``at_step`` set the threshold outright (the controls of active learning).

``success_max`` and ``success_band`` are the failure-prediction protocol of FAIL-Detect and
FIPER: calibrated on the *policy's own successful rollouts* (a :class:`Calibration` with
``source="policy_success"``, from :meth:`Calibration.from_episodes`), as a one-sided
conformal quantile of the episode's running-max score, constant or per step. A per-step
threshold is a :class:`Threshold` with a :attr:`Threshold.band`; :func:`alarms` stays the
one alarm rule, with one threshold value per score.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from aril.data.holdout import THRIFTY_TARGET_RATE, baseline_rows
from aril.gate.estimators import (
    Estimator,
    _call_checked,
    is_temporal,
    score_all,
    score_episode,
    train_score_stats,
)

if TYPE_CHECKING:
    from aril.learn.bundle import ModelBundle

# --- thresholds ------------------------------------------------------------------------------


def alarms(scores: np.ndarray, value: float | np.ndarray) -> np.ndarray:
    """The one alarm rule: a score alarms when it is not at or below ``value``.

    Every alarm decision of aril goes through here (or :func:`is_alarm`), so that they all
    agree: a score above the threshold alarms, and so does a NaN score (fail-safe: a state
    the estimator cannot vouch for is never waved through). ``value`` is one threshold, or
    one per score (a time-varying threshold at each score's step, :meth:`Threshold.values_at`).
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
    band: tuple[float, ...] = ()
    """A time-varying threshold: the value at step ``t`` of an episode is ``band[t]``, and
    :attr:`value` from the band's end on (empty: :attr:`value` at every step)."""

    def __post_init__(self) -> None:
        if self.rule not in THRESHOLD_RULES:
            raise ValueError(
                f"threshold rule must be one of {', '.join(THRESHOLD_RULES)}, got {self.rule!r}"
            )
        if not isinstance(self.value, int | float) or math.isnan(self.value):
            raise ValueError(f"threshold value must be a number, got {self.value!r}")
        object.__setattr__(self, "value", float(self.value))
        band = tuple(float(b) for b in self.band)
        if any(math.isnan(b) for b in band):
            raise ValueError("a threshold band must hold numbers, got NaN")
        object.__setattr__(self, "band", band)

    @property
    def varies(self) -> bool:
        """Whether the threshold depends on the step index (it has a :attr:`band`)."""
        return bool(self.band)

    def values_at(self, steps: np.ndarray) -> np.ndarray:
        """The threshold at each step index ``steps`` ``(B,)`` (float64)."""
        t = np.asarray(steps)
        if not self.band:
            return np.full(t.shape, self.value)
        if t.size and (not np.all(np.isfinite(t)) or t.min() < 0):
            raise ValueError(f"step indices must be >= 0, got {t.min()}")
        band = np.append(np.asarray(self.band), self.value)
        return band[np.minimum(t.astype(np.int64), len(self.band))]

    def alarms(self, scores: np.ndarray, steps: np.ndarray | None = None) -> np.ndarray:
        """Boolean alarms for ``scores`` (:func:`alarms`; a NaN score alarms).

        ``steps``: the step index of each score in its episode, which a time-varying
        threshold (:attr:`varies`) needs and a constant one ignores.
        """
        if not self.band:
            return alarms(scores, self.value)
        if steps is None:
            raise ValueError(
                f"the {self.rule!r} threshold varies with the step: give each score's step index"
            )
        return alarms(scores, self.values_at(steps))

    def episode_alarms(self, scores: np.ndarray) -> np.ndarray:
        """Alarms of one whole episode's scores, in step order (steps 0, 1, ...)."""
        u = np.asarray(scores, dtype=np.float64)
        return self.alarms(u, np.arange(u.shape[0]))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (``inf`` is stored as the string ``"inf"``)."""
        v = self.value if math.isfinite(self.value) else "inf"
        out = {
            "value": v,
            "rule": self.rule,
            "estimator": self.estimator,
            "params": dict(self.params),
        }
        if self.band:
            out["band"] = [b if math.isfinite(b) else "inf" for b in self.band]
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Threshold:
        """Inverse of :meth:`to_dict`."""
        v = d["value"]
        return cls(
            math.inf if v == "inf" else float(v),
            d["rule"],
            d["estimator"],
            dict(d.get("params", {})),
            tuple(math.inf if b == "inf" else float(b) for b in d.get("band", ())),
        )


CALIBRATION_SOURCES = ("expert", "policy_success", "policy_attempts")
"""What a :class:`Calibration` holds: held-out expert demonstrations, the policy's own
successful rollouts (the ``success_*`` rules), or every attempt of the policy's last round of
active learning, each up to its end or its alarm (the ``attempt_rate`` rule)."""


@dataclass(frozen=True)
class Calibration:
    """Held-out states that a calibrated threshold rule needs (never trained on): expert
    demonstrations, or the policy's own successful rollouts."""

    states: np.ndarray
    """Raw flat states ``(n, state_dim)``, each episode's in step order."""
    episodes: np.ndarray
    """The trajectory index of each state ``(n,)``."""
    source: str = "expert"
    """One of :data:`CALIBRATION_SOURCES`."""

    def __post_init__(self) -> None:
        if self.source not in CALIBRATION_SOURCES:
            raise ValueError(
                f"calibration source must be one of {', '.join(CALIBRATION_SOURCES)}, "
                f"got {self.source!r}"
            )

    @classmethod
    def from_dataset(cls, dataset: Any) -> Calibration:
        """The states of a :class:`aril.data.demos.DemoDataset` and their trajectory indices."""
        arr = dataset.arrays()
        return cls(arr["states"], arr["traj_index"])

    @classmethod
    def from_episodes(cls, episodes: list[np.ndarray], source: str = "policy_success"):
        """Episodes' states ``(steps_e, state_dim)`` each, in step order (e.g. the policy's
        successful rollouts on the calibration stream, :mod:`aril.experiments.fp_protocol`)."""
        eps = [np.asarray(e, dtype=np.float64) for e in episodes if len(e)]
        if not eps:
            raise ValueError("a calibration needs at least one non-empty episode")
        index = np.concatenate([np.full(len(e), i) for i, e in enumerate(eps)])
        return cls(np.concatenate(eps), index, source)

    def split(self) -> list[np.ndarray]:
        """The states of each episode, in order of first appearance."""
        ep = np.asarray(self.episodes)
        _, first = np.unique(ep, return_index=True)
        return [self.states[ep == ep[i]] for i in np.sort(first)]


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


def _check_alpha(alpha: Any) -> float:
    if isinstance(alpha, bool) or not isinstance(alpha, int | float) or not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha must be in (0, 1), got {alpha!r}")
    return float(alpha)


def conformal_upper(values: np.ndarray, alpha: float) -> tuple[float, int]:
    """The one-sided conformal quantile of ``values`` ``(n,)`` (or of each column of
    ``(n, T)``): the ``ceil((n + 1)(1 - alpha))``-th smallest, ``inf`` if that rank is
    above ``n``. For a fresh value exchangeable with them, P(value > it) <= alpha.

    Returns:
        The quantile (an array for 2-D input) and the rank.
    """
    v = np.sort(np.asarray(values, dtype=np.float64), axis=0)
    n = int(v.shape[0])
    if n == 0:
        raise ValueError("a conformal quantile needs at least one calibration value")
    rank = math.ceil((n + 1) * (1.0 - alpha))
    if rank > n:
        return (np.full(v.shape[1:], math.inf) if v.ndim > 1 else math.inf), rank
    q = v[rank - 1]
    return (q if v.ndim > 1 else float(q)), rank


def running_max_matrix(episode_scores: list[np.ndarray]) -> np.ndarray:
    """Each episode's running-max score ``(n, T_max)``, an episode that ended before
    ``T_max`` carrying its final (whole-episode) maximum to the end.

    A success that ended at step L would have been done: had it gone on, its alarm could
    only have come from a larger score, so its maximum so far is the least it contributes.
    """
    if not episode_scores or any(len(u) == 0 for u in episode_scores):
        raise ValueError("every calibration episode needs at least one score")
    t_max = max(len(u) for u in episode_scores)
    out = np.empty((len(episode_scores), t_max))
    for i, u in enumerate(episode_scores):
        m = np.maximum.accumulate(np.asarray(u, dtype=np.float64))
        out[i, : len(m)] = m
        out[i, len(m) :] = m[-1]
    return out


def _success_scores(estimator: Estimator, calibration: Calibration | None, rule: str):
    """The calibration successes' scores, episode by episode (a temporal estimator gets
    each state's step index)."""
    c = _needs(calibration, rule)
    if c.source != "policy_success":
        raise ValueError(
            f"threshold rule {rule!r} calibrates on the policy's own successful rollouts "
            f"(Calibration.from_episodes), got a calibration of {c.source!r} states"
        )
    return [score_episode(estimator, e) for e in c.split()]


def success_max_threshold(
    estimator: Estimator, calibration: Calibration, alpha: float
) -> Threshold:
    """Constant one-sided conformal threshold on the running max of successful rollouts.

    Each calibration success is reduced to its peak score; the threshold is their conformal
    quantile (:func:`conformal_upper`), so that a fresh success of the same policy raises an
    alarm anywhere with probability at most ``alpha``. With ``time_only`` the peak is the
    success's last step index, so the rule reads "alarm when not solved by the
    ``(1 - alpha)`` conformal quantile of the successes' lengths".
    """
    a = _check_alpha(alpha)
    scores = _success_scores(estimator, calibration, "success_max")
    peaks = np.array([float(np.max(u)) for u in scores])
    value, rank = conformal_upper(peaks, a)
    return Threshold(
        value,
        "success_max",
        estimator.key,
        {
            "alpha": a,
            "n": int(peaks.size),
            "rank": rank,
            "realised_rate": float(np.mean(alarms(peaks, value))),
        },
    )


def success_band_threshold(
    estimator: Estimator, calibration: Calibration, alpha: float
) -> Threshold:
    """Time-varying one-sided conformal band (FAIL-Detect's): at each step ``t`` the
    conformal quantile, across the calibration successes, of their running max up to ``t``
    (:func:`running_max_matrix`).

    The guarantee is per step: for each ``t``, a fresh success's running max at ``t``
    exceeds ``band[t]`` with probability at most ``alpha``. Over a whole episode the false
    alarms of different steps add up, so the episode-level rate can exceed ``alpha``; the
    failure-prediction protocol measures it on the test successes. The band never falls
    (a quantile of non-decreasing columns), so a score's first alarm is the first step
    whose *score* (not only its running max) is above the band; past the longest
    success it is constant and equals the :func:`success_max_threshold` value.
    """
    a = _check_alpha(alpha)
    scores = _success_scores(estimator, calibration, "success_band")
    m = running_max_matrix(scores)
    band, rank = conformal_upper(m, a)
    band = np.asarray(band, dtype=np.float64)
    realised = float(np.mean(np.any(alarms(m, band[None, :]), axis=1)))
    return Threshold(
        float(band[-1]),
        "success_band",
        estimator.key,
        {"alpha": a, "n": int(m.shape[0]), "rank": rank, "realised_rate": realised},
        tuple(band.tolist()),
    )


def thrifty_held_out(bundle: ModelBundle, target_rate: Any, who: str) -> tuple[float, np.ndarray]:
    """``target_rate`` checked, and the rows of the bundle's training states held out from
    its networks (:func:`aril.data.holdout.baseline_rows`): what a threshold set by
    ThriftyDAgger's rule needs (``who`` names it in the errors).

    Raises:
        ValueError: ``target_rate`` outside (0, 1), or a bundle trained with no hold-out.
    """
    r = target_rate
    if isinstance(r, bool) or not isinstance(r, int | float) or not 0.0 < r < 1.0:
        raise ValueError(f"target_rate must be in (0, 1), got {r!r}")
    held = baseline_rows(int(bundle.train_states.shape[0]), bundle.config)[1]
    if held.size == 0:
        raise ValueError(
            f"{who} needs training states held out from the baselines; "
            f"train with baseline_holdout > 0 (ThriftyDAgger: 0.1), got "
            f"{bundle.config.baseline_holdout!r}"
        )
    return float(r), held


def thrifty_threshold(
    bundle: ModelBundle, estimator: Estimator, target_rate: float = THRIFTY_TARGET_RATE
) -> Threshold:
    """ThriftyDAgger's switch-to-human threshold: the ``(1 - target_rate)`` quantile of the
    estimator's scores on the training states held out from the baselines.

    As in their code, the held-out scores are sorted and the threshold is the one at index
    ``int((1 - target_rate) * n)`` (0-based); the held-out rows are
    :func:`aril.data.holdout.baseline_rows` of the bundle's config (a random 10% of the states
    with ``baseline_holdout = 0.1``), which the ``ensemble`` and ``mc_dropout`` networks
    never trained on. The policy that acts and the DAE trained on every state.

    Raises:
        ValueError: ``target_rate`` outside (0, 1), or a bundle trained with no hold-out.
    """
    r, held = thrifty_held_out(bundle, target_rate, "threshold rule 'thrifty'")
    u = score_all(estimator, bundle.train_states[held])
    value, rule, key, stats = _rate_quantile(u, r, "thrifty", estimator)
    return Threshold(value, rule, key, {"target_rate": float(r), **stats})


def _rate_quantile(
    scores: Any, rate: float, rule: str, estimator: Estimator
) -> tuple[float, str, str, dict[str, Any]]:
    """ThriftyDAgger's ``(1 - rate)`` quantile of ``scores`` (sorted, index
    ``int((1 - rate) * n)``): the value, rule, estimator key and the params it states (``n``,
    ``index``, ``realised_rate``); a caller adds its own params to them."""
    u = np.sort(np.asarray(scores, dtype=np.float64))
    n = int(u.size)
    idx = min(n - 1, int((1.0 - float(rate)) * n))
    value = float(u[idx])
    stats = {"n": n, "index": idx, "realised_rate": float(np.mean(alarms(u, value)))}
    return value, rule, estimator.key, stats


def attempt_rate_threshold(
    estimator: Estimator, calibration: Calibration | None, rate: float
) -> Threshold:
    """The threshold at which a share ``rate`` of the calibration episodes would have
    alarmed: the ``(1 - rate)`` quantile of their peak scores (sorted, index
    ``int((1 - rate) * n)``, as :func:`thrifty_threshold`).

    Inside an active-learning loop (:mod:`aril.loop.algorithms`) the episodes are the policy's own
    attempts of the previous round, scored afresh by the networks just retrained (source
    ``policy_attempts``), so that the rule targets an alarm rate *per attempt*, the quantity
    the budget is spent in, instead of per state. Before any round, held-out expert states
    stand in. An attempt that alarmed was cut at its alarm, so its peak is the peak up to
    there.

    Raises:
        ValueError: ``rate`` outside (0, 1), or no calibration episodes.
    """
    r = rate
    if isinstance(r, bool) or not isinstance(r, int | float) or not 0.0 < r < 1.0:
        raise ValueError(f"attempt_rate needs a rate in (0, 1), got {r!r}")
    eps = _needs(calibration, "attempt_rate").split()
    peaks = [float(np.max(score_episode(estimator, e))) for e in eps]
    value, rule, key, stats = _rate_quantile(peaks, r, "attempt_rate", estimator)
    source = calibration.source  # type: ignore[union-attr]
    return Threshold(value, rule, key, {"rate": float(r), **stats, "source": source})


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


def _thrifty_rule(
    bundle, estimator, calibration, *, target_rate: float = THRIFTY_TARGET_RATE
) -> Threshold:
    return thrifty_threshold(bundle, estimator, target_rate)


def _attempt_rate_rule(bundle, estimator, calibration, *, rate: float) -> Threshold:
    return attempt_rate_threshold(estimator, calibration, rate)


def _fixed_rule(bundle, estimator, calibration, *, value: float) -> Threshold:
    if isinstance(value, bool) or not isinstance(value, int | float) or math.isnan(value):
        raise ValueError(f"threshold value must be a number, got {value!r}")
    return Threshold(float(value), "fixed", estimator.key, {"value": float(value)})


def _at_step_rule(bundle, estimator, calibration, *, t: int) -> Threshold:
    if not is_temporal(estimator):
        raise ValueError(
            f"threshold rule 'at_step' needs a step-index estimator (time_only), "
            f"got {estimator.name!r}"
        )
    if isinstance(t, bool) or not isinstance(t, int | np.integer) or t < 0:
        raise ValueError(f"at_step needs a step t >= 0, got {t!r}")
    # Step indices are integers: t - 0.5 alarms at step t and at no earlier one.
    return Threshold(int(t) - 0.5, "at_step", estimator.key, {"t": int(t)})


def _success_max_rule(bundle, estimator, calibration, *, alpha: float) -> Threshold:
    return success_max_threshold(estimator, calibration, alpha)


def _success_band_rule(bundle, estimator, calibration, *, alpha: float) -> Threshold:
    return success_band_threshold(estimator, calibration, alpha)


CALIBRATED_RULES = frozenset(
    {"quantile", "quantile_episode", "success_max", "success_band", "attempt_rate"}
)
"""Rules that need :class:`Calibration` states (held-out expert demonstrations, or for the
``success_*`` rules the policy's successful rollouts)."""

ThresholdRule = Callable[..., Threshold]
"""``rule(bundle, estimator, calibration, **params) -> Threshold``."""

THRESHOLD_RULES: dict[str, ThresholdRule] = {
    "multiple": _multiple_rule,
    "quantile": _quantile_rule,
    "quantile_episode": _quantile_episode_rule,
    "fixed": _fixed_rule,
    "at_step": _at_step_rule,
    "success_max": _success_max_rule,
    "success_band": _success_band_rule,
    "thrifty": _thrifty_rule,
    "attempt_rate": _attempt_rate_rule,
}
"""Threshold rules by name. ``multiple`` (k): k times the estimator's train-set mean, the
paper's rule; ``quantile`` (alpha): the conformal quantile of held-out expert states;
``quantile_episode`` (alpha): the same over held-out episodes' peak scores; ``fixed``
(value): a threshold given outright; ``at_step`` (t): with ``time_only``, alarm at the state
reached after t steps (the fixed-step control); ``success_max`` (alpha): the conformal
quantile of the running max of the policy's own successful rollouts; ``success_band``
(alpha): the same per step, a time-varying band; ``thrifty`` (target_rate, 0.01): the
``(1 - target_rate)`` quantile of the scores on the training states held out from the
baselines (ThriftyDAgger's rule, :func:`thrifty_threshold`); ``attempt_rate`` (rate): the
``(1 - rate)`` quantile of the calibration episodes' peak scores, in AL the previous round's
attempts (:func:`attempt_rate_threshold`)."""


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


__all__ = [
    "CALIBRATED_RULES",
    "CALIBRATION_SOURCES",
    "THRESHOLD_RULES",
    "Calibration",
    "Threshold",
    "alarms",
    "attempt_rate_threshold",
    "conformal_upper",
    "is_alarm",
    "make_threshold",
    "multiple_threshold",
    "quantile_threshold",
    "running_max_matrix",
    "success_band_threshold",
    "success_max_threshold",
    "thrifty_held_out",
    "thrifty_threshold",
]
