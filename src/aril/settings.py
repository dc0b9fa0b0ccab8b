"""Plain values that say how a learning loop runs: :class:`Gate` and :class:`ALSetting`.

They sit at the bottom of the package (they import nothing of aril), so that a task module
can state its preset sizes with them and every layer above can pass them around. What a gate
*does* (build an estimator and a threshold on a trained bundle) lives in
:mod:`aril.gate.uncertainty`, beside the estimator and threshold-rule registries.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

ROLLOUT_ESTIMATOR = "dae_rollout"
"""The estimator that imagines a rollout (Algorithm 2)."""

DEFAULT_HORIZON = 5
"""Imagined steps of ``dae_rollout`` when a gate does not state them (Table 3 uses 5)."""


def _frozen_params(value: Any, what: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ValueError(f"{what} must be a dict, got {type(value).__name__}")
    for k in value:
        if not isinstance(k, str) or not k:
            raise ValueError(f"{what} keys must be non-empty strings, got {k!r}")
    try:
        json.dumps(value, allow_nan=False)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be JSON-ready with finite numbers, got {value!r}") from None
    return dict(value)


def params_key(name: str, params: dict[str, Any]) -> str:
    """``name`` with its parameters in sorted order, e.g. ``dae_rollout(horizon=5)``: how
    gates, estimators and their cached train-set statistics are named."""
    if not params:
        return name
    return f"{name}(" + ",".join(f"{k}={params[k]}" for k in sorted(params)) + ")"


@dataclass(frozen=True)
class Gate:
    """When the robot stops and asks: an uncertainty estimator and a threshold rule.

    ``Gate("dae_rollout", {"horizon": 5}, "multiple", {"k": 6.0})`` is Table 3's 1-cube
    5-step gate: the DAE error over a 5-step imagined rollout, alarming above 6 times its
    train-set mean. The names are keys of :data:`aril.gate.uncertainty.ESTIMATORS` and
    :data:`aril.gate.uncertainty.THRESHOLD_RULES`; they are checked when the gate is built on a
    bundle (:func:`aril.gate.uncertainty.build_gate`), so that a gate can name an estimator
    registered after it was written down.
    """

    estimator: str
    """Estimator name, e.g. ``"dae"``, ``"dae_rollout"``, ``"mc_dropout"``, ``"ensemble"``."""
    params: dict[str, Any] = field(default_factory=dict)
    """The estimator's parameters (``make_estimator(name, bundle, **params)``)."""
    rule: str = "multiple"
    """Threshold rule name: ``"multiple"``, ``"quantile"``, ``"quantile_episode"``, ..."""
    rule_params: dict[str, Any] = field(default_factory=dict)
    """The rule's parameters, e.g. ``{"k": 6.0}`` or ``{"alpha": 0.05}``."""

    def __post_init__(self) -> None:
        for name in ("estimator", "rule"):
            v = getattr(self, name)
            if not isinstance(v, str) or not v:
                raise ValueError(f"gate {name} must be a non-empty name, got {v!r}")
        object.__setattr__(self, "params", _frozen_params(self.params, "gate params"))
        object.__setattr__(
            self, "rule_params", _frozen_params(self.rule_params, "gate rule_params")
        )

    def __hash__(self) -> int:
        # Equal gates can spell a number differently (k=6 and k=6.0), so hash only what
        # equality can never disagree on.
        return hash((self.estimator, self.rule))

    @property
    def key(self) -> str:
        """A readable, unique name, e.g. ``"dae_rollout(horizon=5)/multiple(k=6.0)"``."""
        return (
            f"{params_key(self.estimator, self.params)}/{params_key(self.rule, self.rule_params)}"
        )

    @property
    def horizon(self) -> int:
        """Imagined steps of the estimator: its ``horizon`` (``dae_rollout`` without one
        imagines :data:`DEFAULT_HORIZON`); 0 for an estimator that scores the current state."""
        default = DEFAULT_HORIZON if self.estimator == ROLLOUT_ESTIMATOR else 0
        return int(self.params.get("horizon", default))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready; :meth:`from_dict` inverts it."""
        return {
            "estimator": self.estimator,
            "params": dict(self.params),
            "rule": self.rule,
            "rule_params": dict(self.rule_params),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Gate:
        """Rebuild a gate from :meth:`to_dict` output."""
        if not isinstance(d, dict) or "estimator" not in d:
            raise ValueError(f"a gate must be a JSON object with an estimator, got {d!r}")
        return cls(
            d["estimator"], dict(d.get("params", {})), d.get("rule", "multiple"),
            dict(d.get("rule_params", {})),
        )  # fmt: skip


def _parse_params(text: str, what: str, spec: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in filter(None, text.split(",")):
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"gate {spec!r}: expected key=value in the {what}, got {item!r}")
        try:
            out[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            out[key.strip()] = value.strip()
    return out


def parse_gate(spec: str) -> Gate:
    """A gate from its command-line form ``ESTIMATOR[:k=v,...]/RULE[:k=v,...]``.

    ``dae_rollout:horizon=5/multiple:k=6`` is Table 3's 1-cube 5-step gate;
    ``ensemble/quantile:alpha=0.01`` an ensemble gate at a calibrated quantile.

    Raises:
        ValueError: a malformed spec (the message quotes it).
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"a gate spec must be ESTIMATOR[:k=v,...]/RULE[:k=v,...], got {spec!r}")
    est_part, sep, rule_part = spec.strip().partition("/")
    if not sep or not rule_part:
        raise ValueError(
            f"gate {spec!r} has no threshold rule; write ESTIMATOR[:k=v,...]/RULE[:k=v,...], "
            "e.g. dae_rollout:horizon=5/multiple:k=6"
        )
    name, _, params = est_part.partition(":")
    rule, _, rule_params = rule_part.partition(":")
    return Gate(
        name.strip(),
        _parse_params(params, "estimator parameters", spec),
        rule.strip(),
        _parse_params(rule_params, "rule parameters", spec),
    )


