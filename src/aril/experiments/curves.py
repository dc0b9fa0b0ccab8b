"""``aril curves``: how many demonstrations does a gate save? Learning curves on the gate
benchmark's tasks, and the labelled steps each method needs to reach PL's success at 2N.

**Which tasks.** The benchmark's (:func:`aril.experiments.inclusion.inclusion`, fixed
before any run): by default every registered task it includes.

**What runs.** On each task, at the budgets N/2 (rounded up), N and 2N, on the same seeds:
PL, and AL (Table 1's ``al_rollout5`` setting with N replaced: gamma, mu, the attempt cap)
with each gate of :data:`GATES`: the default gate, the two best other candidates of the
default-gate choice, the paper's 5-step gate and the control matched to it per step
(``hazard``, :mod:`aril.experiments.gates`). A method's record at budget n is filed as
``<method>-n<n>``; its params state the budget (``n_demos``).

**The measure** (:func:`aril.report.curves.savings`): per method, the labelled steps at
which its mean learning curve reaches PL's mean success at 2N, and their ratio to PL's, with
a seed-bootstrap interval.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from aril.experiments.gates import (
    CANDIDATES,
    DEFAULT_METHOD,
    MATCHED,
    SOURCE,
    candidate_variant,
    run_method,
    setting_params,
)
from aril.experiments.inclusion import inclusion
from aril.experiments.presets import Preset
from aril.loop.algorithms import passive_learning
from aril.runner.job import Job
from aril.runner.results import evaluate_loop, loop_metrics, train_config
from aril.tasks import TASKS

EXPERIMENT = "curves"
"""The experiment's name in job ids and record paths."""

OTHER_GATES = ("mc_dropout", "thrifty_rnd")
"""The two best candidates of the default-gate choice other than the default, by its score
(mean paired validation gain over PL on the choice tasks): ``mc_dropout`` +0.0536,
``thrifty_rnd`` +0.0517, in ``docs/results/gate_choice/gate_choice.md`` (seeds 0-3). The
clean re-choice on seeds 100 and up (:data:`aril.experiments.gate_choice.FIRST_SEED`) sets
them again, with :data:`aril.settings.DEFAULT_GATE`, before the benchmark's first job."""

GATES = (DEFAULT_METHOD, *OTHER_GATES, SOURCE, "hazard")
"""The AL methods of every budget: the default, the two best others, the paper's 5-step
gate and the control matched to it (which reads its record of the same seed and budget)."""

METHODS = ("pl", *GATES)
"""Every method, in report order."""

SIZES: dict[str, dict[str, tuple[int, int]]] = {"paper": {}, "quick": {}, "smoke": {}}
"""Per preset, the seeds and test instances of the tasks that differ from
:data:`DEFAULT_SIZES` (none today)."""

DEFAULT_SIZES = {"paper": (8, 50), "quick": (1, 20), "smoke": (1, 2)}
"""Per preset, the seeds and test instances of a task (``--seeds`` overrides the seeds).

The paper preset's 8 seeds are the fewest at which a gate can beat PL or the control after
Holm's correction (:func:`aril.report.curves.paired_rows`): the sign test's smallest
two-sided p is 2 / 2^8 = 0.0078, and Holm over a task's gates at one budget multiplies it by
at most 5 against PL (0.039) and 4 against the control (0.031); seven seeds give 0.0156
and, after Holm over four, 0.0625. 50 test instances are paired across methods. Not yet
measured: whether the 720 jobs fit the benchmark's 15 h of job time. Stack and Can
dominate (a paper Table 1 job on Stack at N = 80 took 161-347 s at 100 test instances, and
at 2N the loop doubles); ``aril curves --dry-run`` estimates the rest from the jobs that
have run."""


QUICK_TASKS = ("rs_lift",)
"""The quick preset's task (part of ``make reproduce``): the cheapest benchmark task that
ships with aril (N = 20; no plug-in)."""

QUICK_METHODS = ("pl", DEFAULT_METHOD)
"""The quick preset's methods: PL and the default gate. With the 5-step gate and its control
too, the 12 jobs took 10.3 min of job time (one worker, with another run on the cores),
which would take ``make reproduce`` to about its 12-minute limit; these 6 take about a
third of that."""


def default_tasks(preset: Preset | None = None) -> tuple[str, ...]:
    """The tasks the grid runs by default: at the quick preset :data:`QUICK_TASKS`, else
    every registered task that joins the benchmark (plug-ins loaded count)."""
    if preset is not None and preset.name == "quick":
        return QUICK_TASKS
    return tuple(t for t in TASKS if inclusion(t)[0])


def budgets(n: int) -> tuple[int, int, int]:
    """N/2 (rounded up), N and 2N."""
    return (math.ceil(n / 2), n, 2 * n)


def sizes(preset: Preset, task: str) -> tuple[int, int]:
    """``task``'s seeds and test instances at ``preset`` (``preset.seeds`` overrides)."""
    seeds, m = SIZES.get(preset.name, {}).get(task, DEFAULT_SIZES.get(preset.name, (1, 20)))
    return (preset.seeds if preset.seeds is not None else seeds), m


def method_name(method: str, n: int) -> str:
    """The record name of ``method`` at budget ``n``."""
    return f"{method}-n{n}"


def grid(preset: Preset, task: str, base: dict[str, Any]) -> list[Job]:
    """The jobs of ``task``: every method at every budget, on each seed."""
    sz = preset.sizes(task)
    rollout = sz.table1["al_rollout5"]
    seeds, m = sizes(preset, task)
    methods = QUICK_METHODS if preset.name == "quick" else METHODS
    jobs: list[Job] = []
    for seed in range(seeds):
        for n in budgets(rollout.n_demos):
            at_n = dataclasses.replace(rollout, n_demos=n)
            source: Job | None = None
            for method in methods:
                if method == "pl":
                    params: dict[str, Any] = {**base, "n_demos": n, "m_test": m}
                else:
                    s, train = (
                        candidate_variant(method, at_n) if method in CANDIDATES else (at_n, {})
                    )
                    params = {**base, **setting_params(s), "m_test": m}
                    if train:
                        params["train"] = {**base["train"], **train}
                params["method"] = method
                needs: tuple[str, ...] = ()
                if method in MATCHED:
                    assert source is not None  # SOURCE comes before the controls in GATES
                    params["matched_to"] = SOURCE
                    params["match"] = "hazard"
                    needs = (source.key,)
                job = Job(EXPERIMENT, task, method_name(method, n), seed, params, needs)
                if method == SOURCE:
                    source = job
                jobs.append(job)
    return jobs


def run(job: Job) -> dict[str, Any]:
    """Run one curves job (the runner's function for this experiment)."""
    method = job.params.get("method")
    if method not in METHODS:
        raise ValueError(f"unknown curves method {method!r}; valid: {', '.join(METHODS)}")
    if method == "pl":
        p = job.params
        res = passive_learning(
            job.task, p["n_demos"], job.seed, train_config(job), with_dynamics=False
        )
        return evaluate_loop(job, res, loop_metrics(res))
    return run_method(job, method)


__all__ = [
    "DEFAULT_SIZES",
    "EXPERIMENT",
    "GATES",
    "METHODS",
    "OTHER_GATES",
    "QUICK_METHODS",
    "QUICK_TASKS",
    "SIZES",
    "budgets",
    "default_tasks",
    "grid",
    "method_name",
    "run",
    "sizes",
]
