"""Deterministic numeric kernels: the same records on any x86-64 CPU, Intel or AMD.

MKL, ATen, oneDNN, OpenBLAS and numpy each pick their floating-point kernels by the CPU they
load on (AVX-512 on one Xeon, AVX2 on an EPYC, ...), and kernels of different widths sum in
different orders. So the same training gives weights that differ in the last bits between
machines, and after a few hundred optimiser steps and a few dozen closed-loop episodes those
bits become different per-instance test outcomes. On one AMD EPYC machine the same tiny
training hashed four ways under four kernel settings.

``ARIL_DETERMINISTIC=1`` (or ``aril --deterministic``) fixes every one of those choices
before numpy and torch load, to kernels every x86-64-v2 CPU runs:

========================  ==============  ==============================================
variable                  value           what it fixes
========================  ==============  ==============================================
MKL_CBWR                  COMPATIBLE      MKL's conditional numerical reproducibility:
                                          one SSE2 code path on every CPU (torch's GEMM)
ATEN_CPU_CAPABILITY       default         ATen's own kernels without AVX2/AVX-512
ONEDNN_MAX_CPU_ISA        SSE41           oneDNN's ISA ceiling
OPENBLAS_CORETYPE         Nehalem         numpy's BLAS (the numpy inference fast path)
NPY_DISABLE_CPU_FEATURES  X86_V3 ...      numpy's dispatched ufunc kernels (tanh, expm1)
OMP/MKL/OPENBLAS threads  1               one thread: no thread-count-dependent splits
========================  ==============  ==============================================

The mode costs speed (measured by ``aril bench`` in both modes, see the README), and it
only fixes kernels: MuJoCo's physics and aril's experts already give bit-identical numbers
on every CPU, since they run the same compiled code everywhere.

This module imports nothing but the standard library, because it must run before numpy.
"""

from __future__ import annotations

import os
import platform
import sys

DETERMINISTIC_ENV = "ARIL_DETERMINISTIC"
"""Environment variable: ``1`` turns the deterministic mode on (``0`` or unset: off)."""

FIXED_KERNELS: dict[str, str] = {
    "MKL_CBWR": "COMPATIBLE",
    "ATEN_CPU_CAPABILITY": "default",
    "ONEDNN_MAX_CPU_ISA": "SSE41",
    "OPENBLAS_CORETYPE": "Nehalem",
    # Every dispatch target of numpy 2.x above its x86-64-v2 baseline; naming one the CPU
    # lacks is harmless.
    "NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4 AVX512_ICL AVX512_SPR",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
}
"""What the deterministic mode sets (overriding any value already in the environment)."""

_LOADED_TOO_EARLY = ("numpy", "torch")

startup_error: str | None = None
"""Why ``import aril`` could not read :data:`DETERMINISTIC_ENV` (a bad value), if it could
not; the command line reports it and exits with status 2."""


def requested(environ: os._Environ[str] | dict[str, str] | None = None) -> bool:
    """Whether ``ARIL_DETERMINISTIC`` asks for the mode.

    Raises:
        ValueError: the variable holds something other than ``0``, ``1`` or nothing.
    """
    value = (os.environ if environ is None else environ).get(DETERMINISTIC_ENV, "").strip()
    if value not in ("", "0", "1"):
        raise ValueError(f"{DETERMINISTIC_ENV} must be 0 or 1, got {value!r}")
    return value == "1"


def running_the_cli() -> bool:
    """Whether this process is the ``aril`` command (the console script or ``python -m
    aril``), which reports a bad :data:`DETERMINISTIC_ENV` in one line instead of raising at
    import."""
    argv0 = sys.argv[0] if sys.argv else ""
    # runpy leaves argv[0] as "-m" while it imports the package of ``python -m aril``.
    return argv0 == "-m" or os.path.basename(argv0) == "aril"


_GL_VALUES = ("enable", "enabled", "on", "true", "1", "glfw", "glx", "egl", "osmesa")
_GL_OFF = ("disable", "disabled", "off", "false", "0")


def default_gl() -> None:
    """For the ``aril`` command, before mujoco loads: ``MUJOCO_GL=egl`` when it is unset.

    mujoco picks its OpenGL platform once, when it is imported (with ``aril`` itself), and
    without ``MUJOCO_GL`` it picks GLFW, which needs a display: ``aril serve`` and ``aril
    render`` render off-screen, on machines that mostly have none. An explicit value wins.
    A value mujoco would refuse (its import raises, with a traceback) is reported in one
    line instead (:data:`startup_error`).
    """
    global startup_error
    value = os.environ.get("MUJOCO_GL", "")
    if not value.strip():
        if platform.system() == "Linux":  # EGL is mujoco's off-screen platform on Linux only
            os.environ["MUJOCO_GL"] = "egl"
        return
    name = value.strip().lower()
    if platform.system() == "Linux" and name not in (*_GL_VALUES, *_GL_OFF):
        startup_error = f"invalid MUJOCO_GL={value!r}: use egl (no display needed), osmesa or glfw"
        os.environ["MUJOCO_GL"] = "disable"  # so that importing mujoco does not raise first


def apply() -> None:
    """Fix the kernels in ``os.environ`` for this process and every process it starts.

    Raises:
        RuntimeError: numpy or torch is already imported, so their kernels are already
            chosen; the mode must be set before they load (``ARIL_DETERMINISTIC=1`` in the
            environment, or ``import aril`` first).
    """
    loaded = [m for m in _LOADED_TOO_EARLY if m in sys.modules]
    # A process this module already set up (a runner worker inherits the environment)
    # imports numpy after its variables were in place: nothing was chosen too early.
    already = all(os.environ.get(k) == v for k, v in FIXED_KERNELS.items())
    if loaded and not already:
        raise RuntimeError(
            f"{DETERMINISTIC_ENV}=1 must be set before {' and '.join(loaded)} is imported: "
            "set it in the environment, or import aril first"
        )
    os.environ.update(FIXED_KERNELS)
    os.environ[DETERMINISTIC_ENV] = "1"


def active() -> bool:
    """Whether this process runs under the deterministic mode."""
    return os.environ.get(DETERMINISTIC_ENV) == "1" and all(
        os.environ.get(k) == v for k, v in FIXED_KERNELS.items()
    )


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what :mod:`platform` knows."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def machine_info() -> dict[str, object]:
    """What a record states about the machine that made it: CPU and kernel mode."""
    return {"cpu": cpu_model(), "deterministic": active()}
