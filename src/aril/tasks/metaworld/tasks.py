"""The six built-in Meta-World tasks and their sizes in each experiment preset.

Sizes. The PL budget N of each task (:data:`N_DEMOS`) was chosen on the ``validation``
instance stream, never on test instances, by ``scripts/metaworld_sizes.py``: PL trained on
N expert demonstrations for N in 1, 2, 3, 5, 10, 20 and 40, two seeds each, scored on 50
validation instances; N is the grid value whose mean success is nearest 0.675, the middle
of the 0.5 to 0.85 band where PL is clearly short of the expert and active learning has
room (the numbers are in ``docs/results/validation/metaworld_sizes.json`` and the README).
Drawer, door and button are learnt from 2 or 3 demonstrations, so their AL runs have one
round of 1 or 2 active demonstrations: little room, stated as it is. Reach is the one task
that PL learns slowly (0.60 at N = 40). The gates
are the paper's 1-cube gates with their constants unchanged (k = 1.5 without rollouts, 6
with 5-step rollouts): that is the question the results answer, whether a tuned constant
transfers to another robot. gamma = 0.5 and mu = 5, as Table 3's 1-cube settings.
"""

from __future__ import annotations

from aril.tasks.metaworld.specs import SPECS
from aril.tasks.metaworld.task import MetaWorldTask, metaworld_task
from aril.tasks.registry import TaskSizes
from aril.tasks.sizes import standard_presets

N_DEMOS: dict[str, int] = {
    # Mean validation success of PL at N = 1, 2, 3, 5, 10, 20, 40 (2 seeds x 50 instances):
    "mw_reach": 40,  # 0.03 0.14 0.19 0.25 0.49 0.57 0.60
    "mw_push": 10,  # 0.04 0.02 0.23 0.38 0.85 0.98 0.98
    "mw_pick_place": 10,  # 0.00 0.01 0.04 0.20 0.61 0.87 0.99
    "mw_drawer_open": 3,  # 0.07 0.24 0.82 0.99 1.00 1.00 1.00
    "mw_door_open": 2,  # 0.28 0.47 0.95 0.99 1.00 1.00 1.00
    "mw_button_press_topdown": 3,  # 0.12 0.52 0.68 0.91 1.00 1.00 1.00
}
"""PL budget N per task, chosen on the validation stream (module docstring)."""


def metaworld_presets(n: int) -> dict[str, TaskSizes]:
    """A Meta-World task's sizes in each preset, given its PL budget ``n``: the standard
    sizes (:func:`aril.tasks.sizes.standard_presets`: the paper's 1-cube gates, constants
    unchanged, gamma = 0.5, mu = 5; paper 12 seeds x 200 test instances, quick 2 x 50, smoke
    a few seconds). A plug-in task uses it too (``examples/window_open_task.py``)."""
    return standard_presets(n)


TASKS: tuple[MetaWorldTask, ...] = tuple(
    metaworld_task(SPECS[name], metaworld_presets(n)) for name, n in N_DEMOS.items()
)
"""The six tasks, in the order of :data:`N_DEMOS`."""
