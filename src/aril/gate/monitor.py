"""The runtime monitor: act, measure uncertainty, and stop to ask for help.

:class:`Monitor` wraps a bundle's policy, an uncertainty estimator and a threshold. At every
control step it returns the action, the uncertainty and whether to raise an alarm. It is
fail-safe: a state with NaN or inf, a policy or estimator that raises, or a non-finite
action or score gives ``alarm=True`` with the reason recorded. The robot is never told to go
on when the monitor cannot vouch for the step.

It works on any of aril's Fetch envs through the flat-state adapter
(``env.flat_state()``), one env (:meth:`Monitor.step`) or several in
lockstep (:meth:`Monitor.step_batch`, one network call for all of them).

Cost. A step whose states, actions and scores are all finite (the usual case) takes a fast
path: one fused act-and-score call of the estimator (``act_and_score``, sharing the
normalised state and, for ``dae_rollout``, the first imagined step's policy call) and a few
microseconds of bookkeeping. Anything else, or anything raising, takes the checked path,
which finds, records and alarms on each invalid row; the estimator is not called twice for
one step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from aril.gate.uncertainty import (
    Calibration,
    Estimator,
    Threshold,
    build_gate,
    is_episodic,
    is_temporal,
)
from aril.settings import Gate

if TYPE_CHECKING:
    from aril.learn.bundle import ModelBundle


@dataclass
class EpisodeTrace:
    """What the monitor saw in one episode, step by step."""

    uncertainty: list[float] = field(default_factory=list)
    """The estimator's score at each step (NaN where it could not be computed)."""
    alarms: list[bool] = field(default_factory=list)
    """Whether each step raised an alarm."""
    reasons: list[tuple[int, str]] = field(default_factory=list)
    """``(step, reason)``: every fail-safe alarm, and the first threshold alarm."""

    @property
    def steps(self) -> int:
        """Steps monitored."""
        return len(self.alarms)

    @property
    def first_alarm(self) -> int | None:
        """Step of the first alarm, or ``None``."""
        for i, a in enumerate(self.alarms):
            if a:
                return i
        return None

    @property
    def peak(self) -> float:
        """Largest finite uncertainty of the episode (NaN if none)."""
        u = np.asarray(self.uncertainty, dtype=np.float64)
        u = u[np.isfinite(u)]
        return float(u.max()) if u.size else float("nan")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (non-finite scores become ``None``)."""
        return {
            "uncertainty": [float(x) if np.isfinite(x) else None for x in self.uncertainty],
            "alarms": [bool(a) for a in self.alarms],
            "first_alarm": self.first_alarm,
            "reasons": [[int(s), r] for s, r in self.reasons],
        }


class Monitor:
    """Policy + gate (uncertainty estimator and threshold), stepped once per control step.

    Args:
        bundle: the trained model; its main policy acts.
        gate: the estimator and threshold rule (:class:`aril.settings.Gate`), built on
            ``bundle``; ``None`` monitors only for invalid states and actions (the
            uncertainty is then NaN and never alarms by itself).
        calibration: held-out expert states, for a gate whose rule is calibrated on them.

    :meth:`from_parts` wraps an estimator and a threshold that are already built.

    An alarm means stop and hand over. The returned action of an alarming step is the
    policy's where it is finite and zero otherwise; do not execute it.
    """

    def __init__(
        self,
        bundle: ModelBundle,
        gate: Gate | None,
        calibration: Calibration | None = None,
    ) -> None:
        if gate is not None and not isinstance(gate, Gate):
            raise TypeError(
                f"gate must be an aril.settings.Gate or None, got {type(gate).__name__} "
                "(use Monitor.from_parts for an estimator and a threshold)"
            )
        estimator, threshold = (
            (None, None) if gate is None else build_gate(gate, bundle, calibration)
        )
        self._init(bundle, estimator, threshold)
        self.gate = gate

    @classmethod
    def from_parts(
        cls,
        bundle: ModelBundle,
        estimator: Estimator | None,
        threshold: Threshold | None = None,
    ) -> Monitor:
        """A monitor of a built ``estimator`` and ``threshold`` (``None``: never alarms on
        the score)."""
        if threshold is not None and not isinstance(threshold, Threshold):
            raise TypeError(f"threshold must be a Threshold or None, got {type(threshold)}")
        self = cls.__new__(cls)
        self._init(bundle, estimator, threshold)
        self.gate = None
        return self

    def _init(
        self, bundle: ModelBundle, estimator: Estimator | None, threshold: Threshold | None
    ) -> None:
        self.bundle = bundle
        self.estimator = estimator
        self.threshold = threshold
        self.traces: list[EpisodeTrace] = [EpisodeTrace()]
        self._threshold_seen: list[bool] = [False]
        self._new_episode(0)

    def _new_episode(self, row: int) -> None:
        """Tell an episodic estimator (``random_step``) that row ``row`` starts an episode,
        so that it draws that episode's own value."""
        if is_episodic(self.estimator):
            self.estimator.new_episode(row)  # type: ignore[union-attr]

    def reset(self, batch_size: int = 1) -> None:
        """Start new episodes on ``batch_size`` rows (envs stepped in lockstep)."""
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.traces = [EpisodeTrace() for _ in range(batch_size)]
        self._threshold_seen = [False] * batch_size
        for r in range(batch_size):
            self._new_episode(r)

    def restart(self, row: int) -> EpisodeTrace:
        """End row ``row``'s episode: return its trace and start a fresh one in that row."""
        done = self.traces[row]
        self.traces[row] = EpisodeTrace()
        self._threshold_seen[row] = False
        self._new_episode(row)
        return done

    @property
    def trace(self) -> EpisodeTrace:
        """The trace of row 0 (the single-env case)."""
        return self.traces[0]

    def step(self, state: np.ndarray) -> tuple[np.ndarray, float, bool]:
        """One control step of one env: ``(action (4,), uncertainty, alarm)``."""
        s = np.asarray(state, dtype=np.float64)
        a, u, alarm = self.step_batch(s.reshape(1, -1), rows=_ROW0)
        return a[0], float(u[0]), bool(alarm[0])

    def step_batch(
        self,
        states: np.ndarray,
        rows: Sequence[int] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One control step of several envs, with one policy and one estimator call.

        Args:
            states: raw flat states ``(B, state_dim)``.
            rows: the trace row of each state (default ``0 .. B-1``); lets envs that
                finished drop out of the batch while the others go on.

        Returns:
            ``actions (B, 4)``, ``uncertainty (B,)``, ``alarm (B,)`` (bool).

        Raises:
            ValueError: ``states`` has the wrong shape (a programming error, not a state).
        """
        s = self.bundle.check_states(np.asarray(states, dtype=np.float64))
        b = s.shape[0]
        if rows is None:
            rows = range(b)
        elif len(rows) != b:
            raise ValueError(f"got {b} states but {len(rows)} rows")
        # A temporal estimator (time_only) scores each state's step index in its episode,
        # and a time-varying threshold (success_band) is read at it.
        at = (
            np.array([self.traces[r].steps for r in rows], dtype=np.float64)
            if is_temporal(self.estimator) or (self.threshold is not None and self.threshold.varies)
            else None
        )
        steps = at if is_temporal(self.estimator) else None
        # An episodic estimator (random_step) also needs each state's row: its draw.
        row_ids = np.asarray(rows, dtype=np.int64) if is_episodic(self.estimator) else None
        pre = self._infer_fast(s, steps, row_ids)
        if pre is not None:
            a, u = pre
            if math.isfinite(a.sum()) and math.isfinite(u.sum()):
                return self._record_fast(a, u, rows, at)
        # Something is not finite, or raised: the checked path finds and records what.
        return self._step_checked(s, rows, pre, steps, at, row_ids)

    def _score(
        self, s: np.ndarray, steps: np.ndarray | None, row_ids: np.ndarray | None
    ) -> np.ndarray:
        """The estimator's scores of ``s``, with the step indices (and rows) it takes."""
        est = self.estimator
        if row_ids is not None:
            return est.score(s, steps, row_ids)  # type: ignore[call-arg,union-attr]
        return est.score(s) if steps is None else est.score(s, steps)  # type: ignore[call-arg,union-attr]

    def _infer_fast(
        self, s: np.ndarray, steps: np.ndarray | None, row_ids: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """Actions and scores of states that are all finite, or ``None``."""
        # A sum is finite only if every term is; a finite sum that overflows merely takes
        # the checked path.
        if not math.isfinite(s.sum()):
            return None
        est = self.estimator
        try:
            if est is None:
                return self.bundle.act(s), np.zeros(s.shape[0])
            fused = getattr(est, "act_and_score", None)
            if fused is not None:
                a, u = fused(s)
            else:
                a = self.bundle.act(s)
                u = self._score(s, steps, row_ids)
            u = np.asarray(u, dtype=np.float64).reshape(-1)
        except Exception:  # the checked path calls again and reports it
            return None
        return (a, u) if u.shape == (s.shape[0],) else None

    def _record_fast(
        self, a: np.ndarray, u: np.ndarray, rows: Sequence[int], at: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Record a step whose actions and scores are all finite (``at``: each row's step
        index, given when the estimator or the threshold needs it)."""
        thr = self.threshold if self.estimator is not None else None
        if self.estimator is None:
            u = np.full(u.shape[0], np.nan)
        alarm = np.zeros(u.shape[0], dtype=bool) if thr is None else thr.alarms(u, at)
        us, als = u.tolist(), alarm.tolist()
        why: list[str | None] = [None] * len(us)
        if True in als:  # rare: the reason is built only for the first alarm of an episode
            for i, al in enumerate(als):
                if al and not self._threshold_seen[rows[i]]:
                    self._threshold_seen[rows[i]] = True
                    why[i] = _reason(us[i], thr, at, i)  # type: ignore[arg-type]
        self._append(rows, us, als, why)
        return a, u, alarm

    def _append(
        self, rows: Sequence[int], us: list[float], als: list[bool], why: list[str | None]
    ) -> None:
        """Append one step to the trace of each row, with its alarm reason if it has one."""
        traces = self.traces
        for r, ui, al, w in zip(rows, us, als, why, strict=True):
            tr = traces[r]
            if w is not None:
                tr.reasons.append((len(tr.alarms), w))
            tr.uncertainty.append(ui)
            tr.alarms.append(al)

    def _step_checked(
        self,
        s: np.ndarray,
        rows: Sequence[int],
        pre: tuple[np.ndarray, np.ndarray] | None,
        steps: np.ndarray | None = None,
        at: np.ndarray | None = None,
        row_ids: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The fail-safe step: finds and records every invalid state, action and score.

        ``pre``: actions and scores already computed for all of ``s`` (every state finite),
        so that an estimator with a random stream is not called twice for one step.
        """
        b = s.shape[0]
        why: list[str | None] = [None] * b
        finite = np.isfinite(s).all(axis=1)
        if finite.all():  # the usual case: no sub-batch to gather and scatter
            ok = None
            good = s
        else:
            ok = np.flatnonzero(finite)
            good = s[ok]
            for i in np.flatnonzero(~finite):
                bad = [self.bundle.state_layout[j] for j in np.flatnonzero(~np.isfinite(s[i]))]
                more = ", ..." if len(bad) > 4 else ""
                why[i] = f"non-finite state ({', '.join(bad[:4])}{more})"
        if good.shape[0]:
            good_steps = None if steps is None else (steps if ok is None else steps[ok])
            good_rows = None if row_ids is None else (row_ids if ok is None else row_ids[ok])
            a, sc, act_ok, score_ok = self._infer(good, ok, why, pre, good_steps, good_rows)
            thr = self.threshold
            if thr is not None and self.estimator is not None:
                # A NaN score would alarm, but those are caught as not ok.
                good_at = None if at is None else (at if ok is None else at[ok])
                over = score_ok & thr.alarms(np.where(score_ok, sc, 0.0), good_at)
            else:
                over = np.zeros(score_ok.shape, dtype=bool)
            alarm_g = ~(act_ok & score_ok) | over
            if ok is None:
                actions, u, alarm = a, sc, alarm_g
                if not act_ok.all():
                    actions[~act_ok] = 0.0
            else:
                actions = np.zeros((b, self.bundle.spec.action_dim))
                u = np.full(b, np.nan)
                alarm = np.ones(b, dtype=bool)
                actions[ok[act_ok]] = a[act_ok]
                u[ok] = sc
                alarm[ok] = alarm_g
            if over.any():
                idx = np.flatnonzero(over) if ok is None else ok[np.flatnonzero(over)]
                for i in idx.tolist():
                    r = rows[i]
                    if why[i] is None and not self._threshold_seen[r]:
                        self._threshold_seen[r] = True
                        why[i] = _reason(float(u[i]), thr, at, i)
        else:
            actions, u, alarm = (
                np.zeros((b, self.bundle.spec.action_dim)),
                np.full(b, np.nan),
                np.ones(b, dtype=bool),
            )
        self._append(rows, u.tolist(), alarm.tolist(), why)
        return actions, u, alarm

    def _infer(
        self,
        good: np.ndarray,
        ok: np.ndarray | None,
        why: list[str | None],
        pre: tuple[np.ndarray, np.ndarray] | None,
        steps: np.ndarray | None = None,
        row_ids: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Actions and scores of the finite states ``good``, fail-safe.

        Returns ``(actions (n, 4), scores (n,), act_ok, score_ok)``; the reason of every row
        that is not ok goes into ``why`` (indexed through ``ok``, the rows of ``good``).
        """
        n = good.shape[0]
        est = self.estimator
        fused = getattr(est, "act_and_score", None)
        a = sc = None
        if pre is not None:
            a, sc = pre
        elif fused is not None:
            try:
                a, sc = fused(good)
            except Exception:  # redo it in two calls below, to say which one failed
                a = sc = None
        if a is None:
            try:
                a = self.bundle.act(good)
            except Exception as e:  # fail-safe: any failure of the policy stops the robot
                a = np.zeros((n, self.bundle.spec.action_dim))
                for i in _where(ok, np.arange(n)):
                    why[i] = f"policy error: {type(e).__name__}: {e}"
                act_failed = True
            else:
                act_failed = False
        else:
            act_failed = False
        act_ok = np.zeros(n, dtype=bool) if act_failed else np.isfinite(a).all(axis=1)
        if not act_failed and not act_ok.all():
            for i in _where(ok, np.flatnonzero(~act_ok)):
                why[i] = "policy gave a non-finite action"
        if est is None:
            return a, np.full(n, np.nan), act_ok, np.ones(n, dtype=bool)
        try:
            if sc is None:
                sc = self._score(good, steps, row_ids)
            sc = np.asarray(sc, dtype=np.float64).reshape(-1)
            if sc.shape != (n,):
                raise ValueError(f"estimator returned shape {sc.shape}, expected ({n},)")
        except Exception as e:  # fail-safe: an estimator that fails stops the robot
            for i in _where(ok, np.arange(n)):
                why[i] = why[i] or f"estimator error: {type(e).__name__}: {e}"
            return a, np.full(n, np.nan), act_ok, np.zeros(n, dtype=bool)
        score_ok = np.isfinite(sc)
        if not score_ok.all():
            for i in _where(ok, np.flatnonzero(~score_ok)):
                why[i] = why[i] or "non-finite uncertainty"
        return a, sc, act_ok, score_ok


_ROW0 = (0,)


def _reason(u: float, thr: Threshold, at: np.ndarray | None, i: int) -> str:
    """The reason of a threshold alarm: the score and the threshold it passed (at its step,
    for a time-varying threshold)."""
    if thr.varies and at is not None:
        t = int(at[i])
        return f"uncertainty {u:.4g} above threshold {float(thr.values_at([t])[0]):.4g} at step {t}"
    return f"uncertainty {u:.4g} above threshold {thr.value:.4g}"


def _where(ok: np.ndarray | None, idx: np.ndarray) -> list[int]:
    """Batch indices of rows ``idx`` of the finite sub-batch (``ok``: its batch indices)."""
    return (idx if ok is None else ok[idx]).tolist()


__all__ = ["EpisodeTrace", "Monitor"]
