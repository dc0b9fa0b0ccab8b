"""The deterministic kernel mode (:mod:`aril.kernels`): what it sets, when it refuses, and
what a record says about the machine that made it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import runner_jobs
from aril import kernels
from aril.runner import load_records, run_jobs
from kernel_mode import run_deterministic

ARIL = Path(sys.executable).parent / "aril"


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in kernels.FIXED_KERNELS}
    env.pop(kernels.DETERMINISTIC_ENV, None)
    return {**env, **extra}


def test_the_mode_fixes_every_kernel_choice_before_numpy_and_torch_load():
    out = run_deterministic(
        "import json, os, numpy, torch\n"
        "from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__\n"
        "print(json.dumps({'env': {k: os.environ.get(k) for k in aril.kernels.FIXED_KERNELS},"
        " 'numpy_dispatch': [f for f in __cpu_dispatch__ if __cpu_features__[f]],"
        " 'aten': torch.backends.cpu.get_cpu_capability(),"
        " 'threads': torch.get_num_threads(),"
        " 'machine': aril.kernels.machine_info()}))\n"
    )
    got = json.loads(out)
    assert got["env"] == kernels.FIXED_KERNELS
    assert got["numpy_dispatch"] == []  # numpy's baseline kernels only
    assert got["aten"] == "DEFAULT"  # ATen without AVX2 / AVX-512
    assert got["threads"] == 1
    assert got["machine"] == {"cpu": kernels.cpu_model(), "deterministic": True}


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


@pytest.mark.parametrize("value", ["yes", "2", "true"])
def test_a_bad_value_is_one_line_on_the_command_line(value):
    out = subprocess.run(
        [str(ARIL), "--version"], env=_env(ARIL_DETERMINISTIC=value), capture_output=True, text=True
    )
    assert out.returncode == 2
    assert out.stderr.strip() == f"aril: error: ARIL_DETERMINISTIC must be 0 or 1, got {value!r}"
    with pytest.raises(ValueError, match=repr(value)):
        kernels.requested({kernels.DETERMINISTIC_ENV: value})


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
