"""``aril curves``: how many demonstrations does a gate save? Learning curves on the gate
benchmark's tasks, and the labelled steps each method needs to reach PL's success at 2N.

**Which tasks.** The benchmark's (:func:`aril.experiments.inclusion.inclusion`, fixed
before any run): by default every registered task it includes.

**What runs.** On each task, at the budgets N/2 (rounded up), N and 2N (and on a task of
:data:`EXTRA_BUDGETS` a budget below N/2 too), on the same seeds:
PL, and AL (Table 1's ``al_rollout5`` setting with N replaced: gamma, mu, the attempt cap)
with each gate of :data:`GATES`: the default gate, the two best other candidates of the
default-gate choice, and the controls matched per step to a gate (:data:`CONTROLS`,
``hazard`` in :mod:`aril.experiments.gates`): ``hazard`` to the default, ``hazard_dae`` to
``thrifty_dae``. Each asks whether its gate's choice of *when* to take over matters beyond
how often and how late it does. On the costly tasks of :data:`TASK_METHODS` only PL, the
default and its control run. A method's record at budget
n is filed as ``<method>-n<n>``; its params state the budget (``n_demos``).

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

OTHER_GATES = ("thrifty_ponr", "thrifty_dae")
"""The two best candidates of the clean default-gate choice other than the default, by its
score (mean paired validation gain over PL on the choice tasks, seeds 100-103):
``thrifty_ponr`` +0.093, ``thrifty_dae`` +0.087, against the default ``thrifty_rnd``'s +0.096
(``docs/results/gate_choice_clean/gate_choice.md``)."""

CONTROL_SOURCE = DEFAULT_METHOD
"""The gate the ``hazard`` control is matched to: the default, the gate the benchmark's goal
is about. (The first benchmark matched it to the paper's 5-step gate, ``dae_rollout``; that
gate needs a tuned constant and is not a candidate, so the curves leave it out.)"""

CONTROLS: dict[str, str] = {"hazard": CONTROL_SOURCE, "hazard_dae": "thrifty_dae"}
"""Each hazard-matched control and the gate it is matched to: it reads that gate's record of
the same seed and budget, and takes over with its per-step empirical hazard. ``hazard`` is
the control of the benchmark's goal. ``hazard_dae`` was added after the first 466 jobs had
run, because ``thrifty_dae`` saved the most labelled steps on two of its three tasks and had
no control of its own to tell its timing from its rate (it does not join
:data:`COSTLY_METHODS`, where ``thrifty_dae`` does not run). ``thrifty_ponr`` gets none: on
the tasks it ran it was ``thrifty_dae`` on 69 of 72 jobs."""

GATES = (DEFAULT_METHOD, *OTHER_GATES, *CONTROLS)
"""The AL methods of every budget: the default, the two best others, and the controls
(:data:`CONTROLS`; each comes after the gate it is matched to)."""

METHODS = ("pl", *GATES)
"""Every method, in report order."""

COSTLY_METHODS = ("pl", DEFAULT_METHOD, "hazard")
"""The methods of a costly task (:data:`TASK_METHODS`): what the benchmark's goal needs."""

TASK_METHODS: dict[str, tuple[str, ...]] = {"rs_stack": COSTLY_METHODS, "rs_can": COSTLY_METHODS}
"""The paper preset's tasks that run :data:`COSTLY_METHODS` only, set from job cost before
the benchmark's first job (never from results). The paper Table 1 jobs on Stack at N = 80
(``docs/results/robosuite/paper/``, 100 test instances, two workers) cost, on average, PL
148 s and ``thrifty_dae`` 386 s, of which the loop is 57 s and 283 s and the evaluation
about 1 s an instance. At 8 seeds, 50 test instances and the budgets 40, 80 and 160 that is
about 0.1 h of PL and 1.1 h of AL a seed, about 11 h for Stack alone with all five methods,
and Can's Table 1 sizes were cut for the same cost. With these three methods Stack and Can
take about 6 h each, and the other tasks (at most 0.6 h a seed with all five) about 4 h:
the benchmark's budget is about 15 h of job time."""

SIZES: dict[str, dict[str, tuple[int, int]]] = {"paper": {}, "quick": {}, "smoke": {}}
"""Per preset, the seeds and test instances of the tasks that differ from
:data:`DEFAULT_SIZES` (none today)."""

