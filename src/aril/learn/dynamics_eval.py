"""The dynamics model's open-loop k-step prediction error on recorded trajectories
(``aril train`` reports it on held-out demonstrations; also importable from
:mod:`aril.learn.train`, where it used to live)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from aril.data.demos import DemoDataset, Trajectory
from aril.learn.actions import to_unit
from aril.learn.bundle import ModelBundle


def dynamics_error(
    bundle: ModelBundle,
    trajectories: DemoDataset | Sequence[Trajectory],
    horizons: Sequence[int] = (1, 2, 5, 10),
) -> dict[int, dict[str, float]]:
    """Open-loop k-step prediction error of the dynamics model on recorded trajectories.

    From every state ``s_t`` of every trajectory that has ``k`` more steps, the model is fed
    the recorded actions ``a_t .. a_{t+k-1}`` and its own predictions; the prediction of
    ``s_{t+k}`` is compared with the recorded one. The "no change" baseline predicts
    ``s_{t+k} = s_t``. Errors are mean squared errors over the non-goal features in
    state-normalised units (so that metres, radians and velocities weigh alike).

    Returns:
        ``{k: {"model_mse", "no_change_mse", "ratio", "starts"}}``; ``ratio`` is model /
        no-change (below 1 is better than standing still).
    """
    trajs = (
        trajectories.trajectories if isinstance(trajectories, DemoDataset) else list(trajectories)
    )
    f = bundle.fast
    ng = f.n_free
    out: dict[int, dict[str, float]] = {}
    for k in horizons:
        if k < 1:
            raise ValueError(f"horizons must be >= 1, got {k}")
        starts, acts, targets = [], [], []
        for tr in trajs:
            n = len(tr)
            if n < k:
                continue
            idx = np.arange(n - k + 1)
            starts.append(tr.states[idx])
            acts.append(np.stack([tr.actions[idx + j] for j in range(k)], axis=1))
            targets.append(tr.next_states[idx + k - 1])
        if not starts:
            out[k] = {
                "model_mse": math.nan,
                "no_change_mse": math.nan,
                "ratio": math.nan,
                "starts": 0,
            }
            continue
        s0 = np.concatenate(starts)
        # The dynamics model reads unit actions (aril.learn.actions).
        a = np.asarray(to_unit(bundle.spec, np.concatenate(acts))).astype(np.float32)
        target_n = bundle.state_normalizer.normalize(np.concatenate(targets))[:, :ng]
        xn = f.normalize(s0, out=np.empty(s0.shape, dtype=np.float32))
        start_n = xn[:, :ng].astype(np.float64)
        for j in range(k):
            f.step(xn, a[:, j])
        model = float(np.mean((xn[:, :ng] - target_n) ** 2))
        still = float(np.mean((start_n - target_n) ** 2))
        out[k] = {
            "model_mse": model,
            "no_change_mse": still,
            "ratio": model / still if still > 0 else math.nan,
            "starts": len(s0),
        }
    return out


__all__ = ["dynamics_error"]
