"""Outcome classifiers: what :mod:`aril.gate.outcome`'s risk and point-of-no-return signals
train, with :mod:`aril.learn.train`'s seeded Adam loop."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from aril.learn.config import TrainConfig
from aril.learn.nets import FeatureNet
from aril.learn.train import _rows, _tensor, _train

OUTCOME_HIDDEN = (64, 64)
"""Hidden layers of an outcome classifier (:func:`train_outcome`), RND's width."""


def train_outcome(
    name: str,
    inputs: np.ndarray,
    labels: np.ndarray,
    config: TrainConfig,
) -> tuple[FeatureNet, dict[str, float]]:
    """A classifier of an outcome: logits ``(B, 1)`` of the probability that ``labels`` is 1.

    It trains at the RND's optimisation budget (``rnd_steps``, ``rnd_batch``, ``rnd_lr``,
    ``rnd_lr_decay``: 1000 Adam steps of 256 rows by default) on the binary cross-entropy,
    with each class weighted by half over its count, so that a handful of failures among
    thousands of successes still moves it (with one class only, the plain mean). Its seed
    stream is ``name``'s (:func:`net_seed`). What the inputs and labels are is the caller's
    (:mod:`aril.gate.outcome`: ThriftyDAgger's risk and the point-of-no-return classifier).

    Args:
        name: the network's seed-stream name.
        inputs: ``(N, d)`` float inputs (already normalised).
        labels: ``(N,)`` 0 or 1.
        config: seed and budget.

    Raises:
        ValueError: no rows, a shape mismatch, or labels other than 0 and 1.
    """
    x = _tensor(np.asarray(inputs))
    y = np.asarray(labels)
    if x.ndim != 2 or x.shape[0] == 0 or y.shape != (x.shape[0],):
        raise ValueError(
            f"an outcome classifier needs (N>=1, d) inputs and (N,) labels, got "
            f"{tuple(x.shape)} and {y.shape}"
        )
    if not np.all((y == 0) | (y == 1)):
        raise ValueError("outcome labels must be 0 or 1")
    pos = float(y.sum())
    neg = float(y.size - pos)
    w = np.where(y == 1, 0.5 / pos if pos else 0.0, 0.5 / neg if neg else 0.0)
    w = w / w.sum() * y.size  # mean weight 1: the loss is a weighted mean over the batch
    t = _tensor(y.reshape(-1, 1))
    wt = _tensor(w.reshape(-1, 1))

    def loss(net: FeatureNet, i: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        logits = net(_rows(x, i))
        per = nn.functional.binary_cross_entropy_with_logits(logits, _rows(t, i), reduction="none")
        return torch.mean(per * _rows(wt, i))

    return _train(
        name,
        config,
        lambda: FeatureNet(x.shape[1], OUTCOME_HIDDEN, 1, config.activation),
        loss,
        len(x),
        "rnd",
        None,
    )


__all__ = ["OUTCOME_HIDDEN", "train_outcome"]
