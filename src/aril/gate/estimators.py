"""Uncertainty estimators: one batched interface, a plain registry, train-set statistics.

Every estimator scores raw flat states: ``score(states (B, D)) -> (B,)``, higher meaning less
familiar. In every case the policy that *acts* is the bundle's main policy; ``mc_dropout``
and ``ensemble`` only score the states that policy visits, so that failure-prediction
comparisons between estimators are paired on the same episodes.

===============  ==============================================================================
name             score of a state ``s_t``
===============  ==============================================================================
``dae``          the DAE's denoising error ``sum_i (x_i - g(x)_i)^2`` on the normalised state
``dae_rollout``  Algorithm 2: imagine ``horizon`` steps with the bundle's own policy and
                 dynamics, average the DAE error over the imagined states
``mc_dropout``   std over K stochastic passes of a dropout-trained policy, averaged over the
                 4 action dimensions (DropoutDAgger's baseline; K=5, p=0.2 by default)
``ensemble``     variance of B bootstrap policies' actions, averaged over action dimensions
                 (EnsembleDAgger's baseline; B=5 by default)
``rnd``          random network distillation: the squared error of a predictor trained to
                 reproduce a fixed random network's embedding of the normalised training
                 states (FAIL-Detect's and FIPER's strong baseline)
``time_only``    the number of steps the episode has run before ``s_t`` (``t``): no network
                 at all. It is the baseline of failure prediction (an episode not solved by
                 step t is failing) and the fixed-step control of active learning
``random_step``  ``t - T``, where ``T`` is drawn afresh for every episode from a given list
                 of steps: the random-step control of active learning (``aril gates``)
===============  ==============================================================================

``time_only`` is *temporal*: its ``score(states, steps)`` takes the step index of each
state (:class:`aril.gate.monitor.Monitor` passes it; :func:`score_episode` scores a whole
episode in order). Without ``steps`` it scores every state as an episode's first (0).

Cost (numpy inference, one core, 60-demo ``pick_and_place`` bundle; ``score`` of 1 / 1000
states; ``aril bench`` times the whole monitor step): ``dae`` 10 us / 0.13 ms;
``dae_rollout`` T=5 81 us / 7 ms; ``mc_dropout`` K=5 27 us / 5 ms, K=20 41 us / 18 ms;
``ensemble`` B=5 21 us / 1.8 ms. The K passes and the B members are independent, so they run
as one batched call. A rollout's T steps depend on each other and cannot: at batch 1 each
imagined step is ~16 small numpy calls (3 policy and 5 dynamics layers), each costing a
fixed ~0.3-1.4 us whatever its size, which is why the rollout costs more than either
baseline there, though fewer multiplications than K=20 passes. At large batches the
multiplications dominate and it is cheaper than K=20 dropout passes.

Thresholds are in :mod:`aril.gate.thresholds`; gates (an estimator and a threshold built
together) in :mod:`aril.gate.uncertainty`.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from aril.settings import DEFAULT_HORIZON, params_key

if TYPE_CHECKING:
    from aril.learn.bundle import ModelBundle
    from aril.learn.inference import FastNets


class Estimator(Protocol):
    """Scores states: higher is less familiar.

    The built-in estimators also have ``act_and_score(states) -> (actions, scores)``: the
    bundle's actions (bit-identical to :meth:`aril.learn.bundle.ModelBundle.act`) and the scores in
    one pass, sharing the normalised state and, for ``dae_rollout``, the first imagined step's
    policy call. :class:`aril.gate.monitor.Monitor` uses it when an estimator has it; an estimator
    without it only needs :meth:`score`.
    """

    name: str
    """Registry name."""
    params: dict[str, Any]
    """The parameters it was made with (``make_estimator(name, bundle, **params)``)."""

    @property
    def key(self) -> str:
        """Name plus the parameters that change the score's distribution (train-set
        statistics are stored under it)."""
        ...

    def score(self, states: np.ndarray) -> np.ndarray:
        """Scores ``(B,)`` float64 of raw flat states ``(B, state_dim)``."""
        ...


class _RowScorer:
    """What the per-state estimators share: they score the bundle's work rows
    (:meth:`aril.learn.inference.FastNets.rows`), so that acting and scoring a state normalise it
    once."""

    name: str
    params: dict[str, Any]
    bundle: ModelBundle

    @property
    def key(self) -> str:
        """See :class:`Estimator`."""
        return params_key(self.name, self.params)

    def _score_rows(self, rows: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def score(self, states: np.ndarray) -> np.ndarray:
        """See :class:`Estimator`."""
        return self._score_rows(self.bundle.fast.rows(self.bundle.check_states(states)))

    def act_and_score(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """See :class:`Estimator`."""
        f = self.bundle.fast
        rows = f.rows(self.bundle.check_states(states))
        return f.env_actions(f.act_rows(rows)), self._score_rows(rows)


class _DaeError:
    """The DAE error of work rows, optionally on a noise-corrupted input.

    Shared by ``dae`` and ``dae_rollout`` so that a rollout of horizon 0 is exactly ``dae``.
    """

    def __init__(self, fast: FastNets, noise_std: float, seed: int) -> None:
        self.fast = fast
        self.noise_std = float(noise_std)
        if self.noise_std < 0:
            raise ValueError(f"noise_std must be >= 0, got {noise_std}")
        self.rng = np.random.default_rng(seed)

    def __call__(self, rows: np.ndarray) -> np.ndarray:
        return self.fast.dae_error_rows(rows, self.rng, self.noise_std)


class DaeScore(_RowScorer):
    """``dae``: the DAE error on the current state.

    Args:
        bundle: the trained bundle.
        noise_std: input noise at scoring time; default the config's ``dae_score_noise_std``
            (0: score the clean state, as the paper does).
        seed: seed of that noise.
    """

    name = "dae"

    def __init__(self, bundle: ModelBundle, noise_std: float | None = None, seed: int = 0):
        self.bundle = bundle
        noise = bundle.config.dae_score_noise_std if noise_std is None else noise_std
        self.params: dict[str, Any] = {"noise_std": float(noise)} if noise else {}
        self._err = _DaeError(bundle.fast, noise, seed)

    def _score_rows(self, rows: np.ndarray) -> np.ndarray:
        return self._err(rows).astype(np.float64)


class DaeRolloutScore:
    """``dae_rollout``: Algorithm 2, the mean DAE error along an imagined rollout.

    From each state the bundle's own policy (the one that acts) and dynamics model imagine
    ``horizon`` steps ahead (:meth:`aril.learn.inference.FastNets.rollout`); all states of the batch
    roll forward together, and the DAE then scores every imagined state of every row in one
    batched call (it does not feed back into the rollout).

    Which states are averaged: with ``include_current`` (default) ``s_t .. s_{t+T}``, T + 1
    states, so that ``horizon=0`` is exactly ``dae``. Without it ``s_{t+1} .. s_{t+T}``, only
    imagined states (``horizon=0`` then falls back to ``dae``). Algorithm 2 as printed
    averages ``s_t .. s_{t+T-1}``, which never scores the last state it imagines; we score it.

    Args:
        bundle: the trained bundle.
        horizon: imagined steps T (Table 3 uses 5).
        include_current: include the current, real state in the average.
        noise_std, seed: DAE scoring noise, as for :class:`DaeScore`.
    """

    name = "dae_rollout"

    def __init__(
        self,
        bundle: ModelBundle,
        horizon: int = DEFAULT_HORIZON,
        include_current: bool = True,
        noise_std: float | None = None,
        seed: int = 0,
    ) -> None:
        if not isinstance(horizon, int | np.integer) or isinstance(horizon, bool) or horizon < 0:
            raise ValueError(f"horizon must be an integer >= 0, got {horizon!r}")
        if horizon > 0 and bundle.dynamics is None:
            # Not at the top: aril.learn.inference loads torch, which importing this module (and
            # aril.gate.monitor, aril.loop.evaluate) does not; with a bundle in hand it is loaded
            # anyway.
            from aril.learn.inference import NO_DYNAMICS

            raise ValueError(NO_DYNAMICS)
        self.bundle = bundle
        self.horizon = int(horizon)
        self.include_current = bool(include_current)
        noise = bundle.config.dae_score_noise_std if noise_std is None else noise_std
        self.params: dict[str, Any] = {"horizon": self.horizon}
        if not self.include_current:
            self.params["include_current"] = False
        if noise:
            self.params["noise_std"] = float(noise)
        self._err = _DaeError(bundle.fast, noise, seed)

    @property
    def key(self) -> str:
        """See :class:`Estimator`."""
        return params_key(self.name, self.params)

    def _run(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = self.bundle.check_states(states)
        f = self.bundle.fast
        b, T = s.shape[0], self.horizon
        x = f.rollout(s, T)
        if T == 0:
            f.act_rows(x[0])  # the monitor's action; a rollout of 0 steps does not need it
        skip = 0 if (T == 0 or self.include_current) else 1
        scored = x[skip:].reshape(-1, f.width)
        err = self._err(scored).reshape(T + 1 - skip, b)
        # float64 accumulation over the imagined steps, in step order.
        return x[0], err.sum(axis=0, dtype=np.float64) / (T + 1 - skip)

    def score(self, states: np.ndarray) -> np.ndarray:
        """See :class:`Estimator`."""
        return self._run(states)[1]

    def act_and_score(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """See :class:`Estimator`: the action is the first imagined step's."""
        first, u = self._run(states)
        f = self.bundle.fast
        return f.env_actions(f.action_part(first)), u


