"""What every learning-loop job records: the loop's costs and counts, and the test
success of the networks it trained.

Shared by the experiments of :mod:`aril.experiments.grids` and of :mod:`aril.experiments.gates`
(which :mod:`aril.experiments.grids` registers, so neither may import the other for these).
"""

from __future__ import annotations

from typing import Any

from aril.learn.config import TrainConfig
from aril.loop.algorithms import LoopResult
from aril.loop.evaluate import TEST_STREAM, evaluate_policy
from aril.runner.job import Job
from aril.settings import ALSetting, Gate, dae_gate


def retraining_params() -> dict[str, Any]:
    """What an AL job's params state about its loop's retraining: the default
    ``TrainConfig.warm_start_fraction`` when it is above 0. Records without it retrained
    cold, as every record before warm starts did."""
    warm = TrainConfig().warm_start_fraction
    return {"warm_start_fraction": warm} if warm > 0 else {}


def train_config(job: Job, **extra: Any) -> TrainConfig:
    """A job's training config: its task's defaults, its seed, its preset's overrides, and
    its loop's retraining (cold unless its params state a warm-start fraction)."""
    warm = {"warm_start_fraction": job.params.get("warm_start_fraction", 0.0)}
    return TrainConfig.for_task(
        job.task, seed=job.seed, **{**warm, **job.params.get("train", {})}, **extra
    )


def setting_from_params(p: dict[str, Any]) -> ALSetting:
    """The AL setting a job's params state: its ``gate``, or the paper's DAE gate at ``k``
    and ``horizon`` (how Table 1's jobs state it, :func:`aril.experiments.grids._setting_params`),
    with its attempt cap and grace steps."""
    gate = Gate.from_dict(p["gate"]) if "gate" in p else dae_gate(p["k"], p["horizon"])
    return ALSetting(
        p["n_demos"],
        p["gamma"],
        p["mu"],
        gate,
        attempt_cap=p.get("attempt_cap"),
        grace_steps=p.get("grace_steps", 0),
    )


def loop_metrics(res: LoopResult) -> dict[str, Any]:
    """The loop's counts and costs (:class:`aril.loop.algorithms.LoopStats`) as record metrics."""
    st = res.stats
    return {
        "n_demos": st.demos,
        "active_demos": st.active_demos,
        "passive_demos": st.passive_demos,
        "expert_steps": st.expert_steps,
        "labelled_steps": st.labelled_steps,
        "instances_tried": st.instances_tried,
        "no_alarm_instances": st.no_alarm_solved + st.no_alarm_failed,
        "no_alarm_solved": st.no_alarm_solved,
        "no_alarm_failed": st.no_alarm_failed,
        "cap_hits": st.cap_hits,
        "fallback_demos": st.fallback_demos,
        "failed_expert_demos": st.failed_expert_demos,
        "rejected": st.rejected,
        "takeover_steps": list(st.takeover_steps),
        "attempts": [[int(t), o] for t, o in st.attempts],
        "thresholds": list(st.thresholds),
        "retrains": st.retrains,
        "warm_retrains": st.warm_retrains,
        # Only an outcome signal's gate has these (aril.gate.outcome); other records keep
        # the fields they always had.
        **(
            {"outcome_fits": list(st.outcome_fits), "signal_alarms": st.signal_alarms}
            if st.outcome_fits
            else {}
        ),
    }


def evaluate_loop(job: Job, res: LoopResult, metrics: dict[str, Any]) -> dict[str, Any]:
    """Evaluate the loop's final bundle on the job's ``m_test`` test instances (or those of
    the stream its ``eval_stream`` param names, e.g. ``validation``) and build the record:
    ``metrics`` plus the success (``test_success``, overall and per instance, whichever
    stream it was), the config and the timings."""
    # A job that helps choose something is scored on the validation stream, never on test.
    stream = job.params.get("eval_stream", TEST_STREAM)
    ev = evaluate_policy(res.bundle, job.task, job.params["m_test"], stream=stream)
    metrics.update(test_success=ev.success_rate, test_successes=[bool(x) for x in ev.success])
    return {
        "metrics": metrics,
        "config": {"train": res.bundle.config.to_dict(), "params": dict(job.params)},
        "timings": {
            "loop_s": res.stats.seconds,
            "train_s": res.stats.train_s,
            "eval_s": ev.seconds,
            "physics_steps": res.stats.physics_steps + int(ev.physics_steps),
        },
    }


__all__ = ["evaluate_loop", "loop_metrics", "setting_from_params"]