DEFAULT_SIZES = {"paper": (8, 50), "quick": (1, 20), "smoke": (1, 2)}
"""Per preset, the seeds and test instances of a task (``--seeds`` overrides the seeds).

The paper preset's 8 seeds are the fewest at which a gate can beat PL or the control after
Holm's correction (:func:`aril.report.curves.paired_rows`): the sign test's smallest
two-sided p is 2 / 2^8 = 0.0078, and Holm over a task's gates at one budget multiplies it by
at most 4 against PL (0.031) and 3 against the control (0.023); seven seeds give 0.0156
and, after Holm over four, 0.0625. 50 test instances are paired across methods. The cost
is in :data:`TASK_METHODS`; ``aril curves --dry-run`` estimates what is left from the jobs
that have run."""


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


EXTRA_BUDGETS: dict[str, tuple[int, ...]] = {"rs_can": (20,)}
"""Per task, budgets of the paper preset below N/2, added after the 576-job run of the three
budgets, from what that run showed: on ``rs_can`` the default and its control were already
past PL's 2N success (0.373) at N/2 (0.432 and 0.463), so their steps to it read N/2's, an
upper bound (ratio 0.24), and could not rank them. N/4 = 20 puts a point below. It is a
point of measurement, not a choice: the comparisons at N, the goal's verdict and the 576
jobs' keys are unchanged."""


def budgets(n: int) -> tuple[int, int, int]:
    """N/2 (rounded up), N and 2N."""
    return (math.ceil(n / 2), n, 2 * n)


def task_budgets(preset: Preset, task: str, n: int) -> tuple[int, ...]:
    """The budgets ``task`` runs at ``preset``: :func:`budgets` of its N, after any of
    :data:`EXTRA_BUDGETS` (the paper preset only)."""
    extra = EXTRA_BUDGETS.get(task, ()) if preset.name == "paper" else ()
    return (*sorted(extra), *budgets(n))


def sizes(preset: Preset, task: str) -> tuple[int, int]:
    """``task``'s seeds and test instances at ``preset`` (``preset.seeds`` overrides)."""
    seeds, m = SIZES.get(preset.name, {}).get(task, DEFAULT_SIZES.get(preset.name, (1, 20)))
    return (preset.seeds if preset.seeds is not None else seeds), m


def method_name(method: str, n: int) -> str:
    """The record name of ``method`` at budget ``n``."""
    return f"{method}-n{n}"


def methods(preset: Preset, task: str) -> tuple[str, ...]:
    """The methods ``task`` runs at ``preset``, in :data:`METHODS` order."""
    if preset.name == "quick":
        return QUICK_METHODS
    return TASK_METHODS.get(task, METHODS) if preset.name == "paper" else METHODS


def grid(preset: Preset, task: str, base: dict[str, Any]) -> list[Job]:
    """The jobs of ``task``: each of its methods at every budget, on each seed."""
    sz = preset.sizes(task)
    rollout = sz.table1["al_rollout5"]
    seeds, m = sizes(preset, task)
    jobs: list[Job] = []
    for seed in range(seeds):
        for n in task_budgets(preset, task, rollout.n_demos):
            at_n = dataclasses.replace(rollout, n_demos=n)
            sources: dict[str, Job] = {}
            for method in methods(preset, task):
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
                if method in CONTROLS:
                    # The source comes before its control in GATES.
                    source = sources[CONTROLS[method]]
                    params["matched_to"] = CONTROLS[method]
                    params["match"] = "hazard"
                    needs = (source.key,)
                job = Job(EXPERIMENT, task, method_name(method, n), seed, params, needs)
                sources[method] = job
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
    return run_method(job, "hazard" if method in CONTROLS else method)


__all__ = [
    "CONTROLS",
    "CONTROL_SOURCE",
    "COSTLY_METHODS",
    "DEFAULT_SIZES",
    "EXPERIMENT",
    "EXTRA_BUDGETS",
    "GATES",
    "METHODS",
    "OTHER_GATES",
    "QUICK_METHODS",
    "QUICK_TASKS",
    "SIZES",
    "TASK_METHODS",
    "budgets",
    "default_tasks",
    "grid",
    "method_name",
    "methods",
    "run",
    "sizes",
    "task_budgets",
]
