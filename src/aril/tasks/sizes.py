"""Standard experiment sizes for a task, given its PL budget N: what a new task states.

:func:`standard_presets` gives the ``paper``, ``quick`` and ``smoke`` sizes the Meta-World
tasks use (:mod:`aril.tasks.metaworld.tasks`): the paper's 1-cube gates with their constants
unchanged (k = 1.5 without rollouts, 6 with 5-step rollouts), gamma = 0.5 and mu = 5 (Table
3's 1-cube settings); paper 12 seeds x 200 test instances, quick 2 x 50, smoke a few
seconds. Choose N on the validation stream (``scripts/task_sizes.py``), never on test.
"""

from __future__ import annotations

from aril.settings import al_setting
from aril.tasks.registry import TaskSizes


def standard_presets(n_demos: int) -> dict[str, TaskSizes]:
    """A task's sizes in each preset, given its PL budget ``n_demos`` (see the module).

    Raises:
        ValueError: ``n_demos`` is not a positive integer.
    """
    n = n_demos
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"n_demos must be a positive integer, got {n!r}")
    al_dae = al_setting(n, 0.5, 5, k=1.5, horizon=0)
    al_rollout5 = al_setting(n, 0.5, 5, k=6.0, horizon=5)
    return {
        "paper": TaskSizes(
            test_instances=200,
            table1_seeds=12,
            table1={"al_dae": al_dae, "al_rollout5": al_rollout5},
            fp_seeds=5,
            fp_demos=4 * n,
            fp_multiple=8.0,  # the authors' 1-cube failure-prediction multiple
            gamma_seeds=5,
            manual_seeds=12,
        ),
        "quick": TaskSizes(
            test_instances=50,
            table1_seeds=2,
            table1={"al_dae": al_dae, "al_rollout5": al_rollout5},
            fp_seeds=1,
            fp_demos=2 * n,
            fp_multiple=8.0,
            gamma_seeds=1,
            manual_seeds=1,
        ),
        "smoke": TaskSizes(
            test_instances=2,
            table1_seeds=1,
            table1={
                "al_dae": al_setting(3, 0.5, 1, k=1.5, horizon=0),
                "al_rollout5": al_setting(2, 0.5, 1, k=6.0, horizon=5),
            },
            fp_seeds=1,
            fp_demos=2,
            fp_multiple=8.0,
        ),
    }


__all__ = ["standard_presets"]
