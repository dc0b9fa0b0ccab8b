"""Training: the loops of every network, :func:`fit`, :func:`train_baselines`, and the
dynamics model's k-step error.

:func:`fit` turns a :class:`~aril.data.demos.DemoDataset` into a
:class:`~aril.learn.bundle.ModelBundle` (policy, dynamics, DAE, normalisers, optional
baselines); :func:`aril.gate.fitting.fit`, the one users call, adds train-set score statistics.
Training is seeded and bitwise deterministic on CPU: every network trains under its own
``torch.random.fork_rng`` seeded from ``config.seed`` and the network's name, single-threaded.

Speed. One retrain at the paper's sizes on 6000 ``pick_and_place`` transitions takes under
3 s on one core, the train-set statistics included (``aril bench``: ``retrain_s``; budgets in
:class:`~aril.learn.config.TrainConfig` are in gradient steps, so the cost does not grow with the
dataset; the first fit in a process pays a little more for torch's warm-up).
:func:`fit` sets torch to one thread for its duration and restores the caller's setting
afterwards (``threads=None`` leaves it alone): on this 2-core machine experiments run one job
per core, and small-matrix training gains little from a second thread anyway. Inference is
numpy (:class:`~aril.learn.inference.FastNets`), not torch. The loops gather rows with
``index_select``, step Adam without an optimiser (:mod:`aril.learn.fast_adam`) and, for the
policy, the DAE and the dynamics model, run forward and backward without autograd
(:mod:`aril.learn.fast_mlp`); all bit-identical (``aril bench``: ``training_floor_ratio``, time over
GEMM floor).
"""

from __future__ import annotations

import contextlib
import copy
import math
import time
import zlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from aril.data.demos import DemoDataset
from aril.data.holdout import baseline_rows
from aril.learn import fast_mlp, warm
from aril.learn.actions import to_unit
from aril.learn.bundle import BASELINES, ModelBundle, Normalizer
from aril.learn.config import TrainConfig
from aril.learn.dynamics_eval import dynamics_error  # re-exported: it lived here
from aril.learn.fast_adam import AdamStep
from aril.learn.nets import (
    DenoisingAutoencoder,
    Dynamics,
    Policy,
    PolicyEnsemble,
    RandomDistillation,
)
from aril.tasks import get_task

# --- training loops --------------------------------------------------------------------------


def net_seed(seed: int, name: str) -> int:
    """The seed of network ``name`` under training seed ``seed`` (independent streams)."""
    ss = np.random.SeedSequence([int(seed), zlib.crc32(name.encode())])
    return int(ss.generate_state(1, dtype=np.uint64)[0] % (2**63 - 1))


@contextlib.contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """Run with ``torch.set_num_threads(n)``, restoring the previous count (``None``: as is)."""
    if n is None:
        yield
        return
    prev = torch.get_num_threads()
    torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(prev)


class _Progress:
    """One tqdm bar (on stderr) across all the networks of a fit; a no-op when disabled."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.bar = None
        if enabled:
            self.bar = tqdm(
                total=total, desc="train", unit="step", dynamic_ncols=True, mininterval=0.5
            )

    def stage(self, name: str) -> None:
        if self.bar is not None:
            self.bar.set_description(f"train {name}")

    def update(self, n: int) -> None:
        if self.bar is not None:
            self.bar.update(n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _batches(n: int, batch: int, steps: int, gen: torch.Generator) -> Iterator[torch.Tensor]:
    """``steps`` minibatches of row indices, walking through fresh permutations (epochs)."""
    b = min(batch, n)
    perm = torch.randperm(n, generator=gen)
    pos = 0
    for _ in range(steps):
        if pos + b > n:
            perm = torch.randperm(n, generator=gen)
            pos = 0
        yield perm[pos : pos + b]
        pos += b


def _bootstrap_batches(
    n: int, members: int, batch: int, steps: int, gen: torch.Generator
) -> Iterator[torch.Tensor]:
    """``steps`` stacked minibatches ``(members, B)``: member ``k`` walks through its own
    bootstrap resample of the ``n`` rows (drawn here, before any batch)."""
    boot = torch.randint(n, (members, n), generator=gen)
    streams = [_batches(n, batch, steps, gen) for _ in range(members)]
    return (
        torch.stack([boot[k, p] for k, p in enumerate(parts)])
        for parts in zip(*streams, strict=True)
    )


_Net = TypeVar("_Net", bound=nn.Module)

_Batch = Callable[[torch.Tensor, torch.Generator], tuple[tuple[torch.Tensor, ...], torch.Tensor]]
"""``batch(i, gen)``: a squared-error network's inputs and target for the rows ``i``."""


