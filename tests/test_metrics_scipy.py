"""The scipy-backed statistics of ``aril.experiments.metrics`` against the hand-written ones they
replaced.

The reference functions below are the numerics ``aril.experiments.metrics`` had before it used scipy
(our own code, copied unchanged apart from the ``_ref_`` names and the dropped argument
checks, which ``test_metrics.py`` covers). Every statistic the report prints goes through
one of them, so agreement to 1e-9 on a grid of inputs means the report's numbers do not
change.
"""

from __future__ import annotations

import itertools
import math
from fractions import Fraction

import numpy as np
import pytest

from aril.experiments.metrics import auroc, betainc, mean_ci, sign_test, t_cdf, t_quantile

TOL = 1e-9
"""Agreement required: absolute for probabilities, relative to max(1, |x|) for quantiles."""

# --- the old implementations (reference) -----------------------------------------------------


def _ref_average_ranks(x: np.ndarray) -> np.ndarray:
    """1-based ranks of ``x`` with tied values given the mean of their ranks."""
    order = np.argsort(x, kind="mergesort")
    xs = x[order]
    # Boundaries of runs of equal values in the sorted array.
    starts = np.flatnonzero(np.r_[True, xs[1:] != xs[:-1]])
    ends = np.r_[starts[1:], xs.size]
    mean_rank = (starts + ends + 1) / 2.0  # mean of 1-based ranks start+1 .. end
    ranks = np.empty(x.size, dtype=np.float64)
    ranks[order] = np.repeat(mean_rank, ends - starts)
    return ranks


def _ref_auroc(scores, failures) -> float | None:
    s = np.asarray(scores, dtype=np.float64)
    f = np.asarray(failures, dtype=bool)
    n_pos = int(f.sum())
    n_neg = f.size - n_pos
    if n_pos == 0 or n_neg == 0:
        return None
    ranks = _ref_average_ranks(s)
    u = ranks[f].sum() - n_pos * (n_pos + 1) / 2.0
    return float(u / (n_pos * n_neg))


def _ref_sign_test(wins: int, losses: int) -> float:
    n = int(wins) + int(losses)
    if n == 0:
        return 1.0
    k = min(int(wins), int(losses))
    tail = sum(math.comb(n, i) for i in range(k + 1))
    # Exact rational arithmetic: the tail is tiny for lopsided counts and must not round to 0.
    return float(min(Fraction(1), Fraction(2 * tail, 2**n)))


def _ref_betacf(a: float, b: float, x: float) -> float:
    """Continued fraction of the incomplete beta function (modified Lentz's method)."""
    tiny = 1e-300
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c = 1.0
    d = 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 1000):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-15:
            return h
    raise ArithmeticError(f"incomplete beta did not converge for a={a}, b={b}, x={x}")


def _ref_betainc(a: float, b: float, x: float) -> float:
    if x == 0.0 or x == 1.0:
        return x
    log_front = (
        math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    )
    front = math.exp(log_front)
    # The continued fraction converges fast only on this side of the mean; use symmetry.
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _ref_betacf(a, b, x) / a
    return 1.0 - front * _ref_betacf(b, a, 1.0 - x) / b


def _ref_t_cdf(t: float, df: float) -> float:
    if math.isinf(t):
        return 1.0 if t > 0 else 0.0
    tail = 0.5 * _ref_betainc(df / 2.0, 0.5, df / (df + t * t))  # P(T > |t|)
    return 1.0 - tail if t >= 0 else tail


def _ref_t_quantile(p: float, df: float) -> float:
    if p == 0.5:
        return 0.0
    if p < 0.5:
        return -_ref_t_quantile(1.0 - p, df)
    hi = 1.0
    while _ref_t_cdf(hi, df) < p:
        hi *= 2.0
    lo = 0.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if _ref_t_cdf(mid, df) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-13 * max(1.0, hi):
            break
    return 0.5 * (lo + hi)


def _ref_mean_ci(values, confidence: float = 0.95) -> tuple[float, float | None, float | None]:
    x = np.asarray(values, dtype=np.float64)
    m = float(x.mean())
    if x.size == 1:
        return m, None, None
    half = (
        _ref_t_quantile((1.0 + confidence) / 2.0, x.size - 1)
        * float(x.std(ddof=1))
        / math.sqrt(x.size)
    )
    return m, m - half, m + half


# --- grids ---------------------------------------------------------------------------------

DFS = (0.5, 1, 2, 3, 4.5, 7, 11, 24, 30, 99, 1e4)
"""Degrees of freedom: the closed-form cases 1 and 2, the seed counts the report meets
(n - 1 for 3 to 100 seeds), fractional values and a large one. (Near the normal limit the
old quantile drifts: see :func:`test_t_quantile_near_the_normal_limit`.)"""


def _rel_err(new: float, old: float) -> float:
    return abs(new - old) / max(1.0, abs(old))


