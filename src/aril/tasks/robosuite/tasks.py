"""The three built-in robosuite tasks (``rs_lift``, ``rs_stack``, ``rs_can``) and their sizes
in each experiment preset.

Sizes. **The PL budgets N below are placeholders**, not yet chosen: they are to be chosen on
the ``validation`` instance stream (never on test instances) as the Meta-World ones were
(:mod:`aril.tasks.metaworld.tasks`: PL at N in 1, 2, 3, 5, 10, 20, 40, two seeds each, 50
validation instances, N the grid value whose mean success is nearest 0.675). Until then they
are guesses from the tasks' difficulty relative to the Fetch and Meta-World tasks. The gates
are the paper's 1-cube gates with their constants unchanged (k = 1.5 without rollouts, 6
with 5-step rollouts), gamma = 0.5 and mu = 5, as Table 3's 1-cube settings
(:func:`aril.tasks.sizes.standard_presets`).
"""

from __future__ import annotations

from aril.tasks.registry import TaskSizes
from aril.tasks.robosuite.specs import SPECS
from aril.tasks.robosuite.task import RobosuiteTask, robosuite_task
from aril.tasks.sizes import standard_presets

N_DEMOS: dict[str, int] = {
    "rs_lift": 10,  # PLACEHOLDER: not chosen on validation yet
    "rs_stack": 20,  # PLACEHOLDER: not chosen on validation yet
    "rs_can": 20,  # PLACEHOLDER: not chosen on validation yet
}
"""PL budget N per task: placeholders until chosen on the validation stream."""
N_IS_PLACEHOLDER = True
"""Whether :data:`N_DEMOS` are still placeholders (reports should say so)."""


def robosuite_presets(n: int) -> dict[str, TaskSizes]:
    """A robosuite task's sizes in each preset, given its PL budget ``n``: the standard
    sizes (:func:`aril.tasks.sizes.standard_presets`)."""
    return standard_presets(n)


TASKS: tuple[RobosuiteTask, ...] = tuple(
    robosuite_task(SPECS[name], robosuite_presets(n)) for name, n in N_DEMOS.items()
)
"""The three tasks, in the order of :data:`N_DEMOS`."""