@dataclass(frozen=True)
class _SquaredLoss:
    """The ``loss`` of :func:`_train` of a squared-error network: called, its
    :func:`aril.learn.fast_mlp.mean_squared` on ``batch`` with autograd; :func:`_train` steps such a
    loss without autograd where :class:`aril.learn.fast_mlp.MlpStep` can, with the same weights bit
    for bit."""

    batch: _Batch
    per_row: bool

    def __call__(self, net: nn.Module, i: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        args, target = self.batch(i, gen)
        return fast_mlp.mean_squared(net(*args) - target, self.per_row)


def _train(
    name: str,
    config: TrainConfig,
    build: Callable[[], _Net],
    loss: Callable[[_Net, torch.Tensor, torch.Generator], torch.Tensor],
    rows: int,
    budget: str,
    progress: _Progress | None,
    bootstrap: int = 0,
) -> tuple[_Net, dict[str, float]]:
    """Train one network with Adam: the loop of every ``train_*`` function.

    The random draws, in order, are what make a network's weights a function of
    ``config.seed``, ``name`` and the data alone: under a forked global torch RNG seeded
    ``net_seed(config.seed, name)``, ``build()`` initialises the network (dropout layers draw
    from the same stream in training); then a generator seeded ``name + "/batches"`` draws
    the bootstrap resamples (if any), and in the loop each minibatch before its ``loss``
    (which may draw noise from the same generator).

    Args:
        name: the network's seed-stream name.
        config: seed and budgets.
        build: makes the untrained network.
        loss: ``loss(net, i, gen)``, the scalar loss of the rows ``i`` (``(B,)`` indices,
            ``(M, B)`` with ``bootstrap``); a :class:`_SquaredLoss` steps without autograd
            where it can.
        rows: number of training rows.
        budget: whose :class:`~aril.learn.config.TrainConfig` fields (``<budget>_batch``,
            ``_steps``, ``_lr``, ``_lr_decay``) set the optimisation: ``"policy"`` (also
            the baselines), ``"dynamics"`` or ``"dae"``.
        progress: shared progress bar.
        bootstrap: if > 0, the network is a stack of this many members, each trained on its
            own bootstrap resample of the rows.

    Returns:
        The trained network (in eval mode) and its loss statistics.
    """
    batch, steps, lr, lr_decay = (
        getattr(config, f"{budget}_{f}") for f in ("batch", "steps", "lr", "lr_decay")
    )
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(net_seed(config.seed, name))
        net = build()
        gen = torch.Generator().manual_seed(net_seed(config.seed, name + "/batches"))
        index_stream = (
            _bootstrap_batches(rows, bootstrap, batch, steps, gen)
            if bootstrap
            else _batches(rows, batch, steps, gen)
        )
        adam = AdamStep(net.parameters(), lr)
        net.train()
        squared = loss if isinstance(loss, _SquaredLoss) and fast_mlp.ENABLED else None
        manual = fast_mlp.MlpStep.of(net) if squared is not None else None
        tail = max(1, steps // 20)
        recent: list[float] = []
        first = math.nan
        chunk = max(1, steps // 50)
        for step, idx in enumerate(index_stream):
            if lr_decay:
                adam.lr = lr * 0.5 * (1.0 + math.cos(math.pi * step / steps))
            read = step == 0 or step >= steps - tail  # the loss statistics' steps
            value: torch.Tensor | None
            if manual is not None and squared is not None:  # both or neither
                args, target = squared.batch(idx, gen)
                pred = manual.forward(args[0] if len(args) == 1 else torch.cat(args, dim=-1))
                value, grad = fast_mlp.squared_error(pred, target, squared.per_row, value=read)
                adam.step(manual.backward(grad))  # no .grad set, none to clear
            else:
                adam.zero_grad()
                value = loss(net, idx, gen)
                value.backward()
                adam.step()
            if read and value is not None:
                if step == 0:
                    first = float(value.detach())
                if step >= steps - tail:
                    recent.append(float(value.detach()))
            if progress is not None and (step + 1) % chunk == 0:
                progress.update(chunk)
        if progress is not None:
            progress.update(steps % chunk)
        net.eval()
    return net, {"first_loss": first, "final_loss": float(np.mean(recent)), "steps": steps}


def _start(init: _Net | None, fresh: Callable[[], _Net]) -> Callable[[], _Net]:
    """The ``build`` of :func:`_train`: a fresh network, or a copy of ``init`` (warm start).

    A warm start still calls ``fresh()``, so that it draws the same initialisation from the
    network's seed stream as a cold one would, and the generator state that follows (the
    minibatches) is the same either way.
    """
    if init is None:
        return fresh

    def build() -> _Net:
        fresh()
        out = copy.deepcopy(init)
        out.train()
        return out

    return build


def _tensor(x: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))


def _rows(x: torch.Tensor, i: torch.Tensor) -> torch.Tensor:
    """``x[i]`` (1-D ``i``): the same rows, at a fraction of advanced indexing's cost."""
    return torch.index_select(x, 0, i)


def _input_noise(config: TrainConfig, name: str) -> Callable[[torch.Tensor], torch.Tensor]:
    """The training-time input corruption of a policy (identity when the config has none),
    drawn from its own seeded stream so that training stays deterministic."""
    std = config.policy_input_noise
    if std == 0:
        return lambda x: x
    gen = torch.Generator().manual_seed(net_seed(config.seed, name + "/input-noise"))
    return lambda x: x + fast_mlp.scaled_normal(x.shape, std, gen)


def train_policy(
    states_n: np.ndarray,
    actions: np.ndarray,
    config: TrainConfig,
    name: str = "policy",
    dropout: float = 0.0,
    progress: _Progress | None = None,
    init: Policy | None = None,
) -> tuple[Policy, dict[str, float]]:
    """Behavioural cloning: minimise the squared action error on normalised states.

    Args:
        states_n: normalised states ``(N, D)``.
        actions: expert actions ``(N, 4)``.
        config: sizes, budget and seed.
        name: seed stream name (the MC-dropout baseline uses its own).
        dropout: dropout probability (the MC-dropout baseline).
        progress: shared progress bar.
        init: start from this network (a warm start) instead of a fresh one.
    """
    x, y = _tensor(states_n), _tensor(actions)
    noisy = _input_noise(config, name)

    def batch(i: torch.Tensor, gen: torch.Generator) -> tuple[tuple[torch.Tensor], torch.Tensor]:
        return (noisy(_rows(x, i)),), _rows(y, i)

    return _train(
        name,
        config,
        _start(
            init,
            lambda: Policy(
                x.shape[1], config.policy_hidden, y.shape[1], config.activation, dropout
            ),
        ),
        _SquaredLoss(batch, per_row=False),
        len(x),
        "policy",
        progress,
    )


def train_ensemble(
    states_n: np.ndarray,
    actions: np.ndarray,
    config: TrainConfig,
    progress: _Progress | None = None,
    init: PolicyEnsemble | None = None,
) -> tuple[PolicyEnsemble, dict[str, float]]:
    """``config.ensemble_size`` policies, each on its own bootstrap resample of the rows.

    The members train together as one stacked network (one optimiser step updates all of
    them; their losses are independent, so this equals training them one by one).
    """
    m = config.ensemble_size
    x, y = _tensor(states_n), _tensor(actions)
    noisy = _input_noise(config, "ensemble")

    def loss(net: PolicyEnsemble, i: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        # Sum over members of each member's mean loss: independent gradients per member.
        return torch.mean((net(noisy(x[i])) - y[i]) ** 2, dim=(1, 2)).sum()

    return _train(
        "ensemble",
        config,
        _start(
            init,
            lambda: PolicyEnsemble(
                m, x.shape[1], config.policy_hidden, y.shape[1], config.activation
            ),
        ),
        loss,
        len(x),
        "policy",
        progress,
        bootstrap=m,
    )


def train_dynamics(
    states_n: np.ndarray,
    actions: np.ndarray,
    deltas_n: np.ndarray,
    config: TrainConfig,
    progress: _Progress | None = None,
    init: Dynamics | None = None,
) -> tuple[Dynamics, dict[str, float]]:
    """Fit the normalised one-step difference of the non-goal state.

    Args:
        states_n: normalised non-goal states ``(N, D - 3)``.
        actions: actions ``(N, 4)``.
        deltas_n: normalised ``next - state`` of the same rows ``(N, D - 3)``; each row pairs
            a state with its own successor inside one trajectory.
        config: sizes, budget and seed.
        progress: shared progress bar.
    """
    x, a, y = _tensor(states_n), _tensor(actions), _tensor(deltas_n)

    def batch(
        i: torch.Tensor, gen: torch.Generator
    ) -> tuple[tuple[torch.Tensor, torch.Tensor], torch.Tensor]:
        return (_rows(x, i), _rows(a, i)), _rows(y, i)

    return _train(
        "dynamics",
        config,
        _start(
            init,
            lambda: Dynamics(x.shape[1], config.dynamics_hidden, a.shape[1], config.activation),
        ),
        _SquaredLoss(batch, per_row=False),
        len(x),
        "dynamics",
        progress,
    )


def train_dae(
    states_n: np.ndarray,
    config: TrainConfig,
    progress: _Progress | None = None,
    init: DenoisingAutoencoder | None = None,
) -> tuple[DenoisingAutoencoder, dict[str, float]]:
    """Train the DAE to map ``x + N(0, sigma^2)`` back to the clean normalised ``x``."""
    x = _tensor(states_n)
    sigma = config.dae_noise_std

    def batch(i: torch.Tensor, gen: torch.Generator) -> tuple[tuple[torch.Tensor], torch.Tensor]:
        clean = _rows(x, i)
        return (clean + fast_mlp.scaled_normal(clean.shape, sigma, gen),), clean

    return _train(
        "dae",
        config,
        _start(
            init,
            lambda: DenoisingAutoencoder(x.shape[1], config.dae_hidden, config.dae_activation),
        ),
        # Mean over rows of the paper's per-state error sum_i (x_i - g(x~)_i)^2.
        _SquaredLoss(batch, per_row=True),
        len(x),
        "dae",
        progress,
    )


def train_rnd(
    states_n: np.ndarray,
    config: TrainConfig,
    progress: _Progress | None = None,
) -> tuple[RandomDistillation, dict[str, float]]:
    """Random network distillation: fit the predictor to the fixed random target's
    embedding of the normalised training states (mean over rows of the squared error).

    The target is drawn first from the ``"rnd"`` seed stream and never trains; the
    predictor is drawn right after it from the same stream.
    """
    x = _tensor(states_n)

    def loss(net: RandomDistillation, i: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        return torch.mean(net(_rows(x, i)))

    return _train(
        "rnd",
        config,
        lambda: RandomDistillation(
            x.shape[1], config.rnd_hidden, config.rnd_out, config.activation
        ),
        loss,
        len(x),
        "rnd",
        progress,
    )


def _baseline_steps(config: TrainConfig, kind: str) -> int:
    """Gradient steps of one baseline network (for the progress bar)."""
    return config.rnd_steps if kind == "rnd" else config.policy_steps


# --- fit -------------------------------------------------------------------------------------


def fit(
    dataset: DemoDataset,
    config: TrainConfig | None = None,
    progress: bool = False,
    threads: int | None = 1,
    only_successful: bool = True,
    with_dynamics: bool = True,
    init: ModelBundle | None = None,
) -> ModelBundle:
    """Train policy, dynamics and DAE (and any baselines the config asks for).

    Args:
        dataset: demonstrations of one task.
        config: hyperparameters; default :meth:`~aril.learn.config.TrainConfig.for_task`.
        progress: show one progress bar on stderr.
        threads: torch threads during training (restored afterwards); ``None`` leaves the
            caller's setting.
        only_successful: train on successful trajectories only (a failed expert demo is not
            a demonstration of the task).
        with_dynamics: also train the dynamics model. Only imagined rollouts
            (``dae_rollout``) use it, and every network draws from its own seed stream, so
            leaving it out changes no weight of the others; it only saves its training time.
        init: the previous round's bundle of a learning loop. If the config's
            ``warm_start_fraction`` is above 0, every network it has starts from its weights
            (carried over to this dataset's normalisers, :mod:`aril.learn.warm`) and trains for
            that fraction of its budget; a network it lacks trains cold. Ignored at 0.


    Returns:
        A new :class:`~aril.learn.bundle.ModelBundle`, without train-set score statistics
        (:func:`aril.gate.fitting.fit` records them).

    Raises:
        ValueError: no transitions to learn from.
    """
    config = config or TrainConfig.for_task(dataset.task)
    is_warm = init is not None and config.warm_start_fraction > 0
    if is_warm:
        warm.check_init(init, dataset.task, config)  # type: ignore[arg-type]
    ds = dataset.successful() if only_successful else dataset
    arr = ds.arrays()
    states, actions, nexts = arr["states"], arr["actions"], arr["next_states"]
    if states.shape[0] < 2:
        raise ValueError(
            f"need at least 2 transitions to train on, got {states.shape[0]} "
            f"(from {len(ds)} of {len(dataset)} trajectories)"
        )
    spec = get_task(dataset.task)
    ng = spec.state_dim - spec.goal_dim
    units = to_unit(spec, actions)  # what the networks learn (aril.learn.actions)
    t0 = time.perf_counter()
    s_norm = Normalizer.fit(states, config.state_std_floor, config.state_norm == "scalar")
    # next_states[t] is the successor of states[t] inside its own trajectory, so these
    # deltas never span the boundary between two trajectories.
    deltas = nexts[:, :ng] - states[:, :ng]
    d_norm = Normalizer.fit(deltas, config.delta_std_floor)
    xn = s_norm.normalize(states)
    nets = warm.carry_bundle(init, s_norm, d_norm) if is_warm else {}  # type: ignore[arg-type]
    warm_cfg = warm.warm_config(config)

    def _cfg(name: str) -> TrainConfig:
        """The budget of network ``name``: the warm one if it starts from ``init``."""
        return warm_cfg if name in nets else config

    # A DAE gate calibrated on held-out states: the DAE never sees them (dae_holdout).
    dae_x = xn[baseline_rows(len(xn), config)[0]] if config.dae_holdout else xn
    baselines = [
        b
        for b, on in (("mc_dropout", config.train_mc_dropout), ("ensemble", config.train_ensemble))
        if on
    ]
    if config.train_rnd:
        baselines.append("rnd")
    total = (
        _cfg("policy").policy_steps
        + _cfg("dae").dae_steps
        + _cfg("dynamics").dynamics_steps * with_dynamics
        + sum(_baseline_steps(_cfg(b), b) for b in baselines)
    )
    bar = _Progress(total, progress)
    timings: dict[str, float] = {}
    losses: dict[str, dict[str, float]] = {}
    dynamics = None
    jobs = [
        (
            "policy",
            lambda: train_policy(xn, units, _cfg("policy"), progress=bar, init=nets.get("policy")),
        ),
        ("dae", lambda: train_dae(dae_x, _cfg("dae"), progress=bar, init=nets.get("dae"))),
    ]
    if with_dynamics:
        jobs.append(
            (
                "dynamics",
                lambda: train_dynamics(
                    xn[:, :ng],
                    units,
                    d_norm.normalize(deltas),
                    _cfg("dynamics"),
                    bar,
                    init=nets.get("dynamics"),
                ),
            )
        )
    try:
        with torch_threads(threads):
            for name, job in jobs:
                bar.stage(name)
                t = time.perf_counter()
                net, losses[name] = job()
                timings[name] = time.perf_counter() - t
                if name == "policy":
                    policy = net
                elif name == "dae":
                    dae = net
                else:
                    dynamics = net
            bundle = ModelBundle(
                dataset.task,
                config,
                s_norm,
                d_norm,
                policy,
                dynamics,
                dae,
                states,
                actions,
                info={
                    "transitions": int(states.shape[0]),
                    "trajectories": len(ds),
                    "losses": losses,
                    "seconds": timings,
                },
            )
            if is_warm:
                bundle.info["warm_start"] = {
                    "fraction": config.warm_start_fraction,
                    "networks": sorted(nets),
                }
            if baselines:
                bundle = _add_baselines(bundle, baselines, bar, nets, warm_cfg)
    finally:
        bar.close()
    bundle.info["seconds"]["total"] = time.perf_counter() - t0
    return bundle


def _add_baselines(
    bundle: ModelBundle,
    kinds: Sequence[str],
    bar: _Progress,
    init: dict[str, nn.Module] | None = None,
    warm_cfg: TrainConfig | None = None,
) -> ModelBundle:
    # With a hold-out (ThriftyDAgger's rule), the baselines never see the held-out states.
    keep = baseline_rows(bundle.train_states.shape[0], bundle.config)[0]
    xn = bundle.state_normalizer.normalize(bundle.train_states[keep])
    acts = to_unit(bundle.spec, bundle.train_actions[keep])
    init = init or {}
    extra: dict[str, nn.Module] = {}
    for kind in kinds:
        bar.stage(kind)
        t = time.perf_counter()
        start = init.get(kind)
        cfg = warm_cfg if start is not None and warm_cfg is not None else bundle.config
        if kind == "mc_dropout":
            net, loss = train_policy(
                xn,
                acts,
                cfg,
                name="mc_dropout",
                dropout=cfg.mc_dropout_p,
                progress=bar,
                init=start,  # type: ignore[arg-type]
            )
        elif kind == "rnd":
            net, loss = train_rnd(xn, cfg, progress=bar)
        else:
            net, loss = train_ensemble(xn, acts, cfg, progress=bar, init=start)  # type: ignore[arg-type]
        extra[kind] = net
        bundle.info.setdefault("losses", {})[kind] = loss
        bundle.info.setdefault("seconds", {})[kind] = time.perf_counter() - t
    return ModelBundle(
        bundle.task,
        bundle.config,
        bundle.state_normalizer,
        bundle.delta_normalizer,
        bundle.policy,
        bundle.dynamics,
        bundle.dae,
        bundle.train_states,
        bundle.train_actions,
        extra.get("mc_dropout", bundle.mc_dropout),
        extra.get("ensemble", bundle.ensemble),
        bundle.score_stats,
        bundle.info,
        rnd=extra.get("rnd", bundle.rnd),
    )


def train_baselines(
    bundle: ModelBundle,
    kinds: Sequence[str] = BASELINES,
    progress: bool = False,
    threads: int | None = 1,
) -> ModelBundle:
    """A copy of ``bundle`` with the baseline networks ``kinds`` trained (if missing).

    They train on the bundle's own training data with its config's seed, so the weights are
    the same as if :func:`fit` had trained them (``train_mc_dropout`` / ``train_ensemble`` /
    ``train_rnd``).
    The main policy, dynamics and DAE are shared, not retrained. ``bundle`` itself when none
    is missing; otherwise a new bundle, without train-set score statistics of the new networks
    (:func:`aril.gate.fitting.train_baselines` records them).
    """
    bad = [k for k in kinds if k not in BASELINES]
    if bad:
        raise ValueError(f"unknown baseline(s) {bad}; valid: {', '.join(BASELINES)}")
    todo = [k for k in kinds if getattr(bundle, k) is None]
    if not todo:
        return bundle
    bar = _Progress(sum(_baseline_steps(bundle.config, k) for k in todo), progress)
    try:
        with torch_threads(threads):
            out = _add_baselines(bundle, todo, bar)
    finally:
        bar.close()
    return out


__all__ = [
    "dynamics_error",
    "fit",
    "net_seed",
    "torch_threads",
    "train_baselines",
    "train_dae",
    "train_dynamics",
    "train_ensemble",
    "train_policy",
    "train_rnd",
]
