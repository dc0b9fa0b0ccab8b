"""``aril bench``: what aril's time goes to on this machine, measured side by side.

Everything runs in one invocation, so that the ratios (monitor cost over an env step, a
seed's wall time over its physics) hold even on a noisy, shared machine where absolute
times drift. Each figure is the median over repeated trials, with the spread (quartiles,
min and max) beside it; every timed section is warmed up first.

==========================  =====================================================================
field                       what is timed
==========================  =====================================================================
``env_step_us``             gymnasium-robotics' own ``step()`` (``gym.make(id).unwrapped.step``)
                            per task, on episodes as aril runs them: 20 gripper-randomising
                            actions, then the expert until solved (reach, grasp, carry, place)
``physics_step_us``         ``mujoco.mj_step(model, data, nstep=20)`` alone, replayed from the
                            very same states and actuation as the ``step()`` it is paired with
``env_overhead_ratio``      the two above, divided (episode by episode)
``monitor_us``              one :meth:`aril.monitor.Monitor.step` at batch 1 (policy action,
                            uncertainty score, threshold, trace), per estimator
``monitor_ratio``           ``monitor_us`` over ``env_step_us["pick_and_place"]``, timed in the
                            same round (env episodes and monitors take turns)
``retrain_s``               one :func:`aril.train.fit` (policy, DAE, dynamics at the paper's sizes,
                            default settings, one core) on 6000 ``pick_and_place`` transitions
``eval_step_ratio``         :func:`aril.evaluate.evaluate_policy` wall time (8 envs in lockstep,
                            the policy and a ``dae`` monitor included) per control step, over
                            ``physics_step_us["pick_and_place"]``
``table1_seed_s``           seed 0 of 1-cube Table 1 at the paper preset (its PL, AL-no-rollout
                            and AL-5-step jobs, two worker processes as ``--workers 2`` runs
                            them): the sum of the three jobs' wall times, split into physics
                            (time inside ``mj_step``), network inference (time inside the
                            monitor), training (the loops' retrains) and everything else
``physics_floor_ratio``     ``table1_seed_s`` over (physics steps run x ``physics_step_us``)
``peak_rss_mib``            the largest peak resident set of a Table 1 worker (``--quick``: of
                            this process)
==========================  =====================================================================

``--quick`` runs fewer trials and skips Table 1, but keeps every size (batch 1, T=5, K, B,
6000 transitions), so that its figures compare with a full run's.

Besides these fields the result has ``targets`` (the issue's limits, met or not), ``spread``
(quartiles, min, max, n of each median) and ``details``: among them the bare ``score`` cost
of each estimator, aril's own lean env step, and the evaluation's and the Table 1 seed's
wall time over *their own* time inside ``mj_step``. Physics per step depends on the states
(contacts) and, on a shared machine, on the neighbours, so that last ratio is the one to
trust when ``physics_step_us`` was measured at a calmer or busier moment.
"""

from __future__ import annotations

import contextlib
import math
import os
import platform
import resource
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from typing import Any

import numpy as np

TASK = "pick_and_place"
"""The task of the monitor, retrain, evaluation and Table 1 measurements (the paper's 1 cube)."""

RETRAIN_TRANSITIONS = 6000
"""Transitions of the retrain benchmark (about 330 expert demonstrations)."""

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

TARGETS: dict[str, tuple[str, float]] = {
    "monitor_ratio.dae": ("<=", 0.05),
    "monitor_ratio.dae_rollout": ("<=", 0.20),
    "retrain_s": ("<=", 3.0),
    "eval_step_ratio": ("<=", 1.2),
    "physics_floor_ratio": ("<=", 2.5),
    "peak_rss_mib": ("<", 1536.0),
}
"""The issue's targets: field -> (comparison, limit)."""


@dataclass(frozen=True)
class BenchConfig:
    """How many trials of each measurement; the sizes are fixed (see the module doc)."""

    name: str
    """``full`` or ``quick``."""
    env_trials: int
    """Expert episodes per task for ``env_step_us`` / ``physics_step_us``."""
    env_steps: int
    """Control steps per episode."""
    monitor_trials: int
    """Trials per estimator (interleaved across estimators)."""
    monitor_calls: int
    """Monitor steps per trial."""
    retrain_trials: int
    """Timed retrains (after one warm-up)."""
    eval_trials: int
    """Timed evaluations (after one warm-up)."""
    eval_episodes: int
    """Test instances per evaluation."""
    table1: bool
    """Run seed 0 of Table 1."""


