"""``fit`` and ``train_baselines`` as users call them: the learning layer's
(:func:`aril.learn.train.fit`, :func:`aril.learn.train.train_baselines`), with the train-set
score statistics of the standard estimators (:func:`aril.gate.estimators.record_train_stats`)
recorded into the new bundle right after training, outside the torch thread setting (where
the training module itself recorded them before it moved to the learning layer, which knows
no estimator).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

from aril.gate.estimators import record_train_stats
from aril.learn import train as _train
from aril.learn.bundle import BASELINES

if TYPE_CHECKING:
    from aril.data.demos import DemoDataset
    from aril.learn.bundle import ModelBundle
    from aril.learn.config import TrainConfig


def fit(
    dataset: DemoDataset,
    config: TrainConfig | None = None,
    progress: bool = False,
    threads: int | None = 1,
    only_successful: bool = True,
    with_dynamics: bool = True,
    init: ModelBundle | None = None,
) -> ModelBundle:
    """Train policy, dynamics and DAE (and any baselines the config asks for), then record the
    standard estimators' train-set score statistics; the arguments are
    :func:`aril.learn.train.fit`'s.

    Returns:
        A new :class:`~aril.learn.bundle.ModelBundle`, with train-set score statistics of the
        standard estimators (:func:`aril.gate.estimators.record_train_stats`).

    Raises:
        ValueError: no transitions to learn from.
    """
    bundle = _train.fit(
        dataset,
        config,
        progress=progress,
        threads=threads,
        only_successful=only_successful,
        with_dynamics=with_dynamics,
        init=init,
    )
    record_train_stats(bundle)
    return bundle


def train_baselines(
    bundle: ModelBundle,
    kinds: Sequence[str] = BASELINES,
    progress: bool = False,
    threads: int | None = 1,
) -> ModelBundle:
    """A copy of ``bundle`` with the baseline networks ``kinds`` trained (if missing) and their
    train-set score statistics recorded; see :func:`aril.learn.train.train_baselines`."""
    out = _train.train_baselines(bundle, kinds, progress=progress, threads=threads)
    if out is not bundle:  # nothing was missing: the same bundle back, as before
        record_train_stats(out)
    return out


__all__ = ["fit", "train_baselines"]
