"""Which tasks the gate benchmark counts: its inclusion rule, fixed before any of its runs.

A task joins (:func:`inclusion`) when

1. its PL budget N (Table 1's, ``paper`` preset) was chosen on the validation stream by the
   size rule (``scripts/task_sizes.py``, ``scripts/metaworld_sizes.py``) and is at least
   :data:`MIN_N` = 20, so that gamma = 0.5 leaves 10 or more active demonstrations; and
2. it is not a task the default gate was chosen on (:data:`CHOICE_TASKS`): the benchmark is
   the choice's held-out test.

The cross-task summaries count only these tasks and list the others with why they are out.
With the tasks aril ships and its examples: ``mw_reach`` (N = 40), ``rs_lift`` (20),
``rs_stack`` (80), ``rs_can`` (80) and ``gym_reacher`` (20, ``--plugin
examples/reacher_task.py``) are in. The other five Meta-World tasks are out (N = 2-10); the
Fetch tasks are choice tasks (and their N is the paper's, not the rule's); ``gym_pusher``'s N
was set by hand (:data:`HAND_SET_N`).

The module imports no network code, so that a report can apply the rule.
"""

from __future__ import annotations

from aril.tasks import get_task

CHOICE_TASKS = ("pick_and_place", "stack2", "push")
"""The tasks the default gate is chosen on (``push`` is the FetchPush plug-in,
``examples/push_task.py``; :mod:`aril.experiments.gate_choice`). No Meta-World task: they are
the choice's held-out test."""

MIN_N = 20
"""A benchmark task's smallest PL budget N."""

HAND_SET_N = {
    "gym_pusher": "N = 40 was set by hand: PL scored 0.00 at every N of its validation grid "
    "(1-80), so the size rule had nothing to aim at",
}
"""Tasks whose N was not chosen by the size rule, and why (the Fetch tasks' N is the
paper's; they are out as choice tasks)."""


def inclusion(task: str) -> tuple[bool, str]:
    """Whether ``task`` joins the gate benchmark, and why (see the module). A task that is
    not registered here (a plug-in not loaded) is out, and says so."""
    if task in CHOICE_TASKS:
        return False, "a choice task: the default gate was chosen on its validation instances"
    if task in HAND_SET_N:
        return False, HAND_SET_N[task]
    try:
        sizes = get_task(task).sizes("paper")
    except ValueError:
        return False, "not registered here: load its plug-in (--plugin) to judge it"
    n = sizes.table1["al_rollout5"].n_demos
    if n < MIN_N:
        return False, f"N = {n} < {MIN_N}: gamma N leaves {round(0.5 * n)} active demonstrations"
    return True, f"N = {n}, chosen on validation"


__all__ = ["CHOICE_TASKS", "HAND_SET_N", "MIN_N", "inclusion"]