class McDropoutScore(_RowScorer):
    """``mc_dropout``: spread of K stochastic passes of the dropout-trained baseline policy.

    The K passes run as one batched call (the first layer, the same for every pass, once).
    The score is the (population) std over passes, averaged over the 4 action dimensions.

    Args:
        bundle: a bundle with a ``mc_dropout`` policy.
        passes: K; default the config's ``mc_dropout_passes`` (5, as the authors' baseline).
        seed: seed of the dropout masks.
    """

    name = "mc_dropout"

    def __init__(self, bundle: ModelBundle, passes: int | None = None, seed: int = 0) -> None:
        _require(bundle, "mc_dropout")
        k = bundle.config.mc_dropout_passes if passes is None else passes
        if not isinstance(k, int | np.integer) or isinstance(k, bool) or k < 2:
            raise ValueError(f"passes must be an integer >= 2, got {k!r}")
        self.bundle = bundle
        self.passes = int(k)
        self.params: dict[str, Any] = {"passes": self.passes}
        self.rng = np.random.default_rng(seed)

    def _score_rows(self, rows: np.ndarray) -> np.ndarray:
        f = self.bundle.fast
        a = f.mc_dropout.sample(f.state_part(rows), self.passes, self.rng)  # type: ignore[union-attr]
        return _spread(a, std=True)


