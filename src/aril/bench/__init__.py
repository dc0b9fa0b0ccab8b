"""``aril bench``: what aril's time goes to on this machine, measured side by side.

Everything runs in one invocation, so that the ratios (monitor cost over an env step, a
seed's wall time over its physics) hold even on a noisy, shared machine where absolute
times drift. Each figure is the median over repeated trials, with the spread (quartiles,
min and max) beside it; every timed section is warmed up first.

==============================  ===================================================================
field                           what is timed
==============================  ===================================================================
``env_step_us``                 gymnasium-robotics' own ``step()`` (``gym.make(id).unwrapped.step``)
                                per task, on episodes as aril runs them: 20 gripper-randomising
                                actions, then the expert until solved (reach, grasp, carry, place)
``physics_step_us``             ``mujoco.mj_step(model, data, nstep=20)`` alone, replayed from the
                                very same states and actuation as the ``step()`` it is paired with
``env_overhead_ratio``          the two above, divided (episode by episode)
``monitor_us``                  one :meth:`aril.gate.monitor.Monitor.step` at batch 1 (policy
                                action, uncertainty score, threshold, trace), per estimator
``monitor_ratio``               ``monitor_us`` over ``env_step_us["pick_and_place"]``, timed in the
                                same round (env episodes and monitors take turns)
``retrain_s``                   one :func:`aril.gate.fitting.fit` (policy, DAE, dynamics at the
                                paper's sizes, default settings, one core) on 6000
                                ``pick_and_place`` transitions
``gemm_gflops``                 per network of that fit: this machine's float32 GEMM rate at the
                                network's own layer shapes, forward and backward, one thread
                                (:mod:`~aril.bench.compute_floor`)
``training_floor_ratio``        per network: its seconds in that fit (median over the trials)
                                over its training arithmetic floor (steps x the step's GEMM time:
                                GEMMs only, no activations, loss, gather, noise or Adam)
``eval_step_ratio``             :func:`aril.loop.evaluate.evaluate_policy` wall time (8 envs in
                                lockstep, the policy and a ``dae`` monitor included) per control
                                step, over ``physics_step_us["pick_and_place"]``
``table1_seed_s``               seed 0 of 1-cube Table 1 at the paper preset (its PL, AL-no-rollout
                                and AL-5-step jobs, two worker processes as ``--workers 2`` runs
                                them): the sum of the three jobs' wall times, split into physics
                                (time inside ``mj_step``), network inference (time inside the
                                monitor), training (the loops' retrains) and everything else
``physics_floor_ratio``         ``table1_seed_s`` over (physics steps run x ``physics_step_us``)
``sweep_floor_ratio``           the same over seeds 0-2 of that Table 1 (9 jobs, two workers): the
                                sum of the jobs' wall times over their physics steps x
                                ``physics_step_us`` (:mod:`~aril.bench.sweep`; ``aril bench
                                --from-records DIR`` computes it for any finished run)
``compute_floor_ratio``         ``table1_seed_s`` over (physics floor + the training floor of the
                                seed's retrains, their data sizes estimated from the records)
``sweep_compute_floor_ratio``   the same over the sweep (``--from-records`` gives it too)
``peak_rss_mib``                the largest peak resident set of a Table 1 worker (``--quick``: of
                                this process)
``camera_frame_ms``             per family (``pick_and_place``, ``mw_reach``, ``rs_lift``): a
                                frame of ``aril serve``'s camera, render and JPEG, from the offer
                                of an expert step's state to the frame's publication
                                (:mod:`~aril.bench.camera`); the page's frame rate is 1000 over it
==============================  ===================================================================

``--quick`` runs fewer trials and skips Table 1, but keeps every size (batch 1, T=5, K, B,
6000 transitions, 320x240 frames), so that its figures compare with a full run's.

Besides these fields the result has ``targets`` (the issue's limits, met or not), ``spread``
(quartiles, min, max, n of each median) and ``details``: among them the bare ``score`` cost
of each estimator, aril's own lean env step, and the evaluation's and the Table 1 seed's
wall time over *their own* time inside ``mj_step``. Physics per step depends on the states
(contacts) and, on a shared machine, on the neighbours, so that last ratio is the one to
trust when ``physics_step_us`` was measured at a calmer or busier moment.

The measurements live in one module each: :mod:`~aril.bench.env` (env step, physics, lean
step), :mod:`~aril.bench.monitor` (monitors, interleaved with env steps),
:mod:`~aril.bench.retrain`, :mod:`~aril.bench.compute_floor` (GEMM rates and training
floors), :mod:`~aril.bench.evaluation`, :mod:`~aril.bench.camera` (the serve camera's
frames) and :mod:`~aril.bench.table1`; :mod:`~aril.bench.timing` has the trial counts,
statistics and probes, and :mod:`~aril.bench.result` the targets and the table.
:func:`run_bench` runs them all.
"""

