"""The states held out from the baseline networks, for ThriftyDAgger's threshold rule.

ThriftyDAgger (Hoque et al., 2021, ``thrifty/algos/thriftydagger.py``) shuffles the
state-action pairs of its offline demonstrations, trains its ensemble on the first 90% and
sets the switch-to-human threshold at the ``(1 - target_rate)`` quantile of the ensemble
variance on the other 10% (``target_rate = 0.01``). :func:`baseline_rows` draws that split
for a training set (:attr:`aril.learn.config.TrainConfig.baseline_holdout`);
:func:`aril.learn.train.fit` trains the ``mc_dropout`` and ``ensemble`` baselines on the kept
rows only, and the ``thrifty`` threshold rule (:mod:`aril.gate.thresholds`) scores the held-out
ones. It sits in its own module, in the data layer below both, because both of those need it;
it reads the training config through :class:`HoldoutConfig`, so it imports nothing above.

What differs from their code: they hold out once, from the offline demonstrations, then
return the 10% to the training buffer and, online, recompute the threshold after every
episode as the same quantile of the scores of the states the robot visited on its own. Here
every retrain of Algorithm 1 holds out a fresh 10% of all the demonstrations so far, trains
the baselines on the rest, and sets the threshold on the held-out states, so that the rule
is one function of the bundle; their online recomputation is not reproduced.
"""

from __future__ import annotations

import zlib
from typing import Protocol

import numpy as np


class HoldoutConfig(Protocol):
    """What :func:`baseline_rows` reads of a training config (an
    :class:`aril.learn.config.TrainConfig`, a layer above this one)."""

    baseline_holdout: float
    seed: int


THRIFTY_HOLDOUT = 0.1
"""ThriftyDAgger's held-out fraction of the demonstrations' state-action pairs."""

THRIFTY_TARGET_RATE = 0.01
"""ThriftyDAgger's default ``target_rate``: the switch-to-human threshold is the
``(1 - target_rate)`` quantile of the held-out scores."""


def baseline_rows(n: int, config: HoldoutConfig) -> tuple[np.ndarray, np.ndarray]:
    """The training rows the baselines train on, and the rows held out from them.

    ``config.baseline_holdout`` of the ``n`` rows (rounded down, at least one and never
    all of them), drawn at random per row from a stream of ``config.seed`` alone, as
    ThriftyDAgger holds out state-action pairs, not episodes. A retrain on a larger dataset
    draws a new split. Without a hold-out: every row kept and none held out.

    Returns:
        ``(kept, held_out)``: sorted row indices.
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
        raise ValueError(f"row count must be an integer >= 0, got {n!r}")
    f = float(config.baseline_holdout)
    if f <= 0.0 or n < 2:
        return np.arange(n), np.zeros(0, dtype=np.int64)
    m = min(n - 1, max(1, int(f * n)))
    rng = np.random.default_rng([int(config.seed), zlib.crc32(b"baseline_holdout"), int(n)])
    perm = rng.permutation(n)
    return np.sort(perm[m:]), np.sort(perm[:m])


__all__ = ["THRIFTY_HOLDOUT", "THRIFTY_TARGET_RATE", "baseline_rows"]
