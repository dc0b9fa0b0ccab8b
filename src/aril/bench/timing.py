"""The clock of ``aril bench``: trial counts, statistics of repeated trials, time probes, and
the machine the figures were taken on."""

from __future__ import annotations

import contextlib
import os
import platform
import resource
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from typing import Any

import mujoco
import numpy as np

from aril import kernels
from aril.gate.monitor import Monitor

TASK = "pick_and_place"
"""The task of the monitor, retrain, evaluation and Table 1 measurements (the paper's 1 cube)."""


@dataclass(frozen=True)
class BenchConfig:
    """How many trials of each measurement; the sizes are fixed (see :mod:`aril.bench`)."""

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
    camera_frames: int = 20
    """Timed frames of ``aril serve``'s camera per task (after one warm-up)."""


FULL = BenchConfig("full", 10, 50, 9, 400, 3, 3, 100, True, camera_frames=60)
QUICK = BenchConfig("quick", 3, 50, 3, 300, 1, 1, 60, False)


# --- statistics ------------------------------------------------------------------------------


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


def median_ratio(num: list[float], den: list[float]) -> float:
    """The median of the pairwise ratios ``num[i] / den[i]`` (trial by trial)."""
    return summarize([a / b for a, b in zip(num, den, strict=True)])["median"]


# --- probes ----------------------------------------------------------------------------------


class Probe:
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
    def standard(cls) -> Iterator[Probe]:
        """Physics (``mj_step``), the extra ``mj_forward`` of aril's env, and the monitor."""
        probe = cls()
        probe.wrap(mujoco, "mj_step", "physics")
        probe.wrap(mujoco, "mj_forward", "mj_forward")
        probe.wrap(Monitor, "step_batch", "inference")
        try:
            yield probe
        finally:
            probe.close()


def progress_printer(enabled: bool) -> Callable[[str], None]:
    """A function that prints a message on stderr with the seconds since this call."""
    t0 = time.perf_counter()

    def say(msg: str) -> None:
        if enabled:
            print(f"[bench {time.perf_counter() - t0:6.1f} s] {msg}", file=sys.stderr, flush=True)

    return say


# --- the machine -----------------------------------------------------------------------------


def peak_rss_mib() -> float:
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


def _version(pkg: str) -> str | None:
    try:
        return version(pkg)
    except PackageNotFoundError:
        return None


def machine_info() -> dict[str, Any]:
    """CPU, cores and the versions that decide the numbers."""
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count() or 1
    return {
        **kernels.machine_info(),  # the CPU's model and whether the deterministic mode is on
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
