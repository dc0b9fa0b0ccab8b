"""``monitor_us`` and ``monitor_ratio``: one monitor step at batch 1, per estimator, timed in
rounds interleaved with the env steps it is compared with."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from aril.bench.timing import TASK, BenchConfig, summarize
from aril.gate.monitor import Monitor
from aril.gate.uncertainty import make_estimator, multiple_threshold
from aril.tasks import TASKS

ESTIMATORS: dict[str, tuple[str, dict[str, Any]]] = {
    "dae": ("dae", {}),
    "dae_rollout": ("dae_rollout", {"horizon": 5}),
    "mc_dropout_k5": ("mc_dropout", {"passes": 5}),
    "mc_dropout_k20": ("mc_dropout", {"passes": 20}),
    "ensemble": ("ensemble", {}),
}
"""Benchmark key -> (registry name, parameters). The ensemble has the config's B = 5."""

MONITOR_THRESHOLD_K = 1.5
"""Threshold multiple of the monitors (Table 3, 1 cube, no rollouts); it only decides how
often the alarm bookkeeping runs."""


class MonitorTimer:
    """One monitor step and one bare ``score`` at batch 1, per estimator, in microseconds.

    The states are the bundle's training states, one after another; each estimator's
    monitor has the paper's threshold rule, so the alarm bookkeeping runs as in a loop.
    """

    def __init__(self, bundle: Any, calls: int) -> None:
        self.bundle = bundle
        self.states = np.ascontiguousarray(bundle.train_states[:calls])
        self.singles = [s[None, :] for s in self.states]
        self.setups = {}
        for key, (name, params) in ESTIMATORS.items():
            est = make_estimator(name, bundle, **params)
            thr = multiple_threshold(bundle, est, MONITOR_THRESHOLD_K)
            self.setups[key] = (est, Monitor.from_parts(bundle, est, thr))

    def trial(self) -> dict[str, tuple[float, float]]:
        """``{key: (monitor_us, score_us)}``, and ``act`` (``bundle.act`` alone, twice)."""
        clock = time.perf_counter
        n = len(self.states)
        out = {}
        for key, (est, mon) in self.setups.items():
            mon.reset()
            t = clock()
            for s in self.states:
                mon.step(s)
            t_mon = (clock() - t) / n * 1e6
            t = clock()
            for s in self.singles:
                est.score(s)
            out[key] = (t_mon, (clock() - t) / n * 1e6)
        t = clock()
        for s in self.singles:
            self.bundle.act(s)
        t_act = (clock() - t) / n * 1e6
        out["act"] = (t_act, t_act)
        return out


def measure_monitor(bundle: Any, trials: int, calls: int) -> dict[str, dict[str, Any]]:
    """Statistics of :class:`MonitorTimer` over ``trials`` (after a warm-up trial):
    ``{key: {"monitor_us": stats, "score_us": stats}}``, plus ``{"act": {"act_us": stats}}``."""
    timer = MonitorTimer(bundle, calls)
    runs = [timer.trial() for _ in range(trials + 1)][1:]
    res: dict[str, dict[str, Any]] = {
        k: {
            "monitor_us": summarize([r[k][0] for r in runs]),
            "score_us": summarize([r[k][1] for r in runs]),
        }
        for k in ESTIMATORS
    }
    res["act"] = {"act_us": summarize([r["act"][0] for r in runs])}
    return res


def measure_steps_and_monitor(
    bundle: Any, cfg: BenchConfig
) -> tuple[dict[str, dict[str, list[float]]], dict[str, dict[str, list[float]]]]:
    """Env steps and monitors in interleaved rounds: an episode of each task, then every
    monitor.

    A burst of background load then hits an env step and the monitor it is compared with
    alike; the monitor ratios are taken round by round.

    Returns:
        Per-round values: ``env[task][field]`` and ``mon[key][field]`` (``monitor_us``,
        ``score_us``, ``monitor_ratio``).
    """
    timers = {t: TASKS[t].step_timer(cfg.env_steps) for t in TASKS}
    mtimer = MonitorTimer(bundle, cfg.monitor_calls)
    env: dict[str, dict[str, list[float]]] = {
        t: {"env_step_us": [], "physics_step_us": [], "lean_step_us": []} for t in TASKS
    }
    mon: dict[str, dict[str, list[float]]] = {
        k: {"monitor_us": [], "score_us": [], "monitor_ratio": []} for k in [*ESTIMATORS, "act"]
    }
    rounds = max(cfg.env_trials, cfg.monitor_trials)
    for r in range(rounds + 1):  # round 0 warms up
        steps = {t: timers[t].trial(10_000 + r) for t in TASKS}
        m = mtimer.trial()
        if not r:
            continue
        for t, (e, p, lean) in steps.items():
            env[t]["env_step_us"].append(e)
            env[t]["physics_step_us"].append(p)
            env[t]["lean_step_us"].append(lean)
        for k, (mu, su) in m.items():
            mon[k]["monitor_us"].append(mu)
            mon[k]["score_us"].append(su)
            mon[k]["monitor_ratio"].append(mu / steps[TASK][0])
    return env, mon
