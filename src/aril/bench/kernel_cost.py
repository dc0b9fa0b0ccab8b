"""``aril bench --kernels``: what the deterministic kernel mode costs, both modes in one run.

The mode must be chosen before numpy and torch load, so each measurement runs in a fresh
Python process (this module, run as a script), alternately with the default kernels and with
``ARIL_DETERMINISTIC=1``, on the same dataset (collected once, by the parent). Each child
times one :func:`aril.gate.fitting.fit` at the default config on the retrain benchmark's 6000
transitions (``retrain_s``) and a lockstep :func:`aril.loop.evaluate.evaluate_policy` with a
``dae`` monitor (``eval_us_per_step``: wall time per control step). Start-up is not timed.
Trials alternate the order of the two modes, so that a drift of the machine's load falls on
both.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import torch

from aril import kernels
from aril.bench.evaluation import measure_eval
from aril.bench.retrain import measure_retrain, retrain_dataset
from aril.bench.timing import summarize
from aril.data.demos import DemoDataset

MODES = ("default", "deterministic")
"""The two kernel settings compared."""

EVAL_EPISODES = 16
"""Test episodes of each evaluation (8 envs in lockstep, as ``aril bench`` runs them)."""


def _child_env(mode: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in kernels.FIXED_KERNELS}
    env.pop(kernels.DETERMINISTIC_ENV, None)
    # One thread in both modes (the runner's workers run so), so that only kernels differ.
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    if mode == "deterministic":
        env[kernels.DETERMINISTIC_ENV] = "1"
    return env


def measure_kernel_cost(trials: int = 3, say: Any = None) -> dict[str, Any]:
    """Time training and evaluation under both kernel modes, ``trials`` times each.

    Returns:
        Per mode, the median ``retrain_s`` and ``eval_us_per_step`` with their trials; and
        ``ratio``, deterministic over default, of each median.
    """
    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    runs: dict[str, list[dict[str, float]]] = {m: [] for m in MODES}
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "retrain.npz"
        retrain_dataset().save(data)
        for trial in range(trials):
            for mode in MODES if trial % 2 == 0 else MODES[::-1]:
                if say:
                    say(f"kernels: trial {trial + 1}/{trials}, {mode}")
                out = subprocess.run(
                    [sys.executable, "-m", "aril.bench.kernel_cost", str(data)],
                    env=_child_env(mode),
                    capture_output=True,
                    text=True,
                    check=False,
                )
                if out.returncode != 0:
                    raise RuntimeError(f"kernel-cost child ({mode}) failed: {out.stderr[-500:]}")
                child = json.loads(out.stdout)
                if child["deterministic"] != (mode == "deterministic"):
                    raise RuntimeError(f"kernel-cost child ran in the wrong mode: {child}")
                runs[mode].append(child)
    result: dict[str, Any] = {}
    for mode in MODES:
        result[mode] = {
            key: summarize([r[key] for r in runs[mode]])["median"]
            for key in ("retrain_s", "eval_us_per_step")
        }
        result[mode]["trials"] = runs[mode]
    result["ratio"] = {
        key: result["deterministic"][key] / result["default"][key]
        for key in ("retrain_s", "eval_us_per_step")
    }
    return result


def _child(data: str) -> dict[str, float]:
    torch.set_num_threads(1)
    ds = DemoDataset.load(data)
    retrain, bundle, _ = measure_retrain(ds, 1)
    _, ev = measure_eval(bundle, 1.0, 1, EVAL_EPISODES)
    return {
        "retrain_s": retrain["median"],
        "eval_us_per_step": ev["wall_us_per_step"]["median"],
        "deterministic": kernels.active(),
    }


if __name__ == "__main__":
    print(json.dumps(_child(sys.argv[1])))