class EnsembleScore(_RowScorer):
    """``ensemble``: variance of the bootstrap ensemble's actions, averaged over dimensions."""

    name = "ensemble"

    def __init__(self, bundle: ModelBundle) -> None:
        _require(bundle, "ensemble")
        self.bundle = bundle
        self.params: dict[str, Any] = {}

    def _score_rows(self, rows: np.ndarray) -> np.ndarray:
        f = self.bundle.fast
        a = f.ensemble.forward(f.state_part(rows))  # type: ignore[union-attr]
        return _spread(a, std=False)


class RndScore(_RowScorer):
    """``rnd``: RND's squared prediction error on the normalised state.

    Deterministic, like ``dae``; it needs the bundle's RND network
    (:attr:`aril.learn.config.TrainConfig.train_rnd`).
    """

    name = "rnd"

    def __init__(self, bundle: ModelBundle) -> None:
        _require(bundle, "rnd")
        self.bundle = bundle
        self.params: dict[str, Any] = {}

    def _score_rows(self, rows: np.ndarray) -> np.ndarray:
        return self.bundle.fast.rnd_error_rows(rows)


class StepScore:
    """``time_only``: the step index ``t`` of the state in its episode (0 for the first).

    It needs no network. With the ``at_step`` rule it alarms at the state reached after
    ``t`` steps, whatever the state; with a rule calibrated on successful rollouts it
    alarms when an episode runs longer than the successes did.
    """

    name = "time_only"
    temporal = True
    """Its score depends on the step index, which the caller passes (see :func:`is_temporal`)."""

    def __init__(self, bundle: ModelBundle) -> None:
        self.bundle = bundle
        self.params: dict[str, Any] = {}

    @property
    def key(self) -> str:
        """See :class:`Estimator`."""
        return params_key(self.name, self.params)

    def score(self, states: np.ndarray, steps: np.ndarray | None = None) -> np.ndarray:
        """The step index of each state ``(B,)``; ``steps=None`` scores them all 0."""
        s = self.bundle.check_states(states)
        if steps is None:
            return np.zeros(s.shape[0])
        t = np.asarray(steps, dtype=np.float64).reshape(-1)
        if t.shape != (s.shape[0],):
            raise ValueError(f"got {s.shape[0]} states but {t.shape[0]} step indices")
        return t.copy()


