"""Outcome signals, learnt inside the loop: ThriftyDAgger's risk, a point-of-no-return
classifier, and the gate that alarms on novelty *or* one of them.

Novelty (every other estimator) says a state is unlike the demonstrations. It cannot say
that a familiar-looking state is one the robot will not finish from, or that the expert
could no longer finish from. These two signals learn exactly that, from what an
active-learning loop already records (:class:`OutcomeLog`):

===============  ==============================================================================
name             score of a state ``s``
===============  ==============================================================================
``risk``         ``1 - Q(s, pi(s))``: ThriftyDAgger's risk. ``Q`` is a classifier of whether
                 the goal is reached, on state-action pairs: the expert's transitions (of
                 its successful demonstrations, and of the failed ones, discarded from the
                 dataset), and the robot's own attempts that ran to an end without an alarm
                 (solved: reached; failed: not). ``pi(s)`` is the policy that acts.
``ponr``         ``1 - P(the expert can still finish from s)``: a classifier on states, of the
                 expert's successful demonstrations (every state of them: the expert
                 finished from there) against its failed ones (takeovers it could not finish)
``novelty_or``   ``max(u_n(s) / t_n, u_s(s) / t_s)``: a novelty score ``u_n`` (default the
                 DAE) and one of the two signals ``u_s``, each over its own threshold, the
                 ``(1 - target_rate)`` quantile of its scores on the training states held out
                 from the networks (ThriftyDAgger's rule,
                 :func:`aril.gate.thresholds.thrifty_threshold`). With the ``fixed`` rule
                 at 1 it alarms when either passes its threshold: ThriftyDAgger's
                 switch-to-human condition. Until the signal's classifier has seen a
                 failure, ``t_s`` is infinite
===============  ==============================================================================

What differs from ThriftyDAgger (Hoque et al., 2021), and why:

- **Q's target.** Theirs is fitted by Bellman backups (``r + gamma Q(s', pi(s'))``, with
  reward 1 at the goal and gamma 0.9999). Here ``Q`` is fitted to the Monte-Carlo outcome of
  each transition's episode (gamma 1: the episodes are bounded by the task's step budget),
  which needs no target network and no second pass. A robot attempt that was taken over
  has no outcome under ``pi`` (the expert finished it), so its transitions are left out;
  a backup would have bootstrapped them from ``Q`` at the alarm state.
- **Classes.** Each class is weighted by half over its count
  (:func:`aril.learn.classify.train_outcome`), so that a few failures among thousands of
  expert states still move it.
- **Thresholds.** Theirs are fixed a priori (0.48 to switch to the human). Here the risk's
  threshold comes from the same target-rate rule on held-out states as the novelty's, so
  that neither needs a task constant. The held-out states are the dataset's states the
  networks did not train on (:func:`aril.data.holdout.baseline_rows`); the classifiers skip
  them too.
- **The point of no return** is not theirs. A takeover the expert cannot finish is a
  demonstration lost (on FetchPush the default gate lost 19.6 a run); the classifier learns
  where those begin. With no failed expert demonstration yet it has one class only, and
  scores every state near 0.

The classifiers are trained at every retrain of the loop (:func:`fit_outcomes`, about a
second each), on the new bundle's normalised states, and handed to the estimator as its
``outcome`` argument (:func:`aril.gate.uncertainty.build_gate`'s ``models``). Outside a
loop there is no log to learn from: the estimators then raise, naming what they need.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from aril.data.holdout import THRIFTY_TARGET_RATE, baseline_rows
from aril.gate.estimators import ESTIMATORS, _RowScorer, make_estimator, score_all
from aril.gate.thresholds import _rate_quantile, thrifty_held_out
from aril.learn.actions import to_unit

if TYPE_CHECKING:
    from aril.data.demos import Trajectory
    from aril.learn.bundle import ModelBundle
    from aril.learn.inference import FastMLP

SIGNALS = ("risk", "ponr")
"""The outcome signals, by estimator name."""

NOVELTY = ("dae", "rnd", "ensemble", "mc_dropout")
"""The novelty estimators ``novelty_or`` takes: those that score the current state."""

MIN_THRESHOLD = 1e-12
"""The floor of a ``novelty_or`` part's threshold, so that a part whose held-out scores are
all 0 still divides."""


@dataclass
class OutcomeLog:
    """What a loop saw end, beyond its dataset: the transitions the classifiers learn from.

    The expert's successful demonstrations are the loop's dataset (the bundle's training
    rows), so they are not logged twice.
    """

    failed_expert: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    """Each failed expert demonstration's states and env actions."""
    robot: list[tuple[np.ndarray, np.ndarray, bool]] = field(default_factory=list)
    """Each robot attempt that ended with no alarm: states, env actions, and whether it
    reached the goal."""

    def add_failed_expert(self, traj: Trajectory) -> None:
        """Log an expert demonstration that did not finish."""
        self.failed_expert.append((np.asarray(traj.states), np.asarray(traj.actions)))

    def add_attempt(self, states: np.ndarray, actions: np.ndarray, solved: bool) -> None:
        """Log a robot attempt that ran to its end (solved, or out of time) with no alarm."""
        s, a = np.asarray(states), np.asarray(actions)
        if s.ndim != 2 or a.ndim != 2 or s.shape[0] != a.shape[0] or s.shape[0] == 0:
            raise ValueError(
                f"an attempt needs as many states as actions, got {s.shape} and {a.shape}"
            )
        self.robot.append((s, a, bool(solved)))

    def counts(self) -> dict[str, int]:
        """Logged episodes by kind."""
        solved = sum(1 for *_, ok in self.robot if ok)
        return {
            "failed_expert": len(self.failed_expert),
            "robot_solved": solved,
            "robot_failed": len(self.robot) - solved,
        }


