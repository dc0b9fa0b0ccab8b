"""Metrics against hand-computed confusion matrices, sign-test values and t quantiles."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from aril.experiments.metrics import (
    Confusion,
    always_failure_f1,
    auroc,
    betainc,
    compare_paired,
    confusion,
    failure_prediction,
    mean_ci,
    mean_steps_to_alarm,
    sign_test,
    t_cdf,
    t_quantile,
)


def _sign_test_by_hand(w: int, losses: int) -> float:
    n = w + losses
    return min(1.0, 2 * sum(math.comb(n, i) for i in range(min(w, losses) + 1)) / 2**n)


# --- failure prediction -------------------------------------------------------------------


def test_confusion_by_hand():
    alarms = [True, True, False, False, True, False, True, False]
    failed = [True, False, True, False, True, False, False, False]
    # ep 0, 4: alarm + failed (tp); ep 1, 6: alarm, no failure (fp); ep 2: missed (fn);
    # ep 3, 5, 7: quiet and fine (tn).
    c = confusion(alarms, failed)
    assert (c.tp, c.fp, c.tn, c.fn) == (2, 2, 3, 1)
    assert c.precision == 2 / 4 and c.recall == 2 / 3
    assert c.f1 == pytest.approx(2 * 0.5 * (2 / 3) / (0.5 + 2 / 3))
    assert c.f1 == 4 / 7
    assert c.failure_rate == 3 / 8 and c.alarm_rate == 4 / 8
    assert c.as_dict()["always_failure_f1"] == pytest.approx(2 * (3 / 8) / (1 + 3 / 8))


def test_zero_division_conventions():
    no_alarm = confusion([False] * 4, [True, False, True, False])
    assert (no_alarm.precision, no_alarm.recall, no_alarm.f1) == (0.0, 0.0, 0.0)
    no_failure = confusion([True, False], [False, False])
    assert (no_failure.precision, no_failure.recall, no_failure.f1) == (0.0, 0.0, 0.0)
    nothing = confusion([False, False], [False, False])
    assert (nothing.precision, nothing.recall, nothing.f1, nothing.tn) == (0.0, 0.0, 0.0, 2)
    empty = confusion([], [])
    assert (empty.n, empty.failure_rate, empty.alarm_rate) == (0, 0.0, 0.0)
    with pytest.raises(ValueError):
        Confusion(1, -1, 0, 0)
    with pytest.raises(ValueError):
        confusion([True], [True, False])
    with pytest.raises(ValueError):
        confusion([2], [True])


def test_always_failure_baseline():
    failed = [True, False, False, True, False]
    always = confusion([True] * 5, failed)
    assert (
        always.f1 == pytest.approx(always_failure_f1(0.4)) and always_failure_f1(0.4) == 0.8 / 1.4
    )
    assert always_failure_f1(0.0) == 0.0 and always_failure_f1(1.0) == 1.0
    with pytest.raises(ValueError):
        always_failure_f1(1.5)


def test_auroc_by_hand_and_ties():
    # failed {0.35, 0.8} vs ok {0.1, 0.4}: 0.35 > 0.1, 0.35 < 0.4, 0.8 > both: 3 of 4 pairs.
    assert auroc([0.1, 0.4, 0.35, 0.8], [False, False, True, True]) == 0.75
    # failed {1} vs ok {1, 2}: a tie (1/2) and a loss (0): 0.5 of 2 pairs.
    assert auroc([1.0, 1.0, 2.0], [True, False, False]) == 0.25
    assert auroc([5, 5, 5, 5], [True, False, True, False]) == 0.5
    assert auroc([1, 2], [True, True]) is None and auroc([1, 2], [False, False]) is None
    with pytest.raises(ValueError):
        auroc([float("nan"), 1.0], [True, False])


def test_auroc_matches_pair_counting():
    rng = np.random.default_rng(0)
    for _ in range(20):
        n = int(rng.integers(2, 40))
        scores = rng.integers(0, 6, size=n).astype(float)  # many ties
        failed = rng.random(n) < 0.5
        pos, neg = scores[failed], scores[~failed]
        if not len(pos) or not len(neg):
            assert auroc(scores, failed) is None
            continue
        pairs = [(p > q) + 0.5 * (p == q) for p, q in itertools.product(pos, neg)]
        assert auroc(scores, failed) == pytest.approx(sum(pairs) / len(pairs), abs=1e-12)


def test_steps_to_alarm():
    steps = [3, None, 10, 0, 7]
    failed = [True, True, False, True, False]
    assert mean_steps_to_alarm(steps, failed) == 1.5  # failed episodes with an alarm: 3, 0
    assert mean_steps_to_alarm([None, 4], [True, False]) is None
    with pytest.raises(ValueError):
        mean_steps_to_alarm([1.5], [True])
    d = failure_prediction(steps, failed, scores=[0.9, 0.2, 0.8, 0.7, 0.6])
    assert (d["tp"], d["fp"], d["tn"], d["fn"], d["n_episodes"]) == (2, 2, 0, 1, 5)
    assert d["mean_steps_to_alarm"] == 1.5
    # failed {0.9, 0.2, 0.7} vs ok {0.8, 0.6}: 0.9 beats both, 0.7 beats 0.6: 3 of 6.
    assert d["auroc"] == 0.5


# --- paired comparisons -----------------------------------------------------------------------


def test_sign_test_known_values():
    assert sign_test(22, 3) == pytest.approx(_sign_test_by_hand(22, 3), rel=1e-12)
    assert sign_test(22, 3) == pytest.approx(0.000157, abs=5e-7)
    assert sign_test(10, 2) == pytest.approx(_sign_test_by_hand(10, 2), rel=1e-12)
    assert sign_test(10, 2) == pytest.approx(0.0386, abs=5e-5)
    assert sign_test(21, 4) == pytest.approx(_sign_test_by_hand(21, 4), rel=1e-12)
    assert sign_test(3, 22) == sign_test(22, 3)
    assert sign_test(6, 0) == 2 / 64
    assert sign_test(0, 0) == 1.0 and sign_test(5, 5) == 1.0 and sign_test(0, 1) == 1.0
    assert 0 < sign_test(500, 0) < 1e-100  # exact arithmetic: no underflow to 0 or error
    with pytest.raises(ValueError):
        sign_test(-1, 2)


def test_compare_paired():
    pc = compare_paired([0.5, 0.6, 0.7, 0.2], [0.5, 0.5, 0.8, 0.1])
    assert (pc.wins, pc.losses, pc.ties, pc.n) == (2, 1, 1, 4)
    assert pc.cell == "2-1 (1)" and pc.p_value == _sign_test_by_hand(2, 1)
    assert compare_paired([0.1 + 0.2], [0.3]).ties == 1  # round-off is not a win
    with pytest.raises(ValueError):
        compare_paired([0.1, 0.2], [0.1])


# --- t distribution and intervals ---------------------------------------------------------


def test_t_quantiles_known_values():
    assert t_quantile(0.975, 24) == pytest.approx(2.0639, abs=1e-4)
    assert t_quantile(0.975, 11) == pytest.approx(2.2010, abs=1e-4)
    assert t_quantile(0.975, 4) == pytest.approx(2.7764, abs=1e-4)
    assert t_quantile(0.975, 10**7) == pytest.approx(1.959964, abs=1e-5)  # the normal's
    for p in (0.6, 0.9, 0.975, 0.999):
        # Closed forms: df=1 is the Cauchy distribution; df=2 has t = (2p-1)/sqrt(2p(1-p)).
        assert t_quantile(p, 1) == pytest.approx(math.tan(math.pi * (p - 0.5)), rel=1e-9)
        assert t_quantile(p, 2) == pytest.approx((2 * p - 1) / math.sqrt(2 * p * (1 - p)), rel=1e-9)
        assert t_quantile(1 - p, 7) == pytest.approx(-t_quantile(p, 7), rel=1e-12)
        assert t_cdf(t_quantile(p, 7.5), 7.5) == pytest.approx(p, abs=1e-12)
    assert t_quantile(0.5, 3) == 0.0
    with pytest.raises(ValueError):
        t_quantile(1.0, 3)


def test_betainc_against_binomial_tail():
    # I_p(k, n - k + 1) = P(X >= k) for X ~ Binomial(n, p).
    for n, k, p in [(10, 3, 0.3), (25, 20, 0.5), (7, 1, 0.9), (40, 35, 0.8)]:
        tail = sum(math.comb(n, i) * p**i * (1 - p) ** (n - i) for i in range(k, n + 1))
        assert betainc(k, n - k + 1, p) == pytest.approx(tail, rel=1e-10)


def test_mean_ci_by_hand():
    m = mean_ci([1.0, 2.0, 3.0, 4.0])
    half = 3.182446 * math.sqrt(5 / 3) / 2  # t_{0.975,3} * s / sqrt(n), s^2 = 5/3
    assert m.mean == 2.5 and m.n == 4
    assert m.low == pytest.approx(2.5 - half, abs=1e-5) and m.high == pytest.approx(
        2.5 + half, abs=1e-5
    )
    assert m.half_width == pytest.approx(half, abs=1e-5)
    one = mean_ci([0.7])
    assert (one.mean, one.low, one.high, one.half_width) == (0.7, None, None, None)
    same = mean_ci([0.5, 0.5, 0.5])
    assert same.low == same.high == 0.5
    assert mean_ci([1, 2, 3], confidence=0.99).half_width > mean_ci([1, 2, 3]).half_width
    for bad in ([], [1.0, float("inf")]):
        with pytest.raises(ValueError):
            mean_ci(bad)


def test_holm_adjusts_step_down_and_keeps_the_order():
    from aril.experiments.metrics import holm

    # Sorted 0.005, 0.01, 0.03, 0.04 times 4, 3, 2, 1: 0.02, 0.03, 0.06, 0.04 -> running
    # maximum 0.02, 0.03, 0.06, 0.06; given back in the input's order.
    got = holm([0.01, 0.04, 0.03, 0.005])
    assert got == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert holm([0.6, 0.9]) == [1.0, 1.0]  # capped at 1
    assert holm([0.02]) == [0.02] and holm([]) == []
    # Holm's rule: reject while p_(i) <= alpha / (m - i); here the first two of four.
    assert [q <= 0.05 for q in got] == [True, False, False, True]
    with pytest.raises(ValueError, match=r"1\.5"):
        holm([0.1, 1.5])