class RandomStepScore:
    """``random_step``: a takeover step drawn at random for each episode, with no network.

    The random-step control of ``aril gates``: at the start of every episode (the
    :class:`aril.gate.monitor.Monitor` calls :meth:`new_episode`) a step ``T`` is drawn uniformly
    from ``steps`` (an empirical distribution, e.g. the takeover steps another gate produced),
    and the score of the state after ``t`` steps is ``t - T``. With the ``at_step`` rule at
    ``t=0`` it alarms exactly at step ``T``; an episode that ends earlier gets no alarm.

    Each bundle gets its own stream, seeded by ``seed`` and the bundle's number of training
    states, so that the fresh estimator of every retrain draws new steps instead of
    replaying the first round's.

    With ``rate`` < 1 only that share of episodes is taken over at all: each episode first
    draws whether it is (probability ``rate``), and an episode that is not gets no alarm.
    This matches another gate's alarm rate as well as its takeover steps.

    Args:
        bundle: the trained bundle (only its state size and training-set size are used).
        steps: the values to draw from (integers >= 0; repeats weight a value); default
            ``(0,)``, every episode taken over at its first state.
        seed: seed of the draws.
        rate: the probability that an episode is taken over, in (0, 1]; default 1 (every
            episode, and no draw for it, so the steps drawn are those of a gate without it).
    """

    name = "random_step"
    temporal = True
    """It scores step indices (see :func:`is_temporal`)."""
    episodic = True
    """It draws once per episode and needs each state's row (see :func:`is_episodic`)."""

    NEVER = 2**40
    """The step drawn for an episode that is not taken over: no episode gets that far."""

    def __init__(
        self,
        bundle: ModelBundle,
        steps: list[int] | tuple[int, ...] = (0,),
        seed: int = 0,
        rate: float = 1.0,
    ) -> None:
        vals = list(steps) if isinstance(steps, list | tuple | np.ndarray) else None
        if not vals or not all(
            isinstance(v, int | np.integer) and not isinstance(v, bool) and v >= 0 for v in vals
        ):
            raise ValueError(f"random_step needs a non-empty list of steps >= 0, got {steps!r}")
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"random_step seed must be an integer >= 0, got {seed!r}")
        if isinstance(rate, bool) or not isinstance(rate, int | float) or not 0 < rate <= 1:
            raise ValueError(f"random_step rate must be in (0, 1], got {rate!r}")
        self.bundle = bundle
        self.steps = np.asarray(vals, dtype=np.int64)
        self.rate = float(rate)
        self.params: dict[str, Any] = {"steps": [int(v) for v in vals], "seed": int(seed)}
        if self.rate < 1:
            self.params["rate"] = self.rate
        self.rng = np.random.default_rng([int(seed), int(bundle.train_states.shape[0])])
        self.draws: dict[int, int] = {}
        """The step drawn for each row's current episode."""

    @property
    def key(self) -> str:
        """See :class:`Estimator`."""
        return params_key(self.name, self.params)

    def new_episode(self, row: int = 0) -> int:
        """Draw the takeover step of row ``row``'s new episode (:attr:`NEVER` if it is not
        taken over), and return it."""
        if self.rate < 1 and self.rng.random() >= self.rate:
            t = self.NEVER
        else:
            t = int(self.steps[self.rng.integers(self.steps.size)])
        self.draws[int(row)] = t
        return t

    def score(
        self,
        states: np.ndarray,
        steps: np.ndarray | None = None,
        rows: np.ndarray | None = None,
    ) -> np.ndarray:
        """``t - T`` per state: its step index ``t`` (0 without ``steps``) less its row's
        drawn step ``T`` (row 0 without ``rows``; a row with no episode started draws one)."""
        s = self.bundle.check_states(states)
        b = s.shape[0]
        t = np.zeros(b) if steps is None else np.asarray(steps, dtype=np.float64).reshape(-1)
        r = np.zeros(b, dtype=np.int64) if rows is None else np.asarray(rows).reshape(-1)
        if t.shape != (b,) or r.shape != (b,):
            raise ValueError(f"got {b} states but {t.size} step indices and {r.size} rows")
        drawn = [
            self.draws[int(i)] if int(i) in self.draws else self.new_episode(int(i)) for i in r
        ]
        return t - np.asarray(drawn, dtype=np.float64)


