"""The deterministic kernel mode (:mod:`aril.kernels`): what it sets, when it refuses, and
what a record says about the machine that made it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import kernel_mode
import runner_jobs
from aril import kernels
from aril.experiments.grids import jobs_for
from aril.experiments.presets import SMOKE
from aril.runner.records import load_records
from aril.runner.run import run_jobs
from kernel_mode import run_deterministic
from test_fit import PINNED_WEIGHTS_SHA256

ARIL = Path(sys.executable).parent / "aril"


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in kernels.FIXED_KERNELS}
    env.pop(kernels.DETERMINISTIC_ENV, None)
    return {**env, **extra}


def test_the_mode_fixes_every_kernel_and_its_pins_hold():
    """One fresh process under ``ARIL_DETERMINISTIC=1`` (its start-up is paid once) checks:

    - every kernel choice is fixed before numpy and torch load;
    - bit-exact: the tiny pinned fit of ``tests/test_fit.py`` hashes to
      ``PINNED_WEIGHTS_SHA256`` (a property of the mode, not of the CPU: issue 22's AMD
      machine gave the same hash);
    - bit-exact: the smoke Table 1 PL and 5-step AL jobs of ``pick_and_place`` give the whole
      metrics and per-instance outcomes ``scripts/pin_deterministic.py`` recorded (training,
      the numpy inference fast path, the gate and the loop). The quick-preset jobs are pinned
      the same way in the slow tests of ``tests/test_experiments.py``.
    """
    methods = ("pl", "al_rollout5")
    jobs = [
        next(
            j
            for j in jobs_for("table1", SMOKE, ("pick_and_place",))
            if j.seed == 0 and j.method == m
        )
        for m in methods
    ]
    spec = json.dumps([[j.experiment, j.task, j.method, j.seed, j.params] for j in jobs])
    out = run_deterministic(
        "import json, os, numpy, torch\n"
        "from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__\n"
        "import test_fit\n"
        "from aril.experiments.grids import run_job\n"
        "from aril.runner.job import Job\n"
        "probe = {'env': {k: os.environ.get(k) for k in aril.kernels.FIXED_KERNELS},"
        " 'numpy_dispatch': [f for f in __cpu_dispatch__ if __cpu_features__[f]],"
        " 'aten': torch.backends.cpu.get_cpu_capability(),"
        " 'threads': torch.get_num_threads(),"
        " 'machine': aril.kernels.machine_info(),"
        " 'weights_sha256': test_fit.weights_sha256()}\n"
        f"probe['records'] = [run_job(Job(*j)) for j in json.loads({spec!r})]\n"
        "print(json.dumps(probe))\n"
    )
    got = json.loads(out)
    assert got["env"] == kernels.FIXED_KERNELS
    assert got["numpy_dispatch"] == []  # numpy's baseline kernels only
    assert got["aten"] == "DEFAULT"  # ATen without AVX2 / AVX-512
    assert got["threads"] == 1
    assert got["machine"] == {"cpu": kernels.cpu_model(), "deterministic": True}
    assert got["weights_sha256"] == PINNED_WEIGHTS_SHA256, (
        "trained weights changed under ARIL_DETERMINISTIC=1; see test_fit.PINNED_WEIGHTS_SHA256"
    )
    pins = kernel_mode.pins()
    for m, job, rec in zip(methods, jobs, got["records"], strict=True):
        pinned = pins[f"smoke_{m}"]
        assert job.params == pinned["params"], m
        kernel_mode.assert_matches_pin(rec["metrics"], pinned, m)


def test_the_mode_refuses_once_numpy_is_loaded():
    out = subprocess.run(
        [sys.executable, "-c", "import numpy\nimport aril"],
        env=_env(ARIL_DETERMINISTIC="1"),
        capture_output=True,
        text=True,
    )
    assert out.returncode != 0
    assert "ARIL_DETERMINISTIC=1 must be set before numpy is imported" in out.stderr


def test_this_process_is_not_in_the_mode_and_cannot_switch_to_it():
    assert not kernels.active()
    with pytest.raises(RuntimeError, match="before numpy and torch is imported"):
        kernels.apply()
    assert os.environ.get("MKL_CBWR") != "COMPATIBLE"  # nothing was half-set


def test_a_bad_value_is_one_line_on_the_command_line():
    out = subprocess.run(
        [str(ARIL), "--version"], env=_env(ARIL_DETERMINISTIC="yes"), capture_output=True, text=True
    )
    assert out.returncode == 2
    assert out.stderr.strip() == "aril: error: ARIL_DETERMINISTIC must be 0 or 1, got 'yes'"
    for value in ("yes", "2", "true"):
        with pytest.raises(ValueError, match=repr(value)):
            kernels.requested({kernels.DETERMINISTIC_ENV: value})
    assert not kernels.requested({}) and not kernels.requested({kernels.DETERMINISTIC_ENV: "0"})
    assert kernels.requested({kernels.DETERMINISTIC_ENV: "1"})


def test_the_flag_restarts_the_command_in_the_mode():
    for argv, mode in (
        (["--deterministic", "--version"], "deterministic"),
        (["--version"], "default"),
    ):
        out = subprocess.run([str(ARIL), *argv], env=_env(), capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        assert out.stdout.strip().endswith(f"({mode} kernels)")
    from aril.cli import main

    assert main(["--deterministic", "--version"]) == 2  # in-process: too late, one line


def test_a_record_states_its_cpu_and_kernel_mode(tmp_path):
    run_jobs(
        runner_jobs.sleepy_jobs(1, 0.0), runner_jobs.sleepy, tmp_path, workers=1, progress=False
    )
    (rec,) = load_records(tmp_path)
    assert rec["machine"] == {"cpu": kernels.cpu_model(), "deterministic": False}
    assert rec["machine"]["cpu"]  # a model name, not empty