FULL = BenchConfig("full", 10, 50, 9, 400, 3, 3, 100, True)
QUICK = BenchConfig("quick", 3, 50, 3, 300, 1, 1, 60, False)


# --- statistics and probes -------------------------------------------------------------------


def summarize(values: list[float]) -> dict[str, float]:
    """Median, quartiles, min, max and count of repeated measurements."""
    x = np.asarray(values, dtype=np.float64)
    q1, med, q3 = np.quantile(x, [0.25, 0.5, 0.75])
    return {
        "median": float(med),
        "q1": float(q1),
        "q3": float(q3),
        "min": float(x.min()),
        "max": float(x.max()),
        "n": int(x.size),
    }


class _Probe:
    """Wall time spent inside chosen functions, by wrapping them for the probe's lifetime.

    Used for the breakdown of a Table 1 job and of an evaluation: ``mujoco.mj_step`` (called
    as a module attribute by aril's envs and by gymnasium-robotics alike) and
    :meth:`Monitor.step_batch`. A wrapper costs well under a microsecond, against ~500 us
    of ``mj_step`` and tens of microseconds of a monitor step.
    """

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self._undo: list[Callable[[], None]] = []

    def wrap(self, owner: Any, attr: str, name: str) -> None:
        original = getattr(owner, attr)
        self.seconds[name] = 0.0
        self.calls[name] = 0
        clock = time.perf_counter
        seconds, calls = self.seconds, self.calls

        def timed(*args: Any, **kwargs: Any) -> Any:
            t = clock()
            try:
                return original(*args, **kwargs)
            finally:
                seconds[name] += clock() - t
                calls[name] += 1

        setattr(owner, attr, timed)
        self._undo.append(lambda: setattr(owner, attr, original))

    def close(self) -> None:
        while self._undo:
            self._undo.pop()()

    @classmethod
    @contextlib.contextmanager
    def standard(cls) -> Iterator[_Probe]:
        """Physics (``mj_step``), the extra ``mj_forward`` of aril's env, and the monitor."""
        import mujoco

        from aril.monitor import Monitor

        probe = cls()
        probe.wrap(mujoco, "mj_step", "physics")
        probe.wrap(mujoco, "mj_forward", "mj_forward")
        probe.wrap(Monitor, "step_batch", "inference")
        try:
            yield probe
        finally:
            probe.close()


def _progress(enabled: bool) -> Callable[[str], None]:
    t0 = time.perf_counter()

    def say(msg: str) -> None:
        if enabled:
            print(f"[bench {time.perf_counter() - t0:6.1f} s] {msg}", file=sys.stderr, flush=True)

    return say


# --- the machine -----------------------------------------------------------------------------


def _version(pkg: str) -> str | None:
    try:
        return version(pkg)
    except PackageNotFoundError:
        return None


def machine_info() -> dict[str, Any]:
    """CPU, cores and the versions that decide the numbers."""
    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError), open("/proc/cpuinfo") as f:
        for line in f:
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count() or 1
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "usable_cores": usable,
        "load_avg_1m": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "aril": _version("aril"),
        "numpy": _version("numpy"),
        "torch": _version("torch"),
        "mujoco": _version("mujoco"),
        "gymnasium": _version("gymnasium"),
        "gymnasium_robotics": _version("gymnasium-robotics"),
    }


# --- 1. env step and physics ----------------------------------------------------------------


