"""Run test code under the deterministic kernel mode (:mod:`aril.kernels`) in a fresh Python.

The mode must be on before numpy and torch load, which a pytest process has long passed, so
a check that needs bit-identical numbers across CPUs runs its work in a subprocess started
with ``ARIL_DETERMINISTIC=1``. ``tests/`` is on that process's path.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

from aril import kernels
from aril.runner.job import Job

TESTS = Path(__file__).resolve().parent

PINS = TESTS / "data" / "pinned_deterministic.json"
"""The mode's pins, written by ``scripts/pin_deterministic.py``."""


def run_deterministic(code: str, timeout: float = 900) -> str:
    """Run ``code`` (after ``import aril``) under the mode and return its stdout."""
    env = {k: v for k, v in os.environ.items() if k not in kernels.FIXED_KERNELS}
    env[kernels.DETERMINISTIC_ENV] = "1"
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(TESTS), env.get("PYTHONPATH")) if p)
    out = subprocess.run(
        [sys.executable, "-c", "import aril\nassert aril.kernels.active()\n" + code],
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def run_jobs_deterministic(jobs: list[Job]) -> list[dict[str, Any]]:
    """``aril.experiments.grids.run_job`` of each job under the mode, in one process (its start-up,
    a few seconds of imports, is paid once): the jobs' records."""
    spec = json.dumps(
        [[j.experiment, j.task, j.method, j.seed, j.params] for j in jobs], sort_keys=True
    )
    code = (
        "import json, sys\n"
        "from aril.experiments.grids import run_job\n"
        "from aril.runner.job import Job\n"
        f"jobs = [Job(*j) for j in json.loads({spec!r})]\n"
        "json.dump([run_job(j) for j in jobs], sys.stdout)\n"
    )
    return json.loads(run_deterministic(code))


def run_job_deterministic(job: Job) -> dict[str, Any]:
    """``aril.experiments.grids.run_job(job)`` under the mode: the job's record."""
    return run_jobs_deterministic([job])[0]


def pins() -> dict[str, Any]:
    """The mode's pins (:data:`PINS`)."""
    return json.loads(PINS.read_text())


NEW_FIELDS = ("attempts",)
"""Record metrics added after the pins were made, by changes that moved no result: the
attempt log of issue 21 (:attr:`aril.loop.algorithms.LoopStats.attempts`)."""


def assert_matches_pin(metrics: dict[str, Any], pinned: dict[str, Any], key: str) -> None:
    """Every pinned field of a record, bit for bit (the outcomes too); a field added since
    (:data:`NEW_FIELDS`) must agree with the pinned counts it restates."""
    assert metrics["test_successes"] == pinned["test_successes"], key
    got = {k: v for k, v in metrics.items() if k != "test_successes"}
    extra = set(got) - set(pinned["metrics"])
    assert extra <= set(NEW_FIELDS), (key, extra)
    assert {k: got[k] for k in pinned["metrics"]} == pinned["metrics"], key
    if "attempts" in got:
        m = pinned["metrics"]
        outcomes = [o for _, o in got["attempts"]]
        assert outcomes.count("solved") == m.get("no_alarm_solved", 0), key
        assert outcomes.count("failed") == m.get("no_alarm_failed", 0), key
        alarms = [t for t, o in got["attempts"] if o == "alarm"]
        # Every recorded takeover that was not a cap fallback is an alarm of the log; the
        # log also has the alarms whose expert demonstration failed.
        own = len(m.get("takeover_steps", [])) - m.get("fallback_demos", 0)
        assert own <= len(alarms) <= own + m.get("failed_expert_demos", 0), key
