"""``retrain_s``: one :func:`aril.gate.fitting.fit` at the default config on 6000 transitions."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from aril.bench.timing import TASK, summarize
from aril.data.demos import DemoDataset, collect
from aril.gate.fitting import fit
from aril.learn.config import TrainConfig

RETRAIN_TRANSITIONS = 6000
"""Transitions of the retrain benchmark (about 330 expert demonstrations)."""


def retrain_dataset(transitions: int = RETRAIN_TRANSITIONS, seed: int = 1) -> DemoDataset:
    """The first expert demonstrations of a seed whose transitions reach ``transitions``."""
    n = math.ceil(transitions / 16)  # a pick_and_place demonstration is ~17 steps on average
    while True:
        ds = collect(TASK, n, seed=seed)
        lengths = np.cumsum([len(t) for t in ds.trajectories])
        if lengths[-1] >= transitions:
            k = int(np.searchsorted(lengths, transitions)) + 1
            return DemoDataset(ds.task, ds.trajectories[:k], dict(ds.metadata))
        n = int(n * 1.3) + 1


def measure_retrain(ds: DemoDataset, trials: int) -> tuple[dict[str, float], Any, dict[str, Any]]:
    """Wall time of :func:`aril.gate.fitting.fit` with the default config (one thread).

    Returns:
        Statistics, the last bundle, and each network's median seconds over the trials
        (``bundle.info["seconds"]`` of every fit).
    """
    warm = TrainConfig.for_task(TASK, policy_steps=20, dae_steps=20, dynamics_steps=20)
    fit(DemoDataset(ds.task, ds.trajectories[:10]), warm)  # torch's one-off warm-up
    times, bundle = [], None
    per_net: dict[str, list[float]] = {}
    for _ in range(trials):
        t = time.perf_counter()
        bundle = fit(ds)
        times.append(time.perf_counter() - t)
        for net, s in bundle.info.get("seconds", {}).items():
            per_net.setdefault(net, []).append(s)
    medians = {net: float(np.median(s)) for net, s in per_net.items()}
    return summarize(times), bundle, medians