class _EnvTimer:
    """``step()`` of gymnasium-robotics, raw ``mj_step`` and aril's lean step on the same states.

    A trial is one episode as aril runs them: an instance's 20 gripper-randomising actions,
    then the expert until the task is solved (at most ``steps`` more steps), so that the
    physics is the usual mix of free motion and contact (grasp, carry, place). Each control
    step is run three times from one saved simulator state: gymnasium-robotics' ``step()``,
    then its ``_set_action`` + ``mj_step`` alone (only the ``mj_step`` is timed), then
    :meth:`aril.envs.task_env.TaskEnv.advance`, which leaves the state the next step starts
    from. All three see identical physics.
    """

    def __init__(self, task: str, steps: int) -> None:
        import mujoco

        from aril.envs import make_env
        from aril.experts import make_expert

        self.task, self.steps = task, steps
        self.env = make_env(task)
        self.expert = make_expert(task)
        u = self.env.unwrapped
        self.spec = mujoco.mjtState.mjSTATE_INTEGRATION
        self.snap = np.empty(mujoco.mj_stateSize(u.model, self.spec))

    def trial(self, seed: int) -> tuple[float, float, float]:
        """One episode: mean microseconds per step of ``step()``, ``mj_step``, ``advance``."""
        import mujoco

        from aril.envs.instances import TaskInstance, sample_instance

        env, u = self.env, self.env.unwrapped
        m, d, snap, spec, nstep = u.model, u.data, self.snap, self.spec, u.n_substeps
        inst = sample_instance(self.task, seed)
        env.reset(options={"instance": TaskInstance(self.task, inst.cube_xy, inst.goal)})
        scripted = list(inst.gripper_actions)
        clock = time.perf_counter
        t_env = t_phys = t_lean = 0.0
        n = 0
        solved = False
        while n < len(scripted) + self.steps and not solved:
            a = scripted[n] if n < len(scripted) else self.expert(env.flat_state())
            a = np.clip(np.asarray(a, dtype=np.float64), -1.0, 1.0)
            mujoco.mj_getState(m, d, snap, spec)
            t = clock()
            u.step(a)
            t_env += clock() - t
            # Back to the saved state, its kinematics recomputed (the actuation reads them).
            mujoco.mj_setState(m, d, snap, spec)
            mujoco.mj_forward(m, d)
            u._set_action(a)
            t = clock()
            mujoco.mj_step(m, d, nstep=nstep)
            t_phys += clock() - t
            mujoco.mj_setState(m, d, snap, spec)
            mujoco.mj_forward(m, d)
            t = clock()
            _, solved, _ = env.advance(a)
            t_lean += clock() - t
            solved = solved and n >= len(scripted)
            n += 1
        return t_env / n * 1e6, t_phys / n * 1e6, t_lean / n * 1e6


def measure_env(task: str, trials: int, steps: int) -> dict[str, dict[str, float]]:
    """Statistics of ``env_step_us``, ``physics_step_us``, ``lean_step_us`` over ``trials``
    episodes (:class:`_EnvTimer`), after one warm-up episode."""
    timer = _EnvTimer(task, steps)
    runs = [timer.trial(10_000 + k) for k in range(trials + 1)][1:]
    names = ("env_step_us", "physics_step_us", "lean_step_us")
    return {n: summarize([r[i] for r in runs]) for i, n in enumerate(names)}


# --- 2. the monitor --------------------------------------------------------------------------


class _MonitorTimer:
    """One monitor step and one bare ``score`` at batch 1, per estimator, in microseconds.

    The states are the bundle's training states, one after another; each estimator's
    monitor has the paper's threshold rule, so the alarm bookkeeping runs as in a loop.
    """

    def __init__(self, bundle: Any, calls: int) -> None:
        from aril.monitor import Monitor
        from aril.uncertainty import make_estimator, multiple_threshold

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
    """Statistics of :class:`_MonitorTimer` over ``trials`` (after a warm-up trial):
    ``{key: {"monitor_us": stats, "score_us": stats}}``, plus ``{"act": {"act_us": stats}}``."""
    timer = _MonitorTimer(bundle, calls)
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
    """Items 1 and 2 in interleaved rounds: an episode of each task, then every monitor.

    A burst of background load then hits an env step and the monitor it is compared with
    alike; the monitor ratios are taken round by round.

    Returns:
        Per-round values: ``env[task][field]`` and ``mon[key][field]`` (``monitor_us``,
        ``score_us``, ``monitor_ratio``).
    """
    from aril.tasks import TASKS

    timers = {t: _EnvTimer(t, cfg.env_steps) for t in TASKS}
    mtimer = _MonitorTimer(bundle, cfg.monitor_calls)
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


# --- 3. retraining ---------------------------------------------------------------------------


def retrain_dataset(transitions: int = RETRAIN_TRANSITIONS, seed: int = 1) -> Any:
    """The first expert demonstrations of a seed whose transitions reach ``transitions``."""
    from aril.data import DemoDataset, collect

    n = math.ceil(transitions / 16)  # a pick_and_place demonstration is ~17 steps on average
    while True:
        ds = collect(TASK, n, seed=seed)
        lengths = np.cumsum([len(t) for t in ds.trajectories])
        if lengths[-1] >= transitions:
            k = int(np.searchsorted(lengths, transitions)) + 1
            return DemoDataset(ds.task, ds.trajectories[:k], dict(ds.metadata))
        n = int(n * 1.3) + 1


