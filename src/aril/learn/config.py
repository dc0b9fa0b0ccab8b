"""Training configuration: one frozen dataclass, JSON round-trippable.

:meth:`TrainConfig.for_task` gives the paper's Table 2 network sizes for a task. The training
budgets below are in gradient *steps*, not epochs, so that one retrain costs the same time
whatever the dataset size (Algorithm 1 retrains many times on a growing dataset), and they are
sized so that a full retrain of policy + DAE + dynamics on 6000 transitions takes under 3 s
on one CPU core (``aril.learn.train.fit``; ``aril bench`` measures it as ``retrain_s``).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, fields
from typing import Any

ACTIVATIONS = ("relu", "tanh", "elu")
"""Hidden-layer activations a config may name (:data:`aril.learn.nets.ACTIVATIONS` builds them)."""

STATE_NORMS = ("feature", "scalar")
"""Ways of fitting the state normaliser (:attr:`TrainConfig.state_norm`)."""


@dataclass(frozen=True)
class TrainConfig:
    """Everything that decides the trained networks, apart from the data.

    Build one with :meth:`for_task`; change fields with :meth:`replace` (validated).
    """

    seed: int = 0
    """Training seed. Each network derives its own stream from it, so that training an
    optional baseline never changes the weights of the policy, dynamics or DAE."""

    policy_hidden: tuple[int, ...] = (128, 128)
    """Policy hidden layers (paper, Table 2: 2 x 128)."""
    policy_lr: float = 1e-3
    """Adam learning rate of the policy (and of the baseline policies)."""
    policy_steps: int = 1000
    """Gradient steps of policy training (and of each baseline policy)."""
    policy_batch: int = 256
    """Minibatch size of policy training (the whole set if it is smaller)."""
    policy_input_noise: float = 0.0
    """Std of Gaussian noise added to the normalised policy input in training (not at run
    time): a smoothness regulariser that keeps the cloned policy sensible a little off the
    expert's states. 0 (plain behavioural cloning) on ``pick_and_place``, where 0.3 cost
    success on the validation stream (N=60, 5 seeds x 100 validation instances: 0.784 vs
    0.834, 0 better on 4 seeds, tied on 1; ``aril validate-choices --check
    pick_input_noise``); 0.3 on ``stack2`` (see :mod:`aril.tasks.fetch.stack2`)."""
    policy_lr_decay: bool = True
    """Anneal the policy learning rate to 0 over its budget (cosine). On the validation
    stream it is no better and no worse than a constant rate: pick-and-place success over 5
    seeds x 100 validation instances, cosine vs constant, 0.630 vs 0.626 at N=30 and 0.834 vs
    0.846 at N=60 (paired 95% interval of the difference -0.07 to +0.10), so the default
    stays (``aril validate-choices --check policy_lr_decay``, record in
    ``docs/results/validation/``). An earlier note chose it on 100 test instances; that
    measurement is no longer the reason."""

    dynamics_hidden: tuple[int, ...] = (128, 128, 128, 128)
    """Dynamics hidden layers (paper, Table 2: 4 x 128)."""
    dynamics_lr: float = 3e-4
    """Adam learning rate of the dynamics network (3e-4 as in the authors' code)."""
    dynamics_steps: int = 800
    """Gradient steps of dynamics training."""
    dynamics_batch: int = 256
    """Minibatch size of dynamics training."""
    dynamics_lr_decay: bool = False
    """Anneal the dynamics learning rate (cosine). Off: at 3e-4 the model is still far from
    converged after its budget, and a constant rate gives a lower error on held-out expert
    demonstrations of the validation stream (60 pick-and-place demonstrations, 5 seeds:
    one-step MSE 0.026 vs 0.035 with cosine, 5-step 0.087 vs 0.122, lower on every seed;
    ``aril validate-choices --check dynamics_lr_decay``)."""

    dae_hidden: tuple[int, ...] = (8, 8)
    """DAE hidden layers (paper, Table 2: 2 x 8 for 1 cube, 2 x 32 for 2 cubes)."""
    dae_lr: float = 1e-2
    """Adam learning rate of the DAE."""
    dae_steps: int = 600
    """Gradient steps of DAE training."""
    dae_batch: int = 1024
    """Minibatch size of DAE training. The 2 x 8 DAE costs little per sample, so larger
    batches and fewer steps train it as well, in less time: 600 x 1024 at lr 1e-2 against
    1000 x 512 at 3e-3, on held-out expert demonstrations of the validation stream (5 seeds),
    gave the same held-out error within noise (60 pick-and-place demonstrations: 7.80 vs
    7.82; 330: 7.28 vs 7.34), separated goal-shifted states as well (AUROC 0.883 vs 0.869;
    0.918 vs 0.894; no difference significant), in less time (2.1 vs 2.4 s; 2.7 vs 3.4 s on
    a loaded machine) (``aril validate-choices --check dae_budget``)."""
    dae_lr_decay: bool = True
    """Anneal the DAE learning rate to 0 over its budget (cosine)."""
    dae_noise_std: float = 0.1
    """Std of the Gaussian noise added to the normalised DAE input in training (0.1 as in the
    authors' code)."""
    dae_score_noise_std: float = 0.0
    """Std of noise added to the normalised input when *scoring* (the default 0 scores the
    clean state, as the paper's error ``e`` does)."""

    warm_start_fraction: float = 0.25
    """The retrains *inside* an AL loop, between its first training (on the passive
    demonstrations) and its final one (on the whole budget), start from the previous
    round's networks, carried over to the new normalisers (:mod:`aril.learn.warm`), and train for
    this fraction of each network's cold budget (``*_steps``), with the same learning rate
    and schedule. Their networks only gate the next round. The first and the final
    training are always cold, so the loop's result is trained exactly as PL's is. 0
    retrains everything from scratch (the paper's Algorithm 1 as written). A single
    training (PL, failure prediction, ``aril train``) is always cold.

    Chosen on the validation stream (``python -m aril.bench.warm_choice``: Table 1's paper
    AL settings on seeds 100-103, 200 validation instances each; AL with warm retrains
    minus AL with cold ones, paired by seed, 95% t-interval): 1 cube, no rollouts: 0.25
    +0.011 [-0.027, +0.049], 0.1 +0.009 [-0.016, +0.033]; 5-step rollouts: 0.25 +0.005
    [-0.014, +0.024], 0.1 -0.016 [-0.028, -0.004]. On 2 cubes (fewer seeds, each run 6-20
    times dearer): no rollouts -0.060 over 2 seeds (0.520 vs 0.580), 5 steps +0.020 on 1
    seed. A 1-cube loop at 0.25 trains 2 + 5 x 0.25 = 3.25 cold-training equivalents
    instead of 7; a 2-cube 5-step loop (21 trainings) 6.75 instead of 21."""
    warm_start_final: bool = False
    """Warm-start the loop's final training too (with ``warm_start_fraction > 0``). Off:
    the final policy is what a loop is judged by, and warm ones solved fewer validation
    instances than cold ones (same runs as above; 1 cube, 5-step rollouts: 0.1 -0.084
    [-0.129, -0.038], 0.25 -0.072 [-0.089, -0.056], 0.5 -0.075 [-0.146, -0.004]; no
    rollouts: 0.1 -0.057, 0.25 -0.026, 0.5 -0.060, intervals including 0)."""

    activation: str = "relu"
    """Hidden activation of policy and dynamics."""
    dae_activation: str = "elu"
    """Hidden activation of the DAE. With only 8 units per layer a ReLU unit that dies takes
    an eighth of the code with it; ELU has no dead region."""

    state_std_floor: float = 1e-2
    """Floor on the per-feature std of the state normaliser, in the feature's own units (m,
    rad, m/step). Features nearly constant in the data (cube rotation when the cube is never
    tilted, a velocity that is always ~0) would otherwise be divided by ~0: a harmless
    millimetre of drift would become hundreds of standard deviations and swamp the DAE score
    and the policy input. 1 cm (0.01 rad) is well below anything that matters for the task."""
    delta_std_floor: float = 1e-4
    """Floor on the per-feature std of the dynamics target (one-step state difference). It
    only weights the dynamics loss; 0.1 mm per step is below the simulator's resolution of
    interest and keeps constant features (e.g. a resting cube) from dominating it."""

    train_mc_dropout: bool = False
    """Also train the MC-dropout baseline policy (needed by the ``mc_dropout`` estimator; it
    can be added later with :func:`aril.learn.train.train_baselines`)."""
    mc_dropout_p: float = 0.2
    """Dropout probability of the MC-dropout baseline (0.2 as in the authors' baseline)."""
    mc_dropout_passes: int = 5
    """Default number K of stochastic passes of the ``mc_dropout`` estimator (authors: 5)."""
    train_ensemble: bool = False
    """Also train the bootstrap ensemble baseline (needed by the ``ensemble`` estimator)."""
    ensemble_size: int = 5
    """Members B of the ensemble baseline (EnsembleDAgger-style; 5 by default)."""
    train_rnd: bool = False
    """Also train the random-network-distillation baseline (needed by the ``rnd``
    estimator; FAIL-Detect and FIPER find it among the best failure scores)."""
    rnd_hidden: tuple[int, ...] = (64, 64)
    """Hidden layers of RND's fixed random target and of its predictor (same shape).

    Chosen on the validation stream (``pick_and_place``, 60 demonstrations, seed 0, 150
    validation episodes of which 16 failed; ``scripts/rnd_validation.py``):
    AUROC of the 5- / 10-step prefix max and of the peak, for 2 x 64 -> 16 at 1000 steps
    0.861 / 0.862 / 0.985; 2 x 128 -> 32: 0.873 / 0.879 / 0.993; 2 x 32 -> 8: 0.846 /
    0.874 / 0.981; 3000 steps: 0.889 / 0.889 / 0.991. The spread is within what 16 failures
    can tell apart, so the default is the cheapest but one (2.8 s to train, against 4.2 s
    and 8.0 s)."""
    rnd_out: int = 16
    """Output size of RND's target and predictor (the embedding the predictor distils)."""
    rnd_lr: float = 1e-3
    """Adam learning rate of the RND predictor."""
    rnd_steps: int = 1000
    """Gradient steps of RND predictor training."""
    rnd_batch: int = 256
    """Minibatch size of RND predictor training."""
    rnd_lr_decay: bool = True
    """Anneal the RND predictor's learning rate to 0 over its budget (cosine)."""

    state_norm: str = "feature"
    """How the state normaliser is fitted: ``"feature"`` (a mean and std per feature, as
    aril always did) or ``"scalar"`` (one mean and one std over all features of all states,
    as in the authors' code). Every network reads the normalised state, so this changes
    them all; ``aril gates`` tests whether it explains the DAE's step-0 alarms. Measured
    there (``dae_scalar``, quick preset, 1 cube, seed 0, 100 test instances): alarms at step
    0 fell from 28 of 30 takeovers to 9 of 30, but test success fell from 0.90 to 0.03,
    because the policy reads the scalar-normalised state too: PL with it scored 0.05 on the
    same seed and test instances, against 0.85 per feature."""
    baseline_holdout: float = 0.0
    """Fraction of the training states (drawn at random, per state) that the ``mc_dropout``
    and ``ensemble`` baselines do *not* train on, so that a threshold can be set on their
    scores there (ThriftyDAgger's rule, ``thrifty``: 10% of the demonstrations' states).
    0: the baselines train on every state, as they always did."""
    dae_holdout: bool = False
    """With ``baseline_holdout`` > 0, the DAE too trains only on the states the baselines
    keep, so that a rule calibrated on the held-out states (``thrifty``, ``quantile``,
    ``attempt_rate`` before its first round) scores a DAE gate on states it never saw.
    The policy (and the dynamics model) still train on every state. Set by
    :func:`aril.gate.uncertainty.gate_training` for a DAE gate with such a rule."""

    def __post_init__(self) -> None:
        for name in ("policy_hidden", "dynamics_hidden", "dae_hidden", "rnd_hidden"):
            v = getattr(self, name)
            if isinstance(v, int | str) or not hasattr(v, "__iter__"):
                raise ValueError(f"{name} must be a list of layer widths, got {v!r}")
            v = tuple(v)
            if not v or not all(
                isinstance(h, int) and not isinstance(h, bool) and h > 0 for h in v
            ):
                raise ValueError(f"{name} must be positive integer widths, got {list(v)!r}")
            object.__setattr__(self, name, v)
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        for name in (
            "policy_steps",
            "policy_batch",
            "dynamics_steps",
            "dynamics_batch",
            "dae_steps",
            "dae_batch",
            "mc_dropout_passes",
            "ensemble_size",
            "rnd_out",
            "rnd_steps",
            "rnd_batch",
        ):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if self.mc_dropout_passes < 2:
            raise ValueError(
                f"mc_dropout_passes must be >= 2 (a spread needs two passes), "
                f"got {self.mc_dropout_passes}"
            )
        if self.ensemble_size < 2:
            raise ValueError(f"ensemble_size must be >= 2, got {self.ensemble_size}")
        for name in (
            "policy_lr",
            "dynamics_lr",
            "dae_lr",
            "rnd_lr",
            "state_std_floor",
            "delta_std_floor",
        ):
            v = getattr(self, name)
            if not _is_number(v) or not v > 0:
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        f = self.warm_start_fraction
        if not _is_number(f) or not 0.0 <= f <= 1.0:
            raise ValueError(f"warm_start_fraction must be in [0, 1], got {f!r}")
        for name in ("dae_noise_std", "dae_score_noise_std", "policy_input_noise"):
            v = getattr(self, name)
            if not _is_number(v) or not v >= 0:
                raise ValueError(f"{name} must be a number >= 0, got {v!r}")
        if not _is_number(self.mc_dropout_p) or not 0.0 < self.mc_dropout_p < 1.0:
            raise ValueError(f"mc_dropout_p must be in (0, 1), got {self.mc_dropout_p!r}")
        for name in ("activation", "dae_activation"):
            if getattr(self, name) not in ACTIVATIONS:
                raise ValueError(
                    f"{name} must be one of {', '.join(ACTIVATIONS)}, got {getattr(self, name)!r}"
                )
        for name in (
            "policy_lr_decay",
            "dynamics_lr_decay",
            "dae_lr_decay",
            "train_mc_dropout",
            "train_ensemble",
            "train_rnd",
            "rnd_lr_decay",
            "warm_start_final",
            "dae_holdout",
        ):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if self.state_norm not in STATE_NORMS:
            raise ValueError(
                f"state_norm must be one of {', '.join(STATE_NORMS)}, got {self.state_norm!r}"
            )
        h = self.baseline_holdout
        if not _is_number(h) or not 0.0 <= h < 1.0:
            raise ValueError(f"baseline_holdout must be in [0, 1), got {h!r}")

    @classmethod
    def for_task(cls, task: str, **overrides: Any) -> TrainConfig:
        """The defaults for ``task`` (its :attr:`~aril.tasks.Task.train_defaults`: Table 2's
        sizes), with ``overrides`` applied."""
        # The task modules sit above this one (they state their training defaults with
        # it in mind), so the registry is imported when a task's defaults are asked for.
        from aril.tasks import get_task

        return cls(**get_task(task).train_defaults).replace(**overrides)

    def replace(self, **changes: Any) -> TrainConfig:
        """A copy with ``changes``; unknown field names raise ``ValueError``."""
        names = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise ValueError(
                f"unknown config field(s) {', '.join(unknown)}; valid fields: "
                f"{', '.join(sorted(names))}"
            )
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict; :meth:`from_dict` inverts it."""
        d = dataclasses.asdict(self)
        for k, v in d.items():
            if isinstance(v, tuple):
                d[k] = list(v)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        """Rebuild a config from :meth:`to_dict` output (missing fields take defaults)."""
        if not isinstance(d, dict):
            raise ValueError(f"a config must be a JSON object, got {type(d).__name__}")
        return cls().replace(**d)

    def to_json(self) -> str:
        """:meth:`to_dict` as a JSON string."""
        return json.dumps(self.to_dict(), sort_keys=True)


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def parse_override(item: str) -> tuple[str, Any]:
    """Parse a ``key=value`` override; the value is read as JSON, else kept as a string.

    ``policy_steps=500``, ``dae_hidden=[16,16]``, ``train_ensemble=true``, ``activation=tanh``.
    """
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ValueError(f"expected key=value, got {item!r}")
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        value = text
    return key, value


__all__ = ["ACTIVATIONS", "TrainConfig", "parse_override"]
