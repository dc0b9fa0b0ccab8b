"""The three built-in robosuite tasks (``rs_lift``, ``rs_stack``, ``rs_can``) and their sizes
in each experiment preset.

Sizes. The PL budget N of each task (:data:`N_DEMOS`) was chosen on the ``validation``
instance stream, never on test instances, by the Meta-World rule (``scripts/task_sizes.py``:
PL trained on N expert demonstrations, two seeds, scored on 50 validation instances; N the
grid value whose mean success is nearest 0.675; ``docs/results/validation/sizes_rs_*.json``).
The grid was 5, 10, 20, 40 and 80: these tasks need more demonstrations than Meta-World's.
Lift lands in the band at N = 20 (0.71). Stack (0.48) and Can (0.26) are still below it at
80, the grid's largest N: the rule's N for them lies beyond 80 and was not tried (a Can run
at N = 80 costs about 2.5 min of collection, training and validation). All three have N >=
20, the gate benchmark's inclusion rule. The gates are the paper's 1-cube gates with their
constants unchanged (k = 1.5 without rollouts, 6 with 5-step rollouts), gamma = 0.5 and
mu = 5, as Table 3's 1-cube settings (:func:`aril.tasks.sizes.standard_presets`).
"""

from __future__ import annotations

import dataclasses

from aril.tasks.registry import TaskSizes
from aril.tasks.robosuite.specs import SPECS
from aril.tasks.robosuite.task import RobosuiteTask, robosuite_task
from aril.tasks.sizes import standard_presets

N_DEMOS: dict[str, int] = {
    # Mean validation success of PL at N = 5, 10, 20, 40, 80 (2 seeds x 50 instances;
    # scripts/task_sizes.py rs_lift rs_stack rs_can --grid 5 10 20 40 80):
    "rs_lift": 20,  # 0.29 0.56 0.71 0.92 0.98
    "rs_stack": 80,  # 0.03 0.06 0.18 0.40 0.48: still below the band at the grid's end
    "rs_can": 80,  # 0.00 0.01 0.05 0.08 0.26: likewise
}
"""PL budget N per task, chosen on the validation stream (module docstring)."""


PAPER_TABLE1: dict[str, tuple[int, int]] = {
    # Paper-preset Table 1 jobs, measured here (seed 0, one job per core, 200 test
    # instances; `aril table1 --preset paper --task T --seeds 1`): Lift 93-112 s a job, of
    # which 83-92 s is the evaluation; Stack 303 s (244 s evaluation) at N = 80. Lift keeps
    # the standard 12 seeds x 200 test instances (48 jobs with the default gate: ~1.4 h of
    # job time; it took 1 h 48 min). For Stack and Can the standard sizes would be ~4 h of
    # job time each, so they run 6 seeds x 100 (Stack's seed-0 jobs then took 161-347 s:
    # ~1.5 h a task), and a sign test over 6 seeds can still reach p = 0.031.
    "rs_lift": (12, 200),
    "rs_stack": (6, 100),
    "rs_can": (6, 100),
}
"""Per task, the ``paper`` preset's Table 1 seeds and test instances (cost above)."""


def robosuite_presets(n: int, seeds: int = 12, test_instances: int = 200) -> dict[str, TaskSizes]:
    """A robosuite task's sizes in each preset, given its PL budget ``n``: the standard
    sizes (:func:`aril.tasks.sizes.standard_presets`), with the ``paper`` preset's Table 1
    at ``seeds`` x ``test_instances`` (:data:`PAPER_TABLE1`)."""
    out = standard_presets(n)
    out["paper"] = dataclasses.replace(
        out["paper"], table1_seeds=seeds, test_instances=test_instances
    )
    return out


TASKS: tuple[RobosuiteTask, ...] = tuple(
    robosuite_task(SPECS[name], robosuite_presets(n, *PAPER_TABLE1[name]))
    for name, n in N_DEMOS.items()
)
"""The three tasks, in the order of :data:`N_DEMOS`."""
