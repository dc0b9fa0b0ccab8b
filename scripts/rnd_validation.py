"""RND's sizes and budget, compared on the validation stream (never the test set).

Trains one ``pick_and_place`` bundle (60 demonstrations, seed 0), runs its policy on 150
validation instances, and for each RND variant trains only RND (its own seed stream: the
policy and the episodes are the same for all) and prints the AUROC of the 5/10/15/20-step
prefix max and of the peak score as predictors of failure. The numbers it printed chose
:attr:`aril.learn.config.TrainConfig.rnd_hidden` (see its docstring).

    PYTHONPATH=src MUJOCO_GL=egl python scripts/rnd_validation.py
"""

from __future__ import annotations

import time

import numpy as np

from aril.experiments.fp_protocol import prefix_aurocs, tpr_at_fpr
from aril.experiments.metrics import auroc
from aril.gate.fitting import train_baselines
from aril.gate.uncertainty import make_estimator, score_episode
from aril.learn.bundle import ModelBundle
from aril.learn.config import TrainConfig
from aril.loop.algorithms import passive_learning
from aril.loop.evaluate import evaluate_policy

VARIANTS = (
    {},
    {"rnd_hidden": (128, 128), "rnd_out": 32},
    {"rnd_steps": 3000},
    {"rnd_hidden": (32, 32), "rnd_out": 8},
)


def main() -> None:
    """Print one line per variant."""
    task = "pick_and_place"
    b = passive_learning(task, 60, 0, TrainConfig.for_task(task, seed=0)).bundle
    ev = evaluate_policy(b, task, 150, seed=0, keep_states=True, stream="validation")
    failed = ~ev.success
    print(f"validation success {ev.success_rate:.3f}, failures {int(failed.sum())}")
    for change in VARIANTS:
        cfg = b.config.replace(**change)
        bare = ModelBundle(
            b.task,
            cfg,
            b.state_normalizer,
            b.delta_normalizer,
            b.policy,
            b.dynamics,
            b.dae,
            b.train_states,
            b.train_actions,
        )
        t = time.perf_counter()
        with_rnd = train_baselines(bare, ["rnd"])
        dt = time.perf_counter() - t
        est = make_estimator("rnd", with_rnd)
        scores = [score_episode(est, s) for s in ev.states or []]
        pa, _ = prefix_aurocs(scores, failed)
        peaks = np.array([u.max() for u in scores])
        print(
            change or "default",
            {k: round(v, 3) for k, v in pa.items() if v is not None},
            f"peak {auroc(peaks, failed):.3f}",
            f"tpr@5%fpr {tpr_at_fpr(peaks, failed):.3f}",
            f"train {dt:.1f}s",
        )


if __name__ == "__main__":
    main()
