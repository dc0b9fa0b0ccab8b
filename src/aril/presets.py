"""Experiment presets: ``paper`` (the paper's sizes and seed counts) and ``quick``.

Every number of the ``paper`` preset that comes from the paper (Tables 1 and 3, Figure 2,
section 4.2) or from the authors' public code says so beside it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

METHODS_TABLE1 = ("pl", "al_dae", "al_rollout5")
"""Table 1's methods: passive learning, autonomous AL with no rollouts, AL with 5 steps."""

FP_ESTIMATORS = ("dae_T0", "dae_T1", "dae_T2", "dae_T5", "dae_T10", "mc_dropout", "ensemble")
"""Failure-prediction methods: the DAE over an imagined rollout of T steps (T=0 is the
current state alone), and the two baselines."""


@dataclass(frozen=True)
class ALSetting:
    """The sizes of one active-learning comparison (one row of the paper's Table 3)."""

    n_demos: int
    """N, the total demonstration budget of every method."""
    gamma: float
    """Fraction of the budget gathered actively."""
    mu: int
    """Demonstrations between retrains."""
    k: float
    """Threshold multiple of the train-set mean uncertainty."""
    horizon: int
    """Imagined-rollout steps T of the estimator (0: the current state, ``dae``)."""

    def __post_init__(self) -> None:
        if self.n_demos < 1:
            raise ValueError(f"n_demos must be >= 1, got {self.n_demos}")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {self.gamma}")
        if self.mu < 1:
            raise ValueError(f"mu must be >= 1, got {self.mu}")
        if not self.k > 0:
            raise ValueError(f"threshold multiple k must be > 0, got {self.k}")
        if self.horizon < 0:
            raise ValueError(f"horizon must be >= 0, got {self.horizon}")


