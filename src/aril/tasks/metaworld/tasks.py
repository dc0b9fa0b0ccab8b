"""The six built-in Meta-World tasks and their sizes in each experiment preset.

Sizes. The PL budget N of each task (:data:`N_DEMOS`) was chosen on the ``validation``
instance stream, never on test instances, by ``scripts/metaworld_sizes.py``: PL trained on
N expert demonstrations for N in 5, 10, 20 and 40, two seeds each, scored on 50 validation
instances; N is the grid value whose mean success is nearest 0.675, the middle of the 0.5 to
0.85 band where PL is clearly short of the expert and active learning has room (the
numbers are in ``docs/results/validation/metaworld_sizes.json`` and the README). The gates
are the paper's 1-cube gates with their constants unchanged (k = 1.5 without rollouts, 6
with 5-step rollouts): that is the question the results answer, whether a tuned constant
transfers to another robot. gamma = 0.5 and mu = 5, as Table 3's 1-cube settings.
"""

from __future__ import annotations

from aril.settings import al_setting
from aril.tasks.metaworld.specs import SPECS
from aril.tasks.metaworld.task import MetaWorldTask, metaworld_task
from aril.tasks.registry import TaskSizes

N_DEMOS: dict[str, int] = {
    "mw_reach": 10,
    "mw_push": 20,
    "mw_pick_place": 20,
    "mw_drawer_open": 5,
    "mw_door_open": 10,
    "mw_button_press_topdown": 10,
}
"""PL budget N per task, chosen on the validation stream (module docstring)."""


def _presets(n: int) -> dict[str, TaskSizes]:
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
            table1_seeds=3,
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


TASKS: tuple[MetaWorldTask, ...] = tuple(
    metaworld_task(SPECS[name], _presets(n)) for name, n in N_DEMOS.items()
)
"""The six tasks, in the order of :data:`N_DEMOS`."""