class HazardStepScore(RandomStepScore):
    """``hazard_step``: a takeover drawn step by step with another gate's empirical hazard.

    The hazard-matched control of ``aril gates``. ``hazard[t]`` is the probability that a
    source gate alarmed on the state after ``t`` steps, given that its attempt was still
    running with no alarm by then (alarms over attempts at risk: an attempt that ended,
    solved or out of time, after ``e`` steps was at risk at steps ``0 .. e - 1``). At the
    start of every episode the takeover step ``T`` is drawn from that discrete-time hazard
    (step 0 alarms with probability ``hazard[0]``, else step 1 with ``hazard[1]``, ...; past
    the list, never), so that each step of an episode is taken over with the source's
    per-step probability whatever the policy does. The realised takeover steps and rate then
    follow the source's wherever the two policies' episodes run equally long; the record
    holds both. The score and the rule are :class:`RandomStepScore`'s (``at_step`` at t=0).

    Args:
        bundle: the trained bundle (only its state size and training-set size are used).
        hazard: per-step probabilities in [0, 1] (non-empty).
        seed: seed of the draws.
    """

    name = "hazard_step"

    def __init__(
        self, bundle: ModelBundle, hazard: list[float] | tuple[float, ...] = (1.0,), seed: int = 0
    ) -> None:
        vals = list(hazard) if isinstance(hazard, list | tuple | np.ndarray) else None
        if not vals or not all(
            isinstance(v, int | float) and not isinstance(v, bool) and 0.0 <= v <= 1.0 for v in vals
        ):
            raise ValueError(
                f"hazard_step needs a non-empty list of probabilities in [0, 1], got {hazard!r}"
            )
        super().__init__(bundle, [0], seed)
        self.hazard = np.asarray(vals, dtype=np.float64)
        self.params = {"hazard": [float(v) for v in vals], "seed": int(seed)}

    def new_episode(self, row: int = 0) -> int:
        """Draw row ``row``'s takeover step from the hazard (:attr:`NEVER` past its end)."""
        u = self.rng.random(self.hazard.size)
        hit = np.flatnonzero(u < self.hazard)
        t = int(hit[0]) if hit.size else self.NEVER
        self.draws[int(row)] = t
        return t


