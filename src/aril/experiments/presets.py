"""Experiment presets: ``paper`` (the paper's sizes and seed counts), ``quick`` and ``smoke``.

A preset holds what is common to every task (the swept gammas, the failure-prediction
horizons and calibration sizes, training-budget changes); each task states its own sizes in
each preset (:attr:`aril.tasks.Task.presets`), so that a plug-in task brings its sizes with
it. Every number that comes from the paper (Tables 1 and 3, Figure 2, section 4.2) or from
the authors' public code says so beside it, in the task modules.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from aril.tasks import TaskSizes, get_task

METHODS_TABLE1 = ("pl", "al_dae", "al_rollout5")
"""Table 1's methods: passive learning, autonomous AL with no rollouts, AL with 5 steps."""

FP_ESTIMATORS = ("dae_T0", "dae_T1", "dae_T2", "dae_T5", "dae_T10", "mc_dropout", "ensemble")
"""Failure-prediction methods: the DAE over an imagined rollout of T steps (T=0 is the
current state alone), and the two baselines."""


@dataclass(frozen=True)
class Preset:
    """What every task shares in one preset; :meth:`sizes` gives a task's own sizes."""

    name: str
    """Preset name; also the key of each task's sizes (:attr:`aril.tasks.Task.presets`)."""
    gammas: tuple[float, ...]
    """The gamma values of the sweep (Figure 2, left)."""
    fp_alpha: float
    """False-alarm rate of the ``quantile`` thresholds on held-out expert demonstrations."""
    fp_calibration_demos: int
    """Extra expert demonstrations that calibrate the ``quantile`` thresholds (not part of
    the training budget)."""
    fp_horizons: tuple[int, ...]
    """Rollout horizons T of the DAE estimator in failure prediction."""
    tasks: tuple[str, ...] = ("pick_and_place", "stack2")
    """Tasks Table 1 and failure prediction run on by default."""
    table1_extra_tasks: tuple[str, ...] = ()
    """Tasks Table 1 runs on by default besides :attr:`tasks` (the quick preset's
    Meta-World task)."""
    gamma_tasks: tuple[str, ...] = ("pick_and_place",)
    """Tasks the gamma sweep runs on by default (the paper's Figure 2 is 1-cube)."""
    manual_tasks: tuple[str, ...] = ("pick_and_place",)
    """Tasks manual AL runs on by default (the paper's section 4.1 is 1-cube)."""
    ablation_tasks: tuple[str, ...] = ("pick_and_place",)
    """Tasks the ablations run on by default (the questions they answer are 1-cube's)."""
    train_overrides: dict[str, Any] = field(default_factory=dict)
    """Changes to :class:`aril.learn.config.TrainConfig` defaults (the ``paper`` preset has
    none)."""
    seeds: int | None = None
    """If set, every experiment of every task runs this many seeds (``--seeds``)."""
    fp_policy_calibration: int = 100
    """Policy rollouts on the policy-calibration stream per seed of the failure-prediction
    protocol (``failure_protocol``): its successes calibrate the ``success_*`` rules. A
    conformal quantile at alpha = 0.05 needs at least 19 successes to be finite."""

    def sizes(self, task: str) -> TaskSizes:
        """``task``'s sizes in this preset, with :attr:`seeds` applied."""
        s = get_task(task).sizes(self.name)
        if self.seeds is None:
            return s
        n = self.seeds
        return dataclasses.replace(s, table1_seeds=n, gamma_seeds=n, fp_seeds=n, manual_seeds=n)

    def with_seeds(self, n: int) -> Preset:
        """The same preset with ``n`` seeds for every experiment."""
        return dataclasses.replace(self, seeds=int(n))


PAPER = Preset(
    name="paper",
    gammas=(0.0, 0.25, 0.5, 0.75, 1.0),
    fp_alpha=0.05,
    fp_calibration_demos=20,
    fp_horizons=(0, 1, 2, 5, 10),  # Figure 2 (right)
    fp_policy_calibration=200,
)

QUICK = Preset(
    # A reproduction in about ten minutes on two cores: the paper's sizes where they are
    # cheap (1-cube Table 1 at N = 60, the paper's training budgets), fewer seeds and test
    # instances everywhere, and smaller budgets on 2 cubes.
    name="quick",
    gammas=(0.0, 0.5, 1.0),
    fp_alpha=0.05,
    fp_calibration_demos=10,
    fp_horizons=PAPER.fp_horizons,
    fp_policy_calibration=100,
    # One robot that is not a Fetch, at its quick sizes (aril.tasks.metaworld.tasks).
    table1_extra_tasks=("mw_pick_place",),
)

SMOKE = Preset(
    name="smoke",
    gammas=(0.0, 1.0),
    fp_alpha=0.05,
    fp_calibration_demos=2,
    fp_horizons=(0, 2),
    fp_policy_calibration=16,
    train_overrides={"policy_steps": 60, "dynamics_steps": 40, "dae_steps": 60},
)
"""A minutes-free end-to-end run of every experiment, for the tests: real physics and real
training, at sizes that prove only that everything connects."""

PRESETS: dict[str, Preset] = {"paper": PAPER, "quick": QUICK, "smoke": SMOKE}


def get_preset(name: str) -> Preset:
    """The preset called ``name``; raises ``ValueError`` naming the valid presets."""
    try:
        return PRESETS[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown preset {name!r}; valid presets: {', '.join(sorted(PRESETS))}"
        ) from None