@dataclass(frozen=True)
class Preset:
    """Sizes and seed counts of every experiment."""

    name: str
    """Preset name."""
    test_instances: dict[str, int]
    """M, held-out test instances per task."""
    table1_seeds: dict[str, int]
    """Seeds of Table 1 per task."""
    table1: dict[str, dict[str, ALSetting]]
    """Per task, the AL settings of ``al_dae`` and ``al_rollout5``; PL uses the same N."""
    gamma_seeds: int
    """Seeds of the gamma sweep (Figure 2, left), on ``pick_and_place``."""
    gammas: tuple[float, ...]
    """The gamma values of the sweep."""
    gamma_settings: tuple[ALSetting, ...]
    """N, mu, k and horizon of each sweep (gamma is replaced by each swept value): one
    curve per setting."""
    fp_seeds: dict[str, int]
    """Seeds of the failure-prediction experiment per task."""
    fp_demos: dict[str, int]
    """Demonstrations the failure-prediction networks are trained on, per task."""
    fp_multiple: dict[str, float]
    """Failure-prediction threshold multiple of the train-set mean, per task."""
    fp_alpha: float
    """False-alarm rate of the ``quantile`` threshold on held-out expert states."""
    fp_calibration_demos: int
    """Extra expert demonstrations whose states calibrate the ``quantile`` threshold (not
    part of the training budget)."""
    fp_horizons: tuple[int, ...]
    """Rollout horizons T of the DAE estimator."""
    manual_seeds: int
    """Seeds of manual AL against PL, on ``pick_and_place``."""
    manual_setting: ALSetting
    """Sizes of manual AL scoring a proposal's initial state (method ``manual_al``)."""
    manual_rollout_setting: ALSetting | None = None
    """Sizes of manual AL scoring a proposal's imagined rollout (method
    ``manual_al_rollout{T}``); ``None``: not run."""
    tasks: tuple[str, ...] = ("pick_and_place", "stack2")
    """Tasks Table 1 and failure prediction run on."""
    train_overrides: dict[str, Any] = field(default_factory=dict)
    """Changes to :class:`aril.config.TrainConfig` defaults (the ``paper`` preset has none)."""

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (for records)."""
        return dataclasses.asdict(self)


PAPER = Preset(
    name="paper",
    # The authors' code tested on 300 saved states (1 cube) and 40 (2 cubes); 100 on 2 cubes
    # narrows the confidence interval at a cost we can afford.
    test_instances={"pick_and_place": 300, "stack2": 100},
    table1_seeds={"pick_and_place": 25, "stack2": 12},  # Table 1: 22+3 and 10+2 seeds
    table1={
        # Table 3.
        "pick_and_place": {
            "al_dae": ALSetting(n_demos=60, gamma=0.5, mu=5, k=1.5, horizon=0),
            "al_rollout5": ALSetting(n_demos=60, gamma=0.5, mu=5, k=6.0, horizon=5),
        },
        "stack2": {
            "al_dae": ALSetting(n_demos=300, gamma=0.5, mu=25, k=1.1, horizon=0),
            "al_rollout5": ALSetting(n_demos=200, gamma=0.5, mu=5, k=1.1, horizon=5),
        },
    },
    gamma_seeds=13,  # Figure 2 (left): "average ... over 13 different experiments"
    gammas=(0.0, 0.25, 0.5, 0.75, 1.0),
    # The paper does not say which estimator its Figure 2 (left) used: sweep both of
    # Table 3's 1-cube settings.
    gamma_settings=(
        ALSetting(n_demos=60, gamma=0.5, mu=5, k=1.5, horizon=0),
        ALSetting(n_demos=60, gamma=0.5, mu=5, k=6.0, horizon=5),
    ),
    fp_seeds={"pick_and_place": 10, "stack2": 10},
    fp_demos={"pick_and_place": 60, "stack2": 300},
    fp_multiple={"pick_and_place": 8.0, "stack2": 2.2},  # the authors' code
    fp_alpha=0.05,
    fp_calibration_demos=20,
    fp_horizons=(0, 1, 2, 5, 10),  # Figure 2 (right)
    manual_seeds=50,  # section 4.1: "33 times out of 50"
    manual_setting=ALSetting(n_demos=60, gamma=0.5, mu=5, k=1.5, horizon=0),
    # The paper's manual AL scores the initial state; the issue allows its rollout too. This
    # is Table 3's 1-cube 5-step setting, as for autonomous AL.
    manual_rollout_setting=ALSetting(n_demos=60, gamma=0.5, mu=5, k=6.0, horizon=5),
)

QUICK = Preset(
    # A reproduction in about ten minutes on two cores: the paper's sizes where they are
    # cheap (1-cube Table 1 at N = 60, the paper's training budgets), fewer seeds and test
    # instances everywhere, and smaller budgets on 2 cubes.
    name="quick",
    test_instances={"pick_and_place": 100, "stack2": 20},
    # 7 seeds, so that a clear 1-cube result can reach p < 0.05 (7-0: p = 0.016); with 4,
    # even 4-0 is p = 0.125.
    table1_seeds={"pick_and_place": 7, "stack2": 1},
    table1={
        "pick_and_place": PAPER.table1["pick_and_place"],
        "stack2": {
            "al_dae": ALSetting(n_demos=60, gamma=0.5, mu=15, k=1.1, horizon=0),
            "al_rollout5": ALSetting(n_demos=40, gamma=0.5, mu=10, k=1.1, horizon=5),
        },
    },
    gamma_seeds=2,
    gammas=(0.0, 0.5, 1.0),
    gamma_settings=(
        ALSetting(n_demos=30, gamma=0.5, mu=5, k=1.5, horizon=0),
        ALSetting(n_demos=30, gamma=0.5, mu=5, k=6.0, horizon=5),
    ),
    fp_seeds={"pick_and_place": 3, "stack2": 1},
    fp_demos={"pick_and_place": 60, "stack2": 60},
    fp_multiple=PAPER.fp_multiple,
    fp_alpha=0.05,
    fp_calibration_demos=10,
    fp_horizons=PAPER.fp_horizons,
    manual_seeds=6,
    manual_setting=ALSetting(n_demos=30, gamma=0.5, mu=5, k=1.5, horizon=0),
    manual_rollout_setting=ALSetting(n_demos=30, gamma=0.5, mu=5, k=6.0, horizon=5),
)

SMOKE = dataclasses.replace(
    QUICK,
    name="smoke",
    test_instances={"pick_and_place": 4, "stack2": 2},
    table1_seeds={"pick_and_place": 1, "stack2": 1},
    table1={
        "pick_and_place": {
            "al_dae": ALSetting(n_demos=4, gamma=0.5, mu=1, k=1.5, horizon=0),
            "al_rollout5": ALSetting(n_demos=4, gamma=0.5, mu=2, k=6.0, horizon=5),
        },
        "stack2": {
            "al_dae": ALSetting(n_demos=3, gamma=0.5, mu=1, k=1.1, horizon=0),
            "al_rollout5": ALSetting(n_demos=2, gamma=0.5, mu=1, k=1.1, horizon=5),
        },
    },
    gamma_seeds=1,
    gammas=(0.0, 1.0),
    gamma_settings=(
        ALSetting(n_demos=4, gamma=0.5, mu=2, k=1.5, horizon=0),
        ALSetting(n_demos=4, gamma=0.5, mu=2, k=6.0, horizon=5),
    ),
    fp_seeds={"pick_and_place": 1, "stack2": 1},
    fp_demos={"pick_and_place": 4, "stack2": 2},
    fp_calibration_demos=2,
    fp_horizons=(0, 2),
    manual_seeds=1,
    manual_setting=ALSetting(n_demos=4, gamma=0.5, mu=2, k=1.5, horizon=0),
    manual_rollout_setting=ALSetting(n_demos=4, gamma=0.5, mu=2, k=6.0, horizon=2),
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