def empirical_hazard(attempts: list[tuple[int, str]]) -> list[float]:
    """The per-step alarm hazard of a loop's attempts: ``(steps, outcome)`` each, outcome
    ``"alarm"`` (taken over on the state after ``steps`` steps, whether or not the expert's
    demonstration then succeeded), ``"solved"`` or ``"failed"`` (ended after ``steps``
    steps with no alarm). ``hazard[t]`` = alarms at step ``t`` / attempts at risk at ``t``,
    for ``t`` up to the last alarm step; empty if no attempt alarmed."""
    alarm_t = [int(s) for s, o in attempts if o == "alarm"]
    if not alarm_t:
        return []
    horizon = max(alarm_t) + 1
    alarms_at = np.bincount(alarm_t, minlength=horizon)[:horizon]
    # At risk at t: alarmed at t' >= t, or ended after e > t steps with no alarm.
    risk = np.zeros(horizon)
    for s, o in attempts:
        last = int(s) if o == "alarm" else int(s) - 1
        risk[: min(horizon, last + 1)] += 1
    return [float(a / r) if r else 0.0 for a, r in zip(alarms_at, risk, strict=True)]


def is_episodic(estimator: Estimator | None) -> bool:
    """Whether ``estimator`` draws once per episode: it has ``new_episode(row)`` and its
    ``score(states, steps, rows)`` takes each state's row."""
    return bool(getattr(estimator, "episodic", False))


def is_temporal(estimator: Estimator | None) -> bool:
    """Whether ``estimator.score`` takes each state's step index (``score(states, steps)``)."""
    return bool(getattr(estimator, "temporal", False))


def score_episode(estimator: Estimator, states: np.ndarray) -> np.ndarray:
    """Scores of one episode's states, in order: a temporal estimator gets steps 0, 1, ..."""
    s = np.asarray(states)
    if is_temporal(estimator):
        return np.asarray(estimator.score(s, np.arange(s.shape[0])), dtype=np.float64)  # type: ignore[call-arg]
    return np.asarray(estimator.score(s), dtype=np.float64)


def _spread(a: np.ndarray, std: bool) -> np.ndarray:
    """Population variance (``std``: standard deviation) over axis 0 of ``a`` ``(K, B, A)``,
    averaged over the last axis: ``(B,)`` float64.

    The same two passes as ``np.var`` (mean, then mean squared deviation), written as small
    matrix products: at batch 1 ``np.var`` / ``np.mean`` cost ~10 us of Python each.
    """
    k, b, n = a.shape
    flat = a.reshape(k, b * n)
    w = np.full(k, 1.0 / k, dtype=a.dtype)
    d = flat - w.dot(flat)
    np.multiply(d, d, out=d)
    v = w.dot(d)
    if std:
        np.sqrt(v, out=v)
    return v.reshape(b, n).dot(np.full(n, 1.0 / n, dtype=a.dtype)).astype(np.float64)


def _require(bundle: ModelBundle, net: str) -> None:
    if getattr(bundle, net) is None:
        raise ValueError(
            f"the model bundle has no {net} network; train it with --set train_{net}=true "
            f"(TrainConfig.train_{net}) or add it with aril.gate.fitting.train_baselines(bundle)"
        )


ESTIMATORS: dict[str, Callable[..., Estimator]] = {
    "dae": DaeScore,
    "dae_rollout": DaeRolloutScore,
    "mc_dropout": McDropoutScore,
    "ensemble": EnsembleScore,
    "rnd": RndScore,
    "time_only": StepScore,
    "random_step": RandomStepScore,
    "hazard_step": HazardStepScore,
}
"""Estimator constructors by name: ``ctor(bundle, **params)``."""


