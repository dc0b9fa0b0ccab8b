"""The runtime monitor: act, measure uncertainty, and stop to ask for help.

:class:`Monitor` wraps a bundle's policy, an uncertainty estimator and a threshold. At every
control step it returns the action, the uncertainty and whether to raise an alarm. It is
fail-safe: a state with NaN or inf, a policy or estimator that raises, or a non-finite
action or score gives ``alarm=True`` with the reason recorded. The robot is never told to go
on when the monitor cannot vouch for the step.

It works on any of aril's Fetch envs through the flat-state adapter
(:meth:`aril.envs.task_env.TaskEnv.flat_state`), one env (:meth:`Monitor.step`) or several in
lockstep (:meth:`Monitor.step_batch`, one network call for all of them).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from aril.uncertainty import Estimator, Threshold

if TYPE_CHECKING:
    from aril.fit import ModelBundle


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
    """Policy + uncertainty estimator + threshold, stepped once per control step.

    Args:
        bundle: the trained model; its main policy acts.
        estimator: scores each state; ``None`` monitors only for invalid states and actions
            (the uncertainty is then NaN and never alarms by itself).
        threshold: alarm when the score is above it; ``None`` never alarms on the score.

    An alarm means stop and hand over. The returned action of an alarming step is the
    policy's where it is finite and zero otherwise; do not execute it.
    """

    def __init__(
        self,
        bundle: ModelBundle,
        estimator: Estimator | None,
        threshold: Threshold | None = None,
    ) -> None:
        if threshold is not None and not isinstance(threshold, Threshold):
            raise TypeError(f"threshold must be a Threshold or None, got {type(threshold)}")
        self.bundle = bundle
        self.estimator = estimator
        self.threshold = threshold
        self.traces: list[EpisodeTrace] = [EpisodeTrace()]
        self._threshold_seen: list[bool] = [False]

    def reset(self, batch_size: int = 1) -> None:
        """Start new episodes on ``batch_size`` rows (envs stepped in lockstep)."""
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.traces = [EpisodeTrace() for _ in range(batch_size)]
        self._threshold_seen = [False] * batch_size

    def restart(self, row: int) -> EpisodeTrace:
        """End row ``row``'s episode: return its trace and start a fresh one in that row."""
        done = self.traces[row]
        self.traces[row] = EpisodeTrace()
        self._threshold_seen[row] = False
        return done

    @property
    def trace(self) -> EpisodeTrace:
        """The trace of row 0 (the single-env case)."""
        return self.traces[0]

    def step(self, state: np.ndarray) -> tuple[np.ndarray, float, bool]:
        """One control step of one env: ``(action (4,), uncertainty, alarm)``."""
        s = np.asarray(state, dtype=np.float64)
        a, u, alarm = self.step_batch(s.reshape(1, -1), rows=(0,))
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
        rows = list(range(b)) if rows is None else list(rows)
        if len(rows) != b:
            raise ValueError(f"got {b} states but {len(rows)} rows")
        actions = np.zeros((b, 4))
        u = np.full(b, np.nan)
        alarm = np.ones(b, dtype=bool)
        why: list[str | None] = [None] * b
        finite = np.isfinite(s).all(axis=1)
        for i in np.flatnonzero(~finite):
            bad = [self.bundle.state_layout[j] for j in np.flatnonzero(~np.isfinite(s[i]))]
            why[i] = f"non-finite state ({', '.join(bad[:4])}{', ...' if len(bad) > 4 else ''})"
        ok = np.flatnonzero(finite)
        if ok.size:
            good = s if ok.size == b else s[ok]
            act_ok = np.zeros(ok.size, dtype=bool)
            try:
                a = self.bundle.act(good)
                act_ok = np.isfinite(a).all(axis=1)
                actions[ok[act_ok]] = a[act_ok]
                for i in ok[~act_ok]:
                    why[i] = "policy gave a non-finite action"
            except Exception as e:  # fail-safe: any failure of the policy stops the robot
                for i in ok:
                    why[i] = f"policy error: {type(e).__name__}: {e}"
            score_ok = np.ones(ok.size, dtype=bool)
            if self.estimator is not None:
                try:
                    sc = np.asarray(self.estimator.score(good), dtype=np.float64).reshape(-1)
                    if sc.shape != (ok.size,):
                        raise ValueError(
                            f"estimator returned shape {sc.shape}, expected ({ok.size},)"
                        )
                    u[ok] = sc
                    score_ok = np.isfinite(sc)
                    for i in ok[~score_ok]:
                        why[i] = why[i] or "non-finite uncertainty"
                except Exception as e:  # fail-safe: an estimator that fails stops the robot
                    score_ok[:] = False
                    for i in ok:
                        why[i] = why[i] or f"estimator error: {type(e).__name__}: {e}"
            over = np.zeros(ok.size, dtype=bool)
            if self.threshold is not None and self.estimator is not None:
                over = score_ok & self.threshold.alarms(np.where(score_ok, u[ok], 0.0))
            alarm[ok] = ~act_ok | ~score_ok | over
            for j in np.flatnonzero(over):
                i, r = ok[j], rows[ok[j]]
                if why[i] is None and not self._threshold_seen[r]:
                    self._threshold_seen[r] = True
                    why[i] = f"uncertainty {u[i]:.4g} above threshold {self.threshold.value:.4g}"  # type: ignore[union-attr]
        for i, r in enumerate(rows):
            tr = self.traces[r]
            if why[i] is not None:
                tr.reasons.append((tr.steps, why[i]))  # type: ignore[arg-type]
            tr.uncertainty.append(float(u[i]))
            tr.alarms.append(bool(alarm[i]))
        return actions, u, alarm


__all__ = ["EpisodeTrace", "Monitor"]