from __future__ import annotations

import time
from typing import Any

import torch

from aril.bench.camera import CAMERA_TASKS, measure_camera
from aril.bench.compute_floor import GemmTimer, retrain_floor
from aril.bench.env import measure_env
from aril.bench.evaluation import measure_eval
from aril.bench.monitor import ESTIMATORS, measure_monitor, measure_steps_and_monitor
from aril.bench.result import TARGETS, check_targets, format_table
from aril.bench.retrain import RETRAIN_TRANSITIONS, measure_retrain, retrain_dataset
from aril.bench.table1 import measure_table1_seed, table1_probe_job
from aril.bench.timing import (
    FULL,
    QUICK,
    TASK,
    BenchConfig,
    machine_info,
    median_ratio,
    peak_rss_mib,
    progress_printer,
    summarize,
)

# Under the name of the former single module (tests/test_bench.py uses it).
from aril.bench.timing import Probe as _Probe  # noqa: F401
from aril.gate.fitting import train_baselines
from aril.tasks import TASKS


def run_bench(quick: bool = False, progress: bool = True) -> dict[str, Any]:
    """Every measurement of ``aril bench``; returns the JSON-ready result object."""
    cfg = QUICK if quick else FULL
    say = progress_printer(progress)
    t_start = time.perf_counter()
    prev_threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as in a runner worker: one core
    try:
        out: dict[str, Any] = {"bench": {**machine_info(), "mode": cfg.name}}
        spread: dict[str, Any] = {}
        details: dict[str, Any] = {}

        say(f"retrain on {RETRAIN_TRANSITIONS} transitions (collecting the demos first)")
        t = time.perf_counter()
        ds = retrain_dataset()
        details["retrain_data"] = {
            "transitions": ds.n_transitions,
            "demos": len(ds),
            "collect_s": time.perf_counter() - t,
        }
        retrain, bundle, per_net = measure_retrain(ds, cfg.retrain_trials)
        details["retrain_seconds_by_net"] = per_net

        say("GEMM rates at the networks' shapes (the training floor)")
        timer = GemmTimer()
        floors = retrain_floor(bundle.config, TASK, bundle.info["transitions"], per_net, timer)
        details["compute_floor"] = floors
        out["gemm_gflops"] = {n: f["gemm_gflops"] for n, f in floors.items()}
        out["training_floor_ratio"] = {n: f["ratio"] for n, f in floors.items()}

        say("env step, physics and the monitor at batch 1, in interleaved rounds")
        bundle = train_baselines(bundle)
        env, mon = measure_steps_and_monitor(bundle, cfg)
        for group in ("env_step_us", "physics_step_us"):
            out[group] = {t: summarize(env[t][group])["median"] for t in TASKS}
            for t in TASKS:
                spread[f"{group}.{t}"] = summarize(env[t][group])
        # Ratios episode by episode (one episode timed both ways), then their median.
        out["env_overhead_ratio"] = {
            t: median_ratio(env[t]["env_step_us"], env[t]["physics_step_us"]) for t in TASKS
        }
        details["lean_step_us"] = {t: summarize(env[t]["lean_step_us"])["median"] for t in TASKS}
        details["lean_overhead_ratio"] = {
            t: median_ratio(env[t]["lean_step_us"], env[t]["physics_step_us"]) for t in TASKS
        }
        out["monitor_us"] = {k: summarize(mon[k]["monitor_us"])["median"] for k in ESTIMATORS}
        out["monitor_ratio"] = {k: summarize(mon[k]["monitor_ratio"])["median"] for k in ESTIMATORS}
        for k in ESTIMATORS:
            spread[f"monitor_us.{k}"] = summarize(mon[k]["monitor_us"])
            spread[f"monitor_ratio.{k}"] = summarize(mon[k]["monitor_ratio"])
        details["score_us"] = {k: summarize(mon[k]["score_us"])["median"] for k in ESTIMATORS}
        details["act_us"] = summarize(mon["act"]["monitor_us"])["median"]
        details["estimators"] = {k: {"name": n, **p} for k, (n, p) in ESTIMATORS.items()}
        out["retrain_s"] = retrain["median"]
        spread["retrain_s"] = retrain

        say("evaluation in lockstep")
        phys_us = out["physics_step_us"][TASK]
        ev, ev_details = measure_eval(bundle, phys_us, cfg.eval_trials, cfg.eval_episodes)
        out["eval_step_ratio"] = ev["median"]
        spread["eval_step_ratio"] = ev
        details["eval"] = ev_details

        say(f"aril serve's camera: {cfg.camera_frames} frames on each of {', '.join(CAMERA_TASKS)}")
        out["camera_frame_ms"] = {}
        for t in CAMERA_TASKS:
            cam = measure_camera(t, cfg.camera_frames)
            out["camera_frame_ms"][t] = cam["median"]
            spread[f"camera_frame_ms.{t}"] = cam

        if cfg.table1:
            say("seeds 0-2 of Table 1 (paper preset, 1 cube, 2 workers): a few minutes")
            t1 = measure_table1_seed(phys_us, timer=timer)
            out["table1_seed_s"] = {
                k: t1[k] for k in ("wall", "physics", "inference", "training", "other")
            }
            out["physics_floor_ratio"] = t1["physics_floor_ratio"]
            out["sweep_floor_ratio"] = t1["sweep"]["sweep_floor_ratio"]
            out["compute_floor_ratio"] = t1["compute_floor_ratio"]
            out["sweep_compute_floor_ratio"] = t1["sweep"]["sweep_compute_floor_ratio"]
            out["peak_rss_mib"] = t1["peak_rss_mib"]
            details["table1"] = t1
        else:
            say("Table 1 skipped (--quick)")
            out["table1_seed_s"] = None
            out["physics_floor_ratio"] = None
            out["sweep_floor_ratio"] = None
            out["compute_floor_ratio"] = None
            out["sweep_compute_floor_ratio"] = None
            out["peak_rss_mib"] = peak_rss_mib()
        out["targets"] = check_targets(out)
        out["spread"] = spread
        out["details"] = details
        out["bench"]["seconds"] = time.perf_counter() - t_start
        return out
    finally:
        torch.set_num_threads(prev_threads)


__all__ = [
    "CAMERA_TASKS",
    "ESTIMATORS",
    "FULL",
    "QUICK",
    "TARGETS",
    "BenchConfig",
    "GemmTimer",
    "check_targets",
    "format_table",
    "machine_info",
    "measure_camera",
    "measure_env",
    "measure_eval",
    "measure_monitor",
    "measure_retrain",
    "measure_table1_seed",
    "retrain_dataset",
    "retrain_floor",
    "run_bench",
    "summarize",
    "table1_probe_job",
]