def make_estimator(name: str, bundle: ModelBundle, **params: Any) -> Estimator:
    """Build estimator ``name`` on ``bundle``.

    Raises:
        ValueError: unknown name (the message lists the valid ones), a parameter the
            estimator does not take, or a bundle without the network it needs.
    """
    try:
        ctor = ESTIMATORS[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown estimator {name!r}; valid estimators: {', '.join(ESTIMATORS)}"
        ) from None
    _call_checked("estimator", name, ctor, 1, params)
    return ctor(bundle, **params)


# --- train-set statistics --------------------------------------------------------------------

STATS_CHUNK = 4096
"""Rows scored per call when computing train-set statistics (bounds the buffers)."""

STANDARD_ESTIMATORS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("dae", {}),
    ("dae_rollout", {"horizon": 5}),
    ("mc_dropout", {}),
    ("ensemble", {}),
    ("rnd", {}),
)
"""Estimators whose train-set statistics :func:`aril.gate.fitting.fit` records in every bundle (the
baselines only when trained). Others are computed on first use and cached in the bundle."""


def score_all(estimator: Estimator, states: np.ndarray, chunk: int = STATS_CHUNK) -> np.ndarray:
    """Score many states in chunks of ``chunk`` rows."""
    s = np.asarray(states)
    return np.concatenate(
        [estimator.score(s[i : i + chunk]) for i in range(0, len(s), chunk)] or [np.zeros(0)]
    )


def train_score_stats(bundle: ModelBundle, estimator: Estimator) -> dict[str, float]:
    """Statistics of ``estimator``'s score on the bundle's training states (cached).

    A fresh estimator with the same parameters and seed 0 computes them, so the statistics
    do not depend on what the given estimator scored before.

    Returns:
        ``{"mean", "std", "median", "q95", "max", "n"}``.
    """
    key = estimator.key
    if key not in bundle.score_stats:
        fresh = make_estimator(estimator.name, bundle, **estimator.params)
        u = score_all(fresh, bundle.train_states)
        bundle.score_stats[key] = {
            "mean": float(u.mean()),
            "std": float(u.std()),
            "median": float(np.median(u)),
            "q95": float(np.quantile(u, 0.95)),
            "max": float(u.max()),
            "n": int(u.size),
        }
    return bundle.score_stats[key]


def record_train_stats(bundle: ModelBundle) -> None:
    """Compute the train-set statistics of :data:`STANDARD_ESTIMATORS` into the bundle."""
    for name, params in STANDARD_ESTIMATORS:
        if name in ("mc_dropout", "ensemble", "rnd") and getattr(bundle, name) is None:
            continue
        if name == "dae_rollout" and bundle.dynamics is None:
            continue
        train_score_stats(bundle, make_estimator(name, bundle, **params))


def _call_checked(kind: str, name: str, fn: Callable[..., Any], skip: int, params: dict):
    accepted = [
        p.name
        for p in list(inspect.signature(fn).parameters.values())[skip:]
        if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
    ]
    bad = sorted(set(params) - set(accepted))
    if bad:
        raise ValueError(
            f"{kind} {name!r} takes no parameter {', '.join(bad)}; it takes "
            f"{', '.join(accepted) or 'none'}"
        )
    return accepted


__all__ = [
    "ESTIMATORS",
    "STANDARD_ESTIMATORS",
    "DaeRolloutScore",
    "DaeScore",
    "EnsembleScore",
    "Estimator",
    "HazardStepScore",
    "McDropoutScore",
    "RandomStepScore",
    "RndScore",
    "StepScore",
    "empirical_hazard",
    "is_episodic",
    "is_temporal",
    "make_estimator",
    "record_train_stats",
    "score_all",
    "score_episode",
    "train_score_stats",
]