def dae_gate(k: float, horizon: int = 0) -> Gate:
    """The paper's gate: the DAE error of the current state (``horizon`` 0) or averaged over
    a ``horizon``-step imagined rollout, alarming above ``k`` times its train-set mean."""
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 0:
        raise ValueError(f"horizon must be an integer >= 0, got {horizon!r}")
    if horizon == 0:
        return Gate("dae", {}, "multiple", {"k": float(k)})
    return Gate(ROLLOUT_ESTIMATOR, {"horizon": horizon}, "multiple", {"k": float(k)})


@dataclass(frozen=True)
class ALSetting:
    """How one active-learning run spends its budget (one row of the paper's Table 3)."""

    n_demos: int
    """N, the total demonstration budget of every method."""
    gamma: float
    """Fraction of the budget gathered actively."""
    mu: int
    """Demonstrations between retrains."""
    gate: Gate
    """Estimator and threshold rule that decide a takeover (or accept a proposal)."""
    attempt_cap: int | None = None
    """Attempts (autonomous AL) or proposals (manual AL) allowed per demonstration a round
    still needs, before the most uncertain one is taken; ``None``: the loop's default
    (:data:`aril.loop.algorithms.ATTEMPTS_PER_DEMO`,
    :data:`aril.loop.algorithms.PROPOSALS_PER_DEMO`)."""
    grace_steps: int = 0
    """Autonomous AL: alarms on the first ``grace_steps`` states of an attempt are ignored
    (0, the paper's algorithm). An ablation knob: the DAE scores an episode's first state,
    after the random gripper start, as unfamiliar."""

    def __post_init__(self) -> None:
        if isinstance(self.n_demos, bool) or not isinstance(self.n_demos, int) or self.n_demos < 1:
            raise ValueError(f"n_demos must be a positive integer, got {self.n_demos!r}")
        if not isinstance(self.gamma, int | float) or not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {self.gamma!r}")
        if isinstance(self.mu, bool) or not isinstance(self.mu, int) or self.mu < 1:
            raise ValueError(f"mu must be >= 1, got {self.mu!r}")
        if not isinstance(self.gate, Gate):
            raise ValueError(f"gate must be a Gate, got {type(self.gate).__name__}")
        k = self.gate.rule_params.get("k")
        if self.gate.rule == "multiple" and not (
            isinstance(k, int | float) and math.isfinite(k) and k > 0
        ):
            raise ValueError(f"threshold multiple k must be > 0, got {k!r}")
        cap = self.attempt_cap
        if cap is not None and (isinstance(cap, bool) or not isinstance(cap, int) or cap < 1):
            raise ValueError(f"attempt_cap must be a positive integer or None, got {cap!r}")
        g = self.grace_steps
        if isinstance(g, bool) or not isinstance(g, int) or g < 0:
            raise ValueError(f"grace_steps must be an integer >= 0, got {g!r}")

    @property
    def k(self) -> float | None:
        """The threshold multiple of a ``multiple`` gate (else ``None``)."""
        k = self.gate.rule_params.get("k") if self.gate.rule == "multiple" else None
        return None if k is None else float(k)

    @property
    def horizon(self) -> int:
        """Imagined-rollout steps of the gate's estimator."""
        return self.gate.horizon