def test_betainc_matches_the_continued_fraction():
    shapes = (0.1, 0.5, 1.0, 2.5, 7.0, 20.0, 60.0, 150.0)
    xs = (0.0, 1e-8, 1e-3, 0.05, 0.2, 0.5, 0.8, 0.95, 0.999, 1 - 1e-8, 1.0)
    worst = max(
        abs(betainc(a, b, x) - _ref_betainc(a, b, x))
        for a, b, x in itertools.product(shapes, shapes, xs)
    )
    assert worst <= TOL


def test_t_cdf_matches_the_old_one():
    ts = (-math.inf, -1e3, -30, -5, -2.5, -1, -0.3, 0, 0.3, 1, 1.96, 2.5, 5, 30, 1e3, math.inf)
    worst = max(abs(t_cdf(t, df) - _ref_t_cdf(t, df)) for t, df in itertools.product(ts, DFS))
    assert worst <= TOL


def test_t_quantile_matches_the_bisection():
    ps = (1e-4, 1e-3, 0.01, 0.025, 0.05, 0.1, 0.3, 0.5, 0.6, 0.9, 0.95, 0.975, 0.99, 0.995)
    ps += (0.999, 1 - 1e-4)
    worst = max(
        _rel_err(t_quantile(p, df), _ref_t_quantile(p, df)) for p, df in itertools.product(ps, DFS)
    )
    assert worst <= TOL
    assert t_quantile(0.5, 3) == 0.0


def test_t_quantile_near_the_normal_limit():
    # The one place the two differ by more than 1e-9: at df = 1e7 the old bisection on
    # 1 - I_x(df/2, 1/2), x = df / (df + t^2) close to 1, lost about 8e-9 to cancellation.
    # scipy agrees with the expansion t = z + (z^3 + z) / (4 df) + O(df^-2) of the quantile
    # around the normal's z; the next term is ~1e-14 here.
    z, df = 1.6448536269514722, 1e7  # z = the normal's 0.95 quantile
    expected = z + (z**3 + z) / (4 * df)
    assert abs(t_quantile(0.95, df) - expected) < 1e-12
    assert abs(_ref_t_quantile(0.95, df) - expected) > 1e-9


def test_sign_test_matches_exact_arithmetic():
    counts = list(itertools.product(range(41), range(41)))
    counts += [(500, 0), (0, 500), (250, 250), (260, 240), (700, 3), (1000, 1)]
    for w, losses in counts:
        new, old = sign_test(w, losses), _ref_sign_test(w, losses)
        # Lopsided counts give p-values far below 1e-9: compare those relatively too, so that
        # an answer of 0 for 2^-500 would fail.
        assert abs(new - old) <= TOL, (w, losses, new, old)
        assert new == pytest.approx(old, rel=1e-9, abs=0.0), (w, losses, new, old)


def _tie_patterns():
    """Scores and failures with no ties, a few, many, all, and one class all tied."""
    rng = np.random.default_rng(14)
    for n in (2, 3, 5, 10, 40, 200):
        for levels in (None, 1000, 5, 2, 1):  # None: continuous scores
            for _ in range(3):
                if levels is None:
                    scores = rng.normal(size=n)
                else:
                    scores = rng.integers(0, levels, size=n).astype(float)
                failed = rng.random(n) < 0.4
                failed[0], failed[-1] = True, False  # both classes present
                yield scores, failed
    yield np.array([1.0, 1.0, 1.0, 2.0, 3.0]), np.array([True, True, True, False, False])
    yield np.array([0.1, 0.4, 0.35, 0.8]), np.array([False, False, True, True])
    yield np.array([3.0, 1.0, 3.0, 1.0, 3.0]), np.array([True, False, False, True, True])
    yield np.array([-0.0, 0.0, 1e-300, -1e-300]), np.array([True, False, True, False])


def test_auroc_matches_the_rank_sum_with_ties():
    for scores, failed in _tie_patterns():
        new, old = auroc(scores, failed), _ref_auroc(scores, failed)
        assert new is not None and abs(new - old) <= TOL, (scores, failed, new, old)
    assert auroc([1.0, 2.0], [True, True]) is None is _ref_auroc([1.0, 2.0], [True, True])


def test_mean_ci_matches_the_old_interval():
    rng = np.random.default_rng(3)
    samples = [rng.random(n) for n in (2, 3, 5, 10, 25, 60)]
    samples += [[0.5, 0.5, 0.5], [0.1, 0.2], [0.7], list(rng.integers(0, 61, 25) / 60)]
    for x, c in itertools.product(samples, (0.8, 0.9, 0.95, 0.99)):
        new = mean_ci(x, confidence=c)
        m, low, high = _ref_mean_ci(x, confidence=c)
        assert new.mean == m
        if low is None:
            assert new.low is None and new.high is None
        else:
            assert abs(new.low - low) <= TOL and abs(new.high - high) <= TOL