def measure_retrain(ds: Any, trials: int) -> tuple[dict[str, float], Any, dict[str, Any]]:
    """Wall time of :func:`aril.train.fit` with the default config (one thread).

    Returns:
        Statistics, the last bundle, and the per-network seconds of the last fit.
    """
    from aril.config import TrainConfig
    from aril.data import DemoDataset
    from aril.train import fit

    warm = TrainConfig.for_task(TASK, policy_steps=20, dae_steps=20, dynamics_steps=20)
    fit(DemoDataset(ds.task, ds.trajectories[:10]), warm)  # torch's one-off warm-up
    times, bundle = [], None
    for _ in range(trials):
        t = time.perf_counter()
        bundle = fit(ds)
        times.append(time.perf_counter() - t)
    return summarize(times), bundle, dict(bundle.info.get("seconds", {}))  # type: ignore[union-attr]


# --- evaluation ------------------------------------------------------------------------------


def measure_eval(
    bundle: Any, physics_us: float, trials: int, episodes: int
) -> tuple[dict[str, float], dict[str, Any]]:
    """:func:`~aril.evaluate.evaluate_policy` with a ``dae`` monitor, per control step.

    Returns:
        Statistics of ``eval_step_ratio`` and details (microseconds per step: wall, time in
        ``mj_step``, in the monitor; success rates).
    """
    from aril.evaluate import evaluate_policy
    from aril.uncertainty import make_estimator, multiple_threshold

    est = make_estimator("dae", bundle)
    thr = multiple_threshold(bundle, est, MONITOR_THRESHOLD_K)
    evaluate_policy(bundle, TASK, 8, seed=99, estimator=est, threshold=thr)  # warm-up
    ratios, wall, phys, infer, success = [], [], [], [], []
    for trial in range(trials):
        with _Probe.standard() as probe:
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
        "wall_over_own_physics": _median_ratio(wall, phys),
        "success_rate": success,
    }
    return summarize(ratios), details


# --- 4. one seed of Table 1 ------------------------------------------------------------------


def table1_probe_job(job: Any) -> dict[str, Any]:
    """A Table 1 job (:func:`aril.experiments.run_job`) with the time breakdown added.

    Runs in a runner worker; its record's ``timings`` gain ``physics_s`` (inside
    ``mj_step``), ``mj_forward_s``, ``inference_s`` (inside the monitor) and the worker's
    ``peak_rss_mib`` so far.
    """
    from aril.experiments import run_job

    with _Probe.standard() as probe:
        t = time.perf_counter()
        out = dict(run_job(job))
        wall = time.perf_counter() - t
    timings = dict(out.get("timings", {}))
    timings.update(
        probe_wall_s=wall,
        physics_s=probe.seconds["physics"],
        mj_forward_s=probe.seconds["mj_forward"],
        inference_s=probe.seconds["inference"],
        monitor_steps=probe.calls["inference"],
        peak_rss_mib=_peak_rss_mib(),
    )
    out["timings"] = timings
    return out