def al_setting(n_demos: int, gamma: float, mu: int, k: float, horizon: int) -> ALSetting:
    """Table 3's notation: N, gamma, mu and the paper's DAE gate at (k, T)."""
    return ALSetting(n_demos, gamma, mu, dae_gate(k, horizon))


DEFAULT_GATE = Gate("rnd", {}, "thrifty", {"target_rate": 0.01})
"""The gate for a task that states no constant of its own: random network distillation's
error on the current state, alarming above ThriftyDAgger's threshold, the 0.99 quantile of
that error on a random 10% of the demonstration states, which the RND predictor does not
train on (redrawn at every retrain; :func:`aril.gate.uncertainty.gate_training` asks for the
RND network and the hold-out).

Chosen by ``aril gate-choice --preset paper`` (:mod:`aril.experiments.gate_choice`) on the
``validation`` stream of ``pick_and_place``, ``stack2`` and ``push`` only, on seeds 100-103,
which no Table 1, gates or benchmark run uses, never on a test instance and never on a
benchmark task: each candidate ran active learning at the task's Table 1 ``al_rollout5`` N,
gamma, mu and cap, paired with PL on the same seeds, 100 validation instances each (records
in ``docs/results/gate_choice_clean/``). The rule: the largest mean, over the three tasks, of
the mean paired gain in validation success over PL:

=======================  ==============  ==============  ==============  ==========
candidate                pick_and_place  stack2          push            mean gain
=======================  ==============  ==============  ==============  ==========
``thrifty_rnd``          +0.095 (4-0)    +0.140 (3-1)    +0.053 (3-1)    **+0.096**
``thrifty_ponr``         +0.073 (4-0)    +0.152 (4-0)    +0.055 (3-1)    +0.093
``thrifty_dae``          +0.075 (4-0)    +0.138 (4-0)    +0.048 (3-1)    +0.087
``rate_dae``             +0.068 (4-0)    +0.150 (3-1)    -0.005 (2-2)    +0.071
``thrifty_dae_rollout``  +0.090 (4-0)    +0.138 (4-0)    -0.020 (2-2)    +0.069
``mc_dropout``           +0.095 (4-0)    +0.078 (3-1)    -0.002 (2-1)    +0.057
``thrifty_risk``         +0.073 (4-0)    +0.087 (3-1)    +0.010 (2-2)    +0.057
``ensemble``             +0.088 (4-0)    +0.058 (4-0)    -0.025 (0-4)    +0.040
=======================  ==============  ==============  ==============  ==========

The top three are within 0.009 of each other, far inside their intervals at four seeds a
task: the choice is of the best of similar gates, not of a gate shown to beat the others.
The first choice (seeds 0-3, the benchmark's own training runs) was ``thrifty_dae``
(``dae/thrifty:target_rate=0.01``), which every result made before this one calls "the
default gate".
"""


def default_setting(n_demos: int, gamma: float = 0.5, mu: int = 5) -> ALSetting:
    """An AL setting for a task with no tuned gate: N, gamma, mu and :data:`DEFAULT_GATE`."""
    return ALSetting(n_demos, gamma, mu, DEFAULT_GATE)


__all__ = [
    "DEFAULT_GATE",
    "DEFAULT_HORIZON",
    "ROLLOUT_ESTIMATOR",
    "ALSetting",
    "Gate",
    "al_setting",
    "dae_gate",
    "default_setting",
    "params_key",
    "parse_gate",
]