@dataclass(frozen=True)
class OutcomeModels:
    """The classifiers of one retrain, in numpy form (``None``: not trained)."""

    risk: FastMLP | None = None
    """``Q``'s logits on work rows ``[unit action | x_n | 1]``."""
    ponr: FastMLP | None = None
    """The expert-can-finish logits on ``[x_n | 1]``."""
    info: dict[str, Any] = field(default_factory=dict)
    """Rows, positives and losses of each."""

    def two_classes(self, signal: str) -> bool:
        """Whether ``signal``'s classifier saw both outcomes: with one only, it learnt
        nothing about the other, and its score is noise around 0."""
        d = self.info.get(signal, {})
        return 0 < d.get("positives", 0) < d.get("rows", 0)


def signals_of(estimator: str, params: dict[str, Any]) -> tuple[str, ...]:
    """The outcome signals a gate's estimator needs trained (none for the others)."""
    if estimator in SIGNALS:
        return (estimator,)
    if estimator == "novelty_or":
        return (str(params.get("signal")),)
    return ()


def fit_outcomes(
    bundle: ModelBundle, log: OutcomeLog, signals: tuple[str, ...] = SIGNALS
) -> OutcomeModels:
    """Train the classifiers ``signals`` on ``bundle``'s kept training rows and ``log``.

    Inputs are normalised with the bundle's state normaliser; ``risk``'s actions are unit
    actions, as the policy's. Each has its own seed stream (``"risk"``, ``"ponr"``) of the
    bundle's config seed.
    """
    # torch: not at the top, so that aril.gate.uncertainty, which registers these
    # estimators by importing this module, and the monitor stay free of it.
    from aril.learn.classify import train_outcome  # torch, as above
    from aril.learn.inference import FastMLP  # torch, as above
    from aril.learn.train import torch_threads  # torch, as above

    bad = [s for s in signals if s not in SIGNALS]
    if bad:
        raise ValueError(f"unknown outcome signal {bad[0]!r}; valid: {', '.join(SIGNALS)}")
    spec, f = bundle.spec, bundle.fast
    kept = baseline_rows(int(bundle.train_states.shape[0]), bundle.config)[0]

    def norm(states: np.ndarray) -> np.ndarray:
        return np.array(f.normalize(np.asarray(states, dtype=np.float64)))

    def unit(actions: np.ndarray) -> np.ndarray:
        return np.asarray(to_unit(spec, np.asarray(actions, dtype=np.float64)), np.float32)

    xs = [norm(bundle.train_states[kept])]
    ys = [np.ones(kept.size)]
    acts = [unit(bundle.train_actions[kept])]
    for s, a in log.failed_expert:
        xs.append(norm(s))
        acts.append(unit(a))
        ys.append(np.zeros(len(s)))
    n_expert = len(xs)
    out: dict[str, Any] = {}
    info: dict[str, Any] = {"log": log.counts()}
    with torch_threads(1):
        if "ponr" in signals:
            x, y = np.concatenate(xs), np.concatenate(ys)
            net, stats = train_outcome("ponr", x, y, bundle.config)
            out["ponr"] = FastMLP.from_torch(net)
            info["ponr"] = {"rows": int(y.size), "positives": int(y.sum()), **stats}
        if "risk" in signals:
            rx, ra, ry = list(xs[:n_expert]), list(acts[:n_expert]), list(ys[:n_expert])
            for s, a, ok in log.robot:
                rx.append(norm(s))
                ra.append(unit(a))
                ry.append(np.full(len(s), 1.0 if ok else 0.0))
            x = np.concatenate([np.concatenate(ra), np.concatenate(rx)], axis=1)
            y = np.concatenate(ry)
            net, stats = train_outcome("risk", x, y, bundle.config)
            out["risk"] = FastMLP.from_torch(net)
            info["risk"] = {"rows": int(y.size), "positives": int(y.sum()), **stats}
    return OutcomeModels(out.get("risk"), out.get("ponr"), info)


def _need(outcome: OutcomeModels | None, signal: str) -> FastMLP:
    net = getattr(outcome, signal, None) if outcome is not None else None
    if net is None:
        raise ValueError(
            f"the {signal!r} estimator needs its classifier, which a learning loop trains on "
            "what it records (aril.gate.outcome.fit_outcomes); pass it as outcome="
        )
    return net