def _peak_rss_mib() -> float:
    """This process's peak resident set size, MiB.

    Linux's ``VmHWM``, not ``getrusage``: a spawned worker inherits its parent's
    ``ru_maxrss`` (it survives fork and exec), so a worker started by a big driver would
    report the driver's peak instead of its own.
    """
    with contextlib.suppress(OSError), open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0  # kB
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def measure_table1_seed(physics_us: float, workers: int = 2) -> dict[str, Any]:
    """Seed 0 of 1-cube Table 1 at the paper preset, its three jobs on ``workers`` workers.

    Returns:
        The breakdown: per-job seconds, their sum (``wall``), physics, inference, training,
        other, physics steps and the floor ratio, peak RSS and the jobs' test success.
    """
    from aril.experiments import jobs_for
    from aril.presets import PAPER
    from aril.runner import run_jobs

    jobs = [j for j in jobs_for("table1", PAPER, (TASK,)) if j.seed == 0]
    with tempfile.TemporaryDirectory(prefix="aril-bench-") as tmp:
        t = time.perf_counter()
        records = run_jobs(jobs, table1_probe_job, tmp, workers=workers, progress=False)
        elapsed = time.perf_counter() - t
    per_job = {}
    for r in records:
        tm = r["timings"]
        per_job[r["job"]["method"]] = {
            "wall_s": tm["probe_wall_s"],
            "physics_s": tm["physics_s"],
            "inference_s": tm["inference_s"],
            "training_s": tm["train_s"],
            "mj_forward_s": tm["mj_forward_s"],
            "eval_s": tm["eval_s"],
            "physics_steps": tm["physics_steps"],
            "monitor_steps": tm["monitor_steps"],
            "retrains": r["metrics"].get("retrains"),
            "test_success": r["metrics"].get("test_success"),
            "peak_rss_mib": tm["peak_rss_mib"],
        }
    tot = {k: sum(v[k] for v in per_job.values()) for k in ("wall_s", "physics_s", "inference_s")}
    training = sum(v["training_s"] for v in per_job.values())
    steps = sum(v["physics_steps"] for v in per_job.values())
    floor = steps * physics_us * 1e-6
    return {
        "wall": tot["wall_s"],
        "physics": tot["physics_s"],
        "inference": tot["inference_s"],
        "training": training,
        "other": tot["wall_s"] - tot["physics_s"] - tot["inference_s"] - training,
        "mj_forward": sum(v["mj_forward_s"] for v in per_job.values()),
        "physics_steps": steps,
        "physics_floor_s": floor,
        "physics_floor_ratio": tot["wall_s"] / floor,
        "wall_over_own_physics": tot["wall_s"] / tot["physics_s"],
        "workers": workers,
        "elapsed_s": elapsed,
        "peak_rss_mib": max(v["peak_rss_mib"] for v in per_job.values()),
        "jobs": per_job,
    }


# --- the whole run ---------------------------------------------------------------------------


