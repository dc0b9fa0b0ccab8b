"""Paired AL - PL differences with 95% intervals: over seeds (Student t) and over test
instances (bootstrap).

Every method of one seed is tested on the same held-out test instances
(:func:`aril.data.demos.held_out_seeds`), and the test set is the same for every seed. So a
difference between two methods can be paired twice: on seed (:func:`paired_t_interval`,
the run-to-run variation: passive demonstrations and network initialisation), and on test
instance (:func:`bootstrap_difference`, the variation from testing on a finite set of
instances, with the seeds held fixed). :mod:`aril.experiments.metrics` has the per-method intervals
and the sign test; these are the intervals of the differences that ``aril gates`` reports.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

BOOTSTRAP_RESAMPLES = 2000
"""Bootstrap resamples of the test instances."""


@dataclass(frozen=True)
class Difference:
    """A mean difference A - B and its two-sided interval (``nan`` bounds: undefined)."""

    mean: float
    """Mean of the paired differences."""
    low: float
    """Lower bound of the interval."""
    high: float
    """Upper bound of the interval."""
    n: int
    """Pairs (seeds) it is computed over."""
    method: str
    """``"t"`` (over seeds) or ``"bootstrap"`` (over test instances)."""

    @property
    def excludes_zero(self) -> bool:
        """Whether the interval lies wholly above or below 0."""
        return bool(self.low > 0 or self.high < 0)

    def to_dict(self) -> dict[str, float | int | str]:
        """JSON-ready."""
        return {"mean": self.mean, "low": self.low, "high": self.high, "n": self.n,
                "method": self.method}  # fmt: skip


def _check_confidence(confidence: float) -> None:
    if isinstance(confidence, bool) or not isinstance(confidence, int | float):
        raise ValueError(f"confidence must be a number in (0, 1), got {confidence!r}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")


def paired_t_interval(
    a: Sequence[float], b: Sequence[float], confidence: float = 0.95
) -> Difference:
    """Mean of ``a[i] - b[i]`` with a Student-t interval over the pairs (seeds).

    ``mean +- t_{(1+c)/2, n-1} * sd / sqrt(n)``, sd the sample std (``ddof=1``) of the
    differences. With one pair the bounds are ``nan``; with differences all equal, the
    interval is that one value.

    Raises:
        ValueError: ``a`` and ``b`` of different lengths, empty, or not finite.
    """
    _check_confidence(confidence)
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 1 or x.size == 0:
        raise ValueError(f"need two equal-length, non-empty 1-D samples, got {x.shape}, {y.shape}")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ValueError("paired samples must be finite")
    d = x - y
    n = int(d.size)
    m = float(d.mean())
    if n < 2:
        return Difference(m, math.nan, math.nan, n, "t")
    half = float(stats.t.ppf(0.5 + confidence / 2, n - 1) * d.std(ddof=1) / math.sqrt(n))
    return Difference(m, m - half, m + half, n, "t")


def bootstrap_difference(
    a: Sequence[Sequence[bool | float]],
    b: Sequence[Sequence[bool | float]],
    confidence: float = 0.95,
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = 0,
) -> Difference:
    """Mean over seeds of the A - B success difference, with a bootstrap interval over the
    test instances.

    ``a[s][i]`` is method A's outcome on test instance ``i`` in seed ``s`` (likewise ``b``);
    every seed must test both methods on the same instances, in the same order. Each
    resample draws instance indices with replacement, the same draw for every seed and both
    methods (the test set is shared), and recomputes the mean over seeds of
    ``mean_i a[s][i] - mean_i b[s][i]``; the interval is the percentile interval of those
    means. It holds the seeds fixed: it measures how much the finite test set alone moves
    the difference, not how much another seed would.

    Raises:
        ValueError: ragged or mismatched outcomes, no seeds, or no instances.
    """
    _check_confidence(confidence)
    if isinstance(resamples, bool) or not isinstance(resamples, int) or resamples < 1:
        raise ValueError(f"resamples must be a positive integer, got {resamples!r}")
    try:
        x = np.asarray(a, dtype=np.float64)
        y = np.asarray(b, dtype=np.float64)
    except ValueError:
        raise ValueError("outcomes must be one equal-length list per seed") from None
    if x.ndim != 2 or x.shape != y.shape or x.size == 0:
        raise ValueError(
            f"need (seeds, instances) outcomes of the same shape for A and B, got "
            f"{x.shape} and {y.shape}"
        )
    d = x - y  # (seeds, instances)
    n_inst = d.shape[1]
    point = float(d.mean())
    rng = np.random.default_rng(seed)
    # Column sums over seeds first: each resample is then one gather of n_inst values.
    col = d.mean(axis=0)
    idx = rng.integers(n_inst, size=(resamples, n_inst))
    boot = col[idx].mean(axis=1)
    lo, hi = np.quantile(boot, [0.5 - confidence / 2, 0.5 + confidence / 2])
    return Difference(point, float(lo), float(hi), int(d.shape[0]), "bootstrap")


__all__ = ["BOOTSTRAP_RESAMPLES", "Difference", "bootstrap_difference", "paired_t_interval"]