def _sigmoid_neg(logits: np.ndarray) -> np.ndarray:
    """``1 - sigmoid(z)`` (float64) of ``(B, 1)`` logits, without overflow."""
    z = np.asarray(logits, dtype=np.float64).reshape(-1)
    out = np.empty_like(z)
    pos = z >= 0
    e = np.exp(-z[pos])
    out[pos] = e / (1.0 + e)
    out[~pos] = 1.0 / (1.0 + np.exp(z[~pos]))
    return out


class RiskScore(_RowScorer):
    """``risk``: ``1 - Q(s, pi(s))`` (see the module)."""

    name = "risk"

    def __init__(self, bundle: ModelBundle, outcome: OutcomeModels | None = None) -> None:
        self.bundle = bundle
        self.params: dict[str, Any] = {}
        self.q = _need(outcome, "risk")

    def _score_rows(self, rows: np.ndarray) -> np.ndarray:
        self.bundle.fast.act_rows(rows)  # pi(s) into the action slot, which Q reads
        return _sigmoid_neg(self.q.forward(rows))


class PonrScore(_RowScorer):
    """``ponr``: ``1 - P(the expert can still finish from s)`` (see the module)."""

    name = "ponr"

    def __init__(self, bundle: ModelBundle, outcome: OutcomeModels | None = None) -> None:
        self.bundle = bundle
        self.params: dict[str, Any] = {}
        self.p = _need(outcome, "ponr")

    def _score_rows(self, rows: np.ndarray) -> np.ndarray:
        return _sigmoid_neg(self.p.forward(self.bundle.fast.state_part(rows)))


class NoveltyOrScore(_RowScorer):
    """``novelty_or``: novelty or an outcome signal, each over its own held-out threshold.

    Args:
        bundle: a bundle trained with a hold-out (``baseline_holdout > 0``).
        signal: ``risk`` or ``ponr``.
        novelty: the novelty estimator (:data:`NOVELTY`; default ``dae``).
        target_rate: ThriftyDAgger's target rate of each part's threshold.
        outcome: the loop's classifiers.
    """

    name = "novelty_or"

    def __init__(
        self,
        bundle: ModelBundle,
        signal: str = "risk",
        novelty: str = "dae",
        target_rate: float = THRIFTY_TARGET_RATE,
        outcome: OutcomeModels | None = None,
    ) -> None:
        if signal not in SIGNALS:
            raise ValueError(f"novelty_or signal must be one of {SIGNALS}, got {signal!r}")
        if novelty not in NOVELTY:
            raise ValueError(f"novelty_or novelty must be one of {NOVELTY}, got {novelty!r}")
        r, held = thrifty_held_out(bundle, target_rate, "novelty_or")
        self.bundle = bundle
        self.params: dict[str, Any] = {"signal": signal, "novelty": novelty}
        if r != THRIFTY_TARGET_RATE:
            self.params["target_rate"] = float(r)
        self.parts: tuple[_RowScorer, _RowScorer] = (
            make_estimator(novelty, bundle),  # type: ignore[assignment]
            ESTIMATORS[signal](bundle, outcome=outcome),  # type: ignore[call-arg]
        )
        states = bundle.train_states[held]
        self.signal_active = outcome is not None and outcome.two_classes(signal)
        """Whether the signal can alarm: its classifier saw both outcomes. Until it has, it
        has learnt nothing of failure, and the gate is its novelty part alone."""
        self.thresholds: tuple[float, float] = tuple(  # type: ignore[assignment]
            max(MIN_THRESHOLD, _rate_quantile(score_all(p, states), float(r), "thrifty", p)[0])
            if i == 0 or self.signal_active
            else float("inf")
            for i, p in enumerate(self.parts)
        )
        """Each part's threshold: novelty's, then the signal's (``inf`` while it is not
        :attr:`signal_active`)."""

    def _score_rows(self, rows: np.ndarray) -> np.ndarray:
        (n, s), (tn, ts) = self.parts, self.thresholds
        return np.maximum(n._score_rows(rows) / tn, s._score_rows(rows) / ts)

    def part_scores(self, states: np.ndarray) -> np.ndarray:
        """Each part's score over its threshold ``(B, 2)`` (novelty, signal): which of them
        alarmed."""
        rows = self.bundle.fast.rows(self.bundle.check_states(states))
        (n, s), (tn, ts) = self.parts, self.thresholds
        return np.stack([n._score_rows(rows) / tn, s._score_rows(rows) / ts], axis=1)


ESTIMATORS.update({"risk": RiskScore, "ponr": PonrScore, "novelty_or": NoveltyOrScore})

__all__ = [
    "MIN_THRESHOLD",
    "NOVELTY",
    "SIGNALS",
    "NoveltyOrScore",
    "OutcomeLog",
    "OutcomeModels",
    "PonrScore",
    "RiskScore",
    "fit_outcomes",
    "signals_of",
]
