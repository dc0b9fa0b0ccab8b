"""Pure numerics for the experiments' results: failure prediction and paired comparisons.

Everything here works on plain sequences of numbers and booleans (numpy and scipy, no
torch), so that the report, the experiments and the tests share one definition of each
statistic. The distributions and tests come from ``scipy.stats`` and ``scipy.special``;
this module adds the conventions below and the argument checks. scipy is imported inside
the functions that need it, so that importing this module stays cheap (``scipy.stats``
takes over a second to import); only code that computes one of those statistics pays.

Failure prediction treats FAILURE as the positive class: an episode that raised an alarm
and then failed is a true positive, an alarm on an episode that would have succeeded is a
false positive.

Conventions for empty denominators (0/0), chosen to match scikit-learn's
``zero_division=0`` so that a degenerate seed pulls an average down rather than vanishing
from it:

- precision = tp / (tp + fp), and 0.0 when no alarm was raised;
- recall = tp / (tp + fn), and 0.0 when no episode failed;
- F1 = 2 tp / (2 tp + fp + fn), and 0.0 when tp = 0 (this includes the 0/0 case of no
  alarms and no failures);
- AUROC is ``None`` when either class is empty (it is undefined, not 0.5);
- the mean number of steps to the alarm is ``None`` when no failed episode raised one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

# --- failure prediction -------------------------------------------------------------------


@dataclass(frozen=True)
class Confusion:
    """Confusion matrix of alarms against failures (failure is the positive class)."""

    tp: int
    """Episodes that raised an alarm and failed."""
    fp: int
    """Episodes that raised an alarm but would have succeeded."""
    tn: int
    """Episodes with no alarm that succeeded."""
    fn: int
    """Episodes with no alarm that failed."""

    def __post_init__(self) -> None:
        for name in ("tp", "fp", "tn", "fn"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 0:
                raise ValueError(f"{name} must be an integer >= 0, got {v!r}")
            object.__setattr__(self, name, int(v))

    @property
    def n(self) -> int:
        """Number of episodes."""
        return self.tp + self.fp + self.tn + self.fn

    @property
    def precision(self) -> float:
        """tp / (tp + fp); 0.0 when no alarm was raised."""
        d = self.tp + self.fp
        return self.tp / d if d else 0.0

    @property
    def recall(self) -> float:
        """tp / (tp + fn); 0.0 when no episode failed."""
        d = self.tp + self.fn
        return self.tp / d if d else 0.0

    @property
    def f1(self) -> float:
        """2 tp / (2 tp + fp + fn), the harmonic mean of precision and recall; 0.0 if tp = 0."""
        return 2 * self.tp / (2 * self.tp + self.fp + self.fn) if self.tp else 0.0

    @property
    def failure_rate(self) -> float:
        """Fraction of episodes that failed; 0.0 with no episodes."""
        return (self.tp + self.fn) / self.n if self.n else 0.0

    @property
    def alarm_rate(self) -> float:
        """Fraction of episodes that raised an alarm; 0.0 with no episodes."""
        return (self.tp + self.fp) / self.n if self.n else 0.0

    def as_dict(self) -> dict[str, Any]:
        """Counts and derived rates as a JSON-ready dict."""
        return {
            "tp": self.tp,
            "fp": self.fp,
            "tn": self.tn,
            "fn": self.fn,
            "precision": self.precision,
            "recall": self.recall,
            "f1": self.f1,
            "failure_rate": self.failure_rate,
            "alarm_rate": self.alarm_rate,
            "always_failure_f1": always_failure_f1(self.failure_rate),
        }


def _bools(x: Sequence[bool], name: str) -> np.ndarray:
    a = np.asarray(x)
    if a.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {a.shape}")
    if a.size and a.dtype != np.bool_:
        if not np.all(np.isin(a, (0, 1))):
            raise ValueError(f"{name} must hold booleans, got values {np.unique(a)[:5]}")
        a = a.astype(bool)
    return a.astype(bool)


def confusion(alarms: Sequence[bool], failures: Sequence[bool]) -> Confusion:
    """Confusion matrix from one (alarm raised, episode failed) pair per episode.

    Args:
        alarms: Whether each episode raised an alarm.
        failures: Whether each episode failed (the positive class).

    Returns:
        The counts tp, fp, tn, fn.
    """
    a = _bools(alarms, "alarms")
    f = _bools(failures, "failures")
    if a.shape != f.shape:
        raise ValueError(f"alarms and failures differ in length: {a.size} vs {f.size}")
    return Confusion(
        tp=int(np.sum(a & f)),
        fp=int(np.sum(a & ~f)),
        tn=int(np.sum(~a & ~f)),
        fn=int(np.sum(~a & f)),
    )


def always_failure_f1(failure_rate: float) -> float:
    """F1 of the trivial predictor that raises an alarm on every episode.

    Its precision is the failure rate r and its recall 1, so F1 = 2r / (1 + r).

    Args:
        failure_rate: Fraction of episodes that fail, in [0, 1].
    """
    r = float(failure_rate)
    if not 0.0 <= r <= 1.0:
        raise ValueError(f"failure_rate must be in [0, 1], got {failure_rate!r}")
    return 2 * r / (1 + r)


def auroc(scores: Sequence[float], failures: Sequence[bool]) -> float | None:
    """Area under the ROC curve of a per-episode score as a predictor of failure.

    Computed as the Mann-Whitney statistic U of the failed episodes' scores against the
    successful ones' (``scipy.stats.mannwhitneyu``, mid-ranks for ties), divided by the
    number of pairs: the probability that a failed episode scores higher than a successful
    one, with ties counted 1/2.

    Args:
        scores: One score per episode (e.g. the episode's peak uncertainty); higher means
            "more likely to fail".
        failures: Whether each episode failed.

    Returns:
        AUROC in [0, 1], or ``None`` when all episodes failed or none did.
    """
    s = np.asarray(scores, dtype=np.float64)
    f = _bools(failures, "failures")
    if s.shape != f.shape:
        raise ValueError(f"scores and failures differ in length: {s.size} vs {f.size}")
    if not np.all(np.isfinite(s)):
        raise ValueError("scores contain NaN or inf")
    n_pos = int(f.sum())
    n_neg = f.size - n_pos
    if n_pos == 0 or n_neg == 0:
        return None
    from scipy.stats import mannwhitneyu  # lazy: scipy.stats takes ~1 s to import

    # Only U is used. U does not depend on the method; "asymptotic" just skips the exact
    # null distribution that method="auto" would build for small samples without ties.
    u = mannwhitneyu(s[f], s[~f], alternative="two-sided", method="asymptotic").statistic
    return float(u / (n_pos * n_neg))


def mean_steps_to_alarm(
    alarm_steps: Sequence[int | None], failures: Sequence[bool]
) -> float | None:
    """Mean number of real steps before the first alarm, over failed episodes that raised one.

    Args:
        alarm_steps: Per episode, the control step at which the first alarm fired (step t
            means t real steps had been executed), or ``None`` if no alarm fired.
        failures: Whether each episode failed.

    Returns:
        The mean, or ``None`` when no failed episode raised an alarm.
    """
    if len(alarm_steps) != len(failures):
        raise ValueError(
            f"alarm_steps and failures differ in length: {len(alarm_steps)} vs {len(failures)}"
        )
    f = _bools(failures, "failures")
    steps = []
    for step, failed in zip(alarm_steps, f, strict=True):
        if step is None:
            continue
        if int(step) != step or step < 0:
            raise ValueError(f"alarm steps must be integers >= 0 or None, got {step!r}")
        if failed:
            steps.append(int(step))
    return float(np.mean(steps)) if steps else None


def failure_prediction(
    alarm_steps: Sequence[int | None],
    failures: Sequence[bool],
    scores: Sequence[float] | None = None,
) -> dict[str, Any]:
    """All failure-prediction metrics of one set of episodes, as a JSON-ready dict.

    Args:
        alarm_steps: Per episode, the step of the first alarm or ``None``.
        failures: Whether each episode failed.
        scores: Optional per-episode score for the AUROC (e.g. peak uncertainty).

    Returns:
        tp, fp, tn, fn, precision, recall, f1, failure_rate, alarm_rate,
        always_failure_f1, mean_steps_to_alarm, n_episodes and, with ``scores``, auroc.
    """
    c = confusion([s is not None for s in alarm_steps], failures)
    out = c.as_dict()
    out["n_episodes"] = c.n
    out["mean_steps_to_alarm"] = mean_steps_to_alarm(alarm_steps, failures)
    if scores is not None:
        out["auroc"] = auroc(scores, failures)
    return out


# --- paired comparisons over seeds ----------------------------------------------------------


def sign_test(wins: int, losses: int) -> float:
    """Exact two-sided sign test p-value (ties already dropped).

    Under the null hypothesis each non-tied seed is a win with probability 1/2, so the
    p-value is 2 P(X <= min(wins, losses)) for X ~ Binomial(wins + losses, 1/2), capped at 1
    (``scipy.stats.binomtest``; at p = 1/2 its two-sided rule is exactly this doubled tail).

    Args:
        wins: Seeds on which A beat B.
        losses: Seeds on which B beat A.

    Returns:
        The p-value; 1.0 when there are no non-tied seeds.
    """
    for name, v in (("wins", wins), ("losses", losses)):
        if isinstance(v, bool) or int(v) != v or v < 0:
            raise ValueError(f"{name} must be an integer >= 0, got {v!r}")
    n = int(wins) + int(losses)
    if n == 0:
        return 1.0  # binomtest needs n >= 1; with no evidence either way nothing is rejected
    from scipy.stats import binomtest  # lazy: scipy.stats takes ~1 s to import

    return float(binomtest(int(wins), n, 0.5, alternative="two-sided").pvalue)


def holm(p_values: Sequence[float]) -> list[float]:
    """Holm's step-down adjustment of a family of p-values (family-wise error control).

    Sorted ascending, the i-th smallest (from 0) of m is multiplied by ``m - i``; each
    adjusted value is then raised to the largest before it (so the order is kept) and capped
    at 1. A comparison is significant at level alpha when its adjusted p is at most alpha,
    which is Holm's procedure: reject the smallest while ``p_(i) <= alpha / (m - i)``, and
    stop at the first that is not.

    Args:
        p_values: The family's raw p-values, each in [0, 1].

    Returns:
        The adjusted p-values, in the order given.

    Raises:
        ValueError: a value is not a number in [0, 1].
    """
    ps = [float(p) for p in p_values]
    for p in ps:
        if not (0.0 <= p <= 1.0):
            raise ValueError(f"p-values must lie in [0, 1], got {p!r}")
    m = len(ps)
    order = sorted(range(m), key=lambda i: ps[i])
    out = [0.0] * m
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * ps[i]))
        out[i] = running
    return out


@dataclass(frozen=True)
class PairedComparison:
    """Wins, losses and ties of method A against method B over paired seeds."""

    wins: int
    """Seeds on which A scored higher."""
    losses: int
    """Seeds on which B scored higher."""
    ties: int
    """Seeds on which they scored the same."""

    @property
    def n(self) -> int:
        """Number of paired seeds."""
        return self.wins + self.losses + self.ties

    @property
    def p_value(self) -> float:
        """Two-sided sign-test p-value, ties dropped (:func:`sign_test`)."""
        return sign_test(self.wins, self.losses)

    @property
    def cell(self) -> str:
        """The Table 1 cell: ``"wins-losses (ties)"``."""
        return f"{self.wins}-{self.losses} ({self.ties})"


def compare_paired(
    a: Sequence[float], b: Sequence[float], tie_tol: float = 1e-9
) -> PairedComparison:
    """Count the seeds on which A beats B (higher is better).

    Args:
        a: A's score per seed.
        b: B's score on the same seeds, in the same order.
        tie_tol: Differences at most this large count as ties; success fractions of the
            same test set are exactly equal when equal, the tolerance only absorbs float
            round-off from computing them differently.

    Returns:
        The wins, losses and ties of A.
    """
    x = np.asarray(a, dtype=np.float64)
    y = np.asarray(b, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"paired scores must be 1-D of one length, got {x.shape} and {y.shape}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("paired scores contain NaN or inf")
    d = x - y
    return PairedComparison(
        wins=int(np.sum(d > tie_tol)),
        losses=int(np.sum(d < -tie_tol)),
        ties=int(np.sum(np.abs(d) <= tie_tol)),
    )


# --- Student t and confidence intervals -----------------------------------------------------


def betainc(a: float, b: float, x: float) -> float:
    """Regularised incomplete beta function I_x(a, b) for a, b > 0 and x in [0, 1].

    ``scipy.special.betainc``, with the argument checks of this module (scipy returns NaN
    for arguments outside its domain instead of raising).
    """
    if a <= 0 or b <= 0:
        raise ValueError(f"betainc needs a, b > 0, got a={a}, b={b}")
    if not 0.0 <= x <= 1.0:
        raise ValueError(f"betainc needs x in [0, 1], got {x}")
    from scipy.special import betainc as _betainc  # lazy: scipy takes ~1 s to import

    return float(_betainc(a, b, x))


def t_cdf(t: float, df: float) -> float:
    """CDF of Student's t distribution with ``df`` > 0 degrees of freedom."""
    if df <= 0:
        raise ValueError(f"degrees of freedom must be > 0, got {df}")
    from scipy.stats import t as student_t  # lazy: scipy.stats takes ~1 s to import

    return float(student_t.cdf(t, df))


def t_quantile(p: float, df: float) -> float:
    """Quantile (inverse CDF) of Student's t distribution (``scipy.stats.t.ppf``).

    Args:
        p: Probability in (0, 1), e.g. 0.975 for a two-sided 95% interval.
        df: Degrees of freedom, > 0.
    """
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must be in (0, 1), got {p}")
    if df <= 0:
        raise ValueError(f"degrees of freedom must be > 0, got {df}")
    from scipy.stats import t as student_t  # lazy: scipy.stats takes ~1 s to import

    return float(student_t.ppf(p, df))


@dataclass(frozen=True)
class MeanCI:
    """A mean over seeds with a Student-t confidence interval."""

    mean: float
    """Sample mean."""
    low: float | None
    """Lower end of the interval; ``None`` with a single value (no spread to estimate)."""
    high: float | None
    """Upper end of the interval; ``None`` with a single value."""
    n: int
    """Number of values."""
    confidence: float = 0.95
    """Coverage of the interval."""

    @property
    def half_width(self) -> float | None:
        """Half the interval's width, or ``None`` with no interval."""
        return None if self.high is None else self.high - self.mean


def mean_ci(values: Sequence[float], confidence: float = 0.95) -> MeanCI:
    """Mean with a two-sided Student-t confidence interval over independent seeds.

    Args:
        values: One value per seed; at least one, all finite.
        confidence: Coverage of the interval, in (0, 1).

    Returns:
        The mean and interval mean +- t_{(1+c)/2, n-1} s / sqrt(n); with one value, the mean
        and no interval.

    The interval is built here from :func:`t_quantile` rather than by
    ``scipy.stats.t.interval``: that one needs a spread > 0 (it returns NaN when every seed
    scored the same, where the honest interval is the point), and its two ends come from two
    quantiles, so the interval would only be centred on the mean up to round-off.
    """
    x = np.asarray(values, dtype=np.float64)
    if x.ndim != 1 or x.size == 0:
        raise ValueError(f"mean_ci needs a non-empty 1-D sequence, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("mean_ci values contain NaN or inf")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    m = float(x.mean())
    if x.size == 1:
        return MeanCI(m, None, None, 1, confidence)
    half = (
        t_quantile((1.0 + confidence) / 2.0, x.size - 1) * float(x.std(ddof=1)) / math.sqrt(x.size)
    )
    return MeanCI(m, m - half, m + half, int(x.size), confidence)
