"""The paper's numbers that the report sets beside ours, and the names of its tasks.

Everything here is transcribed from the paper; nothing is measured. Where the paper gives a
claim rather than a number, the constant says so.
"""

from __future__ import annotations

from aril.tasks import get_task

TASKS = ("pick_and_place", "stack2")
"""The paper's tasks, in its Table 1 order: the report lists them first."""


def task_title(task: str) -> str:
    """The title of ``task`` (:attr:`aril.tasks.Task.title`; the paper's Table 1 row names
    for its tasks), or the task's own name.

    Args:
        task: A task name as the records spell it.

    Returns:
        The title; a task that is not registered in this process (a plug-in whose file was
        not loaded) is titled by its name.
    """
    try:
        return get_task(task).title
    except ValueError:
        return task


TABLE1_METHODS = {"al_dae": "Aut. AL-PL - No rollouts", "al_rollout5": "Aut. AL-PL - 5 steps"}
"""Columns of the paper's Table 1: the AL method each compares against PL."""

PAPER_TABLE1 = {
    "pick_and_place": {"al_dae": (22, 3, 25), "al_rollout5": (21, 4, 25)},
    "stack2": {"al_dae": (10, 2, 12), "al_rollout5": (10, 2, 12)},
}
"""The paper's Table 1: (AL wins, PL wins, seeds); the paper reports no ties."""

PAPER_GAMMA_SEEDS = 13
"""Figure 2 (left) averages over 13 experiments; the paper gives no numeric values."""

PAPER_DAE_F1 = {"pick_and_place": 0.80, "stack2": 0.56}
"""The paper's F1 of the DAE without rollouts (section 4.2), compared with ours."""

PAPER_FP_F1 = {
    # Section 4.2: 1 cube "0.80 F1 ... on par with ... a dropout-based method" (the horizon
    # is not stated); 2 cubes "without using future rollouts, 0.56 ... compared to 0.50".
    "pick_and_place": {
        "dae_T0": f"{PAPER_DAE_F1['pick_and_place']:.2f} (horizon not stated)",
        "mc_dropout": "on par with DAE",
    },
    "stack2": {"dae_T0": f"{PAPER_DAE_F1['stack2']:.2f}", "mc_dropout": "0.50"},
}
"""The paper's failure-prediction F1 as table cells, beside our ``multiple``-rule rows."""

PAPER_MANUAL = (33, 50)
"""Manual AL ahead of PL on 33 of 50 seeds (section 4.1); losses and ties are not given."""
