"""``eval_step_ratio``: a lockstep evaluation's wall time per control step over physics."""

from __future__ import annotations

from typing import Any

from aril.bench.monitor import MONITOR_THRESHOLD_K
from aril.bench.timing import TASK, Probe, median_ratio, summarize
from aril.gate.uncertainty import make_estimator, multiple_threshold
from aril.loop.evaluate import evaluate_policy


def measure_eval(
    bundle: Any, physics_us: float, trials: int, episodes: int
) -> tuple[dict[str, float], dict[str, Any]]:
    """:func:`~aril.loop.evaluate.evaluate_policy` with a ``dae`` monitor, per control step.

    Returns:
        Statistics of ``eval_step_ratio`` and details (microseconds per step: wall, time in
        ``mj_step``, in the monitor; success rates).
    """
    est = make_estimator("dae", bundle)
    thr = multiple_threshold(bundle, est, MONITOR_THRESHOLD_K)
    evaluate_policy(bundle, TASK, 8, seed=99, estimator=est, threshold=thr)  # warm-up
    ratios, wall, phys, infer, success = [], [], [], [], []
    for trial in range(trials):
        with Probe.standard() as probe:
            ev = evaluate_policy(bundle, TASK, episodes, seed=trial, estimator=est, threshold=thr)
        n = ev.physics_steps
        ratios.append(ev.seconds / (n * physics_us * 1e-6))
        wall.append(ev.seconds / n * 1e6)
        phys.append(probe.seconds["physics"] / n * 1e6)
        infer.append(probe.seconds["inference"] / n * 1e6)
        success.append(ev.success_rate)
    details = {
        "episodes": episodes,
        "n_envs": 8,
        "wall_us_per_step": summarize(wall),
        "physics_us_per_step": summarize(phys),
        "monitor_us_per_step": summarize(infer),
        # The same ratio against the physics this evaluation ran (time inside mj_step), which
        # does not depend on when physics_step_us was measured.
        "wall_over_own_physics": median_ratio(wall, phys),
        "success_rate": success,
    }
    return summarize(ratios), details