def run_bench(quick: bool = False, progress: bool = True) -> dict[str, Any]:
    """Every measurement of ``aril bench``; returns the JSON-ready result object."""
    import torch

    from aril.tasks import TASKS
    from aril.train import train_baselines

    cfg = QUICK if quick else FULL
    say = _progress(progress)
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

        say("env step, physics and the monitor at batch 1, in interleaved rounds")
        bundle = train_baselines(bundle)
        env, mon = measure_steps_and_monitor(bundle, cfg)
        for group in ("env_step_us", "physics_step_us"):
            out[group] = {t: summarize(env[t][group])["median"] for t in TASKS}
            for t in TASKS:
                spread[f"{group}.{t}"] = summarize(env[t][group])
        # Ratios episode by episode (one episode timed both ways), then their median.
        out["env_overhead_ratio"] = {
            t: _median_ratio(env[t]["env_step_us"], env[t]["physics_step_us"]) for t in TASKS
        }
        details["lean_step_us"] = {t: summarize(env[t]["lean_step_us"])["median"] for t in TASKS}
        details["lean_overhead_ratio"] = {
            t: _median_ratio(env[t]["lean_step_us"], env[t]["physics_step_us"]) for t in TASKS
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

        if cfg.table1:
            say("one seed of Table 1 (paper preset, 1 cube, 2 workers): about a minute")
            t1 = measure_table1_seed(phys_us)
            out["table1_seed_s"] = {
                k: t1[k] for k in ("wall", "physics", "inference", "training", "other")
            }
            out["physics_floor_ratio"] = t1["physics_floor_ratio"]
            out["peak_rss_mib"] = t1["peak_rss_mib"]
            details["table1"] = t1
        else:
            say("Table 1 skipped (--quick)")
            out["table1_seed_s"] = None
            out["physics_floor_ratio"] = None
            out["peak_rss_mib"] = _peak_rss_mib()
        out["targets"] = check_targets(out)
        out["spread"] = spread
        out["details"] = details
        out["bench"]["seconds"] = time.perf_counter() - t_start
        return out
    finally:
        torch.set_num_threads(prev_threads)


def _median_ratio(num: list[float], den: list[float]) -> float:
    return summarize([a / b for a, b in zip(num, den, strict=True)])["median"]


def _field(result: dict[str, Any], path: str) -> Any:
    v: Any = result
    for part in path.split("."):
        v = v.get(part) if isinstance(v, dict) else None
    return v


def check_targets(result: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The issue's targets against ``result``: ``{field: {"limit", "value", "met"}}``
    (``met`` is ``None`` when the field was not measured)."""
    out: dict[str, dict[str, Any]] = {}
    for path, (op, limit) in TARGETS.items():
        v = _field(result, path)
        met = None if v is None else (v <= limit if op == "<=" else v < limit)
        out[path] = {"limit": f"{op} {limit:g}", "value": v, "met": met}
    mu = result.get("monitor_us", {})
    if mu:
        roll = mu["dae_rollout"]
        for other in ("mc_dropout_k20", "ensemble"):
            out[f"monitor_us.dae_rollout < monitor_us.{other}"] = {
                "limit": f"< {mu[other]:.1f}",
                "value": roll,
                "met": roll < mu[other],
            }
    return out


# --- the table -------------------------------------------------------------------------------


def _fmt(v: float | None, unit: str = "") -> str:
    if v is None:
        return "-"
    if abs(v) >= 100:
        return f"{v:.0f}{unit}"
    if abs(v) >= 10:
        return f"{v:.1f}{unit}"
    return f"{v:.3g}{unit}"


def format_table(result: dict[str, Any]) -> str:
    """The result as a plain-text table (medians, with the interquartile range)."""
    rows: list[tuple[str, str, str]] = []
    spread = result.get("spread", {})

    def iqr(key: str) -> str:
        s = spread.get(key)
        return f"{_fmt(s['q1'])} - {_fmt(s['q3'])}" if s else ""

    for t, v in result["env_step_us"].items():
        rows.append((f"env_step_us[{t}]", _fmt(v), iqr(f"env_step_us.{t}")))
        phys = result["physics_step_us"][t]
        rows.append((f"physics_step_us[{t}]", _fmt(phys), iqr(f"physics_step_us.{t}")))
        rows.append((f"env_overhead_ratio[{t}]", _fmt(result["env_overhead_ratio"][t]), ""))
    for k, v in result["monitor_us"].items():
        rows.append((f"monitor_us[{k}]", _fmt(v), iqr(f"monitor_us.{k}")))
    for k, v in result["monitor_ratio"].items():
        rows.append((f"monitor_ratio[{k}]", _fmt(v), ""))
    rows.append(("retrain_s", _fmt(result["retrain_s"]), iqr("retrain_s")))
    rows.append(("eval_step_ratio", _fmt(result["eval_step_ratio"]), iqr("eval_step_ratio")))
    d = result.get("details", {})
    own = "  (over its own mj_step time)"
    if "eval" in d:
        rows.append((own, _fmt(d["eval"]["wall_over_own_physics"]), ""))
    t1 = result.get("table1_seed_s")
    if t1:
        for k, v in t1.items():
            rows.append((f"table1_seed_s[{k}]", _fmt(v), ""))
    rows.append(("physics_floor_ratio", _fmt(result.get("physics_floor_ratio")), ""))
    if "table1" in d:
        rows.append((own, _fmt(d["table1"]["wall_over_own_physics"]), ""))
    rows.append(("peak_rss_mib", _fmt(result.get("peak_rss_mib")), ""))
    w = max(len(r[0]) for r in rows)
    lines = [f"{'field':<{w}}  {'median':>9}  interquartile range", "-" * (w + 34)]
    lines += [f"{a:<{w}}  {b:>9}  {c}" for a, b, c in rows]
    lines += ["", "targets:"]
    for name, tgt in result.get("targets", {}).items():
        mark = {True: "met", False: "NOT met", None: "not measured"}[tgt["met"]]
        lines.append(f"  {name} {tgt['limit']}: {_fmt(tgt['value'])} ({mark})")
    b = result["bench"]
    lines += [
        "",
        f"machine: {b['cpu']}, {b['cores']} cores ({b['usable_cores']} usable), "
        f"load {b['load_avg_1m']:.2f}; python {b['python']}, numpy {b['numpy']}, "
        f"torch {b['torch']}, mujoco {b['mujoco']}, gymnasium-robotics "
        f"{b['gymnasium_robotics']}; mode {b['mode']}, {b['seconds']:.0f} s",
    ]
    return "\n".join(lines)


__all__ = [
    "ESTIMATORS",
    "FULL",
    "QUICK",
    "TARGETS",
    "BenchConfig",
    "check_targets",
    "format_table",
    "machine_info",
    "measure_env",
    "measure_eval",
    "measure_monitor",
    "measure_retrain",
    "measure_table1_seed",
    "retrain_dataset",
    "run_bench",
    "summarize",
    "table1_probe_job",
]
