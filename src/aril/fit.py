"""Training: normalisers, the training loops of every network, and the saved ``ModelBundle``.

:func:`fit` turns a :class:`~aril.data.DemoDataset` into a :class:`ModelBundle` (policy,
dynamics, DAE, normalisers, optional baselines, train-set score statistics). Training is
seeded and bitwise deterministic on CPU: every network trains under its own
``torch.random.fork_rng`` seeded from ``config.seed`` and the network's name, single-threaded.

Speed. One retrain at the paper's sizes on 6000 ``pick_and_place`` transitions takes under
3 s on one core, the train-set statistics included (``aril bench``: ``retrain_s``; budgets in
:class:`~aril.config.TrainConfig` are in gradient steps, so the cost does not grow with the
dataset; the first fit in a process pays up to ~1 s more for torch's warm-up).
:func:`fit` sets torch to one thread for its duration and restores the caller's setting
afterwards (``threads=None`` leaves it alone): on this 2-core machine experiments run one job
per core, and small-matrix training gains little from a second thread anyway. Inference is
numpy (:class:`FastNets`), not torch.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
import time
import zlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from aril.config import TrainConfig
from aril.data import DemoDataset, Trajectory, umask_mode
from aril.envs import check_stored_task
from aril.nets import DenoisingAutoencoder, Dynamics, FastMLP, Policy, PolicyEnsemble
from aril.tasks import Task, get_task

ACTION_DIM = 4
"""Fetch action: end-effector displacement (3) and gripper (1)."""

BUNDLE_FORMAT = "aril-model-bundle"
BUNDLE_VERSION = 1
MANIFEST = "manifest.json"
TRAIN_DATA = "train_data.npz"
NET_FILES = {
    "policy": "policy.pt",
    "dynamics": "dynamics.pt",
    "dae": "dae.pt",
    "mc_dropout": "mc_dropout.pt",
    "ensemble": "ensemble.pt",
}
"""The weight file of each network in a bundle directory (baselines only when trained)."""

BASELINES = ("mc_dropout", "ensemble")

NO_DYNAMICS = (
    "this model bundle has no dynamics model (trained with with_dynamics=False), so it "
    "cannot imagine rollouts; retrain it with the dynamics model"
)
"""Optional baseline networks (uncertainty scorers only; the main policy always acts)."""


class BundleError(ValueError):
    """A model bundle is missing, corrupt, or for another task. The message names the path."""


# --- normalisation ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Normalizer:
    """Per-feature affine normalisation ``z = (x - mean) / std``, fit on training data."""

    mean: np.ndarray
    """Per-feature mean, ``(D,)`` float64."""
    std: np.ndarray
    """Per-feature std after the floor, ``(D,)`` float64, every entry >= the floor."""

    def __post_init__(self) -> None:
        mean = np.array(self.mean, dtype=np.float64)
        std = np.array(self.std, dtype=np.float64)
        if mean.ndim != 1 or std.shape != mean.shape:
            raise ValueError(f"mean and std must be 1-D of one size, got {mean.shape}, {std.shape}")
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(std)) and np.all(std > 0)):
            raise ValueError("normaliser mean/std must be finite with std > 0")
        for a in (mean, std):
            a.setflags(write=False)
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "std", std)

    @classmethod
    def fit(cls, x: np.ndarray, std_floor: float) -> Normalizer:
        """Mean and std of each column of ``x`` ``(N, D)``, std floored at ``std_floor``.

        The floor is what keeps a feature that is constant in the data (std 0) finite, and a
        nearly constant one from turning noise into huge normalised values.
        """
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[0] < 1:
            raise ValueError(f"need a non-empty (N, D) array to fit a normaliser, got {x.shape}")
        if std_floor <= 0:
            raise ValueError(f"std_floor must be positive, got {std_floor}")
        return cls(x.mean(axis=0), np.maximum(x.std(axis=0), std_floor))

    @property
    def dim(self) -> int:
        """Number of features."""
        return int(self.mean.shape[0])

    def normalize(self, x: np.ndarray) -> np.ndarray:
        """``(x - mean) / std`` in float64."""
        return (np.asarray(x, dtype=np.float64) - self.mean) / self.std

    def denormalize(self, z: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`normalize`."""
        return np.asarray(z, dtype=np.float64) * self.std + self.mean

    def to_dict(self) -> dict[str, list[float]]:
        """JSON-ready; Python's float repr makes the round trip exact."""
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Normalizer:
        """Inverse of :meth:`to_dict`."""
        return cls(np.asarray(d["mean"]), np.asarray(d["std"]))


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
            from tqdm.auto import tqdm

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


def _optimise(
    net: nn.Module,
    loss_of: Callable[[torch.Tensor], torch.Tensor],
    index_stream: Iterator[torch.Tensor],
    steps: int,
    lr: float,
    lr_decay: bool,
    progress: _Progress | None,
) -> dict[str, float]:
    """Adam on ``loss_of(batch indices)`` for ``steps`` steps; returns loss statistics."""
    opt = torch.optim.Adam(net.parameters(), lr=lr, fused=True)
    net.train()
    tail = max(1, steps // 20)
    recent: list[float] = []
    first = math.nan
    chunk = max(1, steps // 50)
    for step, idx in enumerate(index_stream):
        if lr_decay:
            opt.param_groups[0]["lr"] = lr * 0.5 * (1.0 + math.cos(math.pi * step / steps))
        loss = loss_of(idx)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if step == 0:
            first = float(loss.detach())
        if step >= steps - tail:
            recent.append(float(loss.detach()))
        if progress is not None and (step + 1) % chunk == 0:
            progress.update(chunk)
    if progress is not None:
        progress.update(steps % chunk)
    net.eval()
    return {"first_loss": first, "final_loss": float(np.mean(recent)), "steps": steps}


def _tensor(x: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))


def _input_noise(config: TrainConfig, name: str) -> Callable[[torch.Tensor], torch.Tensor]:
    """The training-time input corruption of a policy (identity when the config has none),
    drawn from its own seeded stream so that training stays deterministic."""
    std = config.policy_input_noise
    if std == 0:
        return lambda x: x
    gen = torch.Generator().manual_seed(net_seed(config.seed, name + "/input-noise"))
    return lambda x: x + std * torch.randn(x.shape, generator=gen)


def train_policy(
    states_n: np.ndarray,
    actions: np.ndarray,
    config: TrainConfig,
    name: str = "policy",
    dropout: float = 0.0,
    progress: _Progress | None = None,
) -> tuple[Policy, dict[str, float]]:
    """Behavioural cloning: minimise the squared action error on normalised states.

    Args:
        states_n: normalised states ``(N, D)``.
        actions: expert actions ``(N, 4)``.
        config: sizes, budget and seed.
        name: seed stream name (the MC-dropout baseline uses its own).
        dropout: dropout probability (the MC-dropout baseline).
        progress: shared progress bar.
    """
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(net_seed(config.seed, name))
        net = Policy(
            states_n.shape[1], config.policy_hidden, ACTION_DIM, config.activation, dropout
        )
        x, y = _tensor(states_n), _tensor(actions)
        gen = torch.Generator().manual_seed(net_seed(config.seed, name + "/batches"))
        noisy = _input_noise(config, name)
        info = _optimise(
            net,
            lambda i: torch.mean((net(noisy(x[i])) - y[i]) ** 2),
            _batches(len(x), config.policy_batch, config.policy_steps, gen),
            config.policy_steps,
            config.policy_lr,
            config.policy_lr_decay,
            progress,
        )
    return net, info


def train_ensemble(
    states_n: np.ndarray,
    actions: np.ndarray,
    config: TrainConfig,
    progress: _Progress | None = None,
) -> tuple[PolicyEnsemble, dict[str, float]]:
    """``config.ensemble_size`` policies, each on its own bootstrap resample of the rows.

    The members train together as one stacked network (one optimiser step updates all of
    them; their losses are independent, so this equals training them one by one).
    """
    m = config.ensemble_size
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(net_seed(config.seed, "ensemble"))
        net = PolicyEnsemble(
            m, states_n.shape[1], config.policy_hidden, ACTION_DIM, config.activation
        )
        x, y = _tensor(states_n), _tensor(actions)
        n = len(x)
        gen = torch.Generator().manual_seed(net_seed(config.seed, "ensemble/batches"))
        boot = torch.randint(n, (m, n), generator=gen)  # bootstrap rows of each member
        streams = [_batches(n, config.policy_batch, config.policy_steps, gen) for _ in range(m)]

        def stacked() -> Iterator[torch.Tensor]:
            for parts in zip(*streams, strict=True):
                yield torch.stack([boot[k, p] for k, p in enumerate(parts)])

        noisy = _input_noise(config, "ensemble")

        def loss_of(i: torch.Tensor) -> torch.Tensor:
            # Sum over members of each member's mean loss: independent gradients per member.
            return torch.mean((net(noisy(x[i])) - y[i]) ** 2, dim=(1, 2)).sum()

        info = _optimise(
            net,
            loss_of,
            stacked(),
            config.policy_steps,
            config.policy_lr,
            config.policy_lr_decay,
            progress,
        )
    return net, info


def train_dynamics(
    states_n: np.ndarray,
    actions: np.ndarray,
    deltas_n: np.ndarray,
    config: TrainConfig,
    progress: _Progress | None = None,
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
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(net_seed(config.seed, "dynamics"))
        net = Dynamics(states_n.shape[1], config.dynamics_hidden, ACTION_DIM, config.activation)
        x, a, y = _tensor(states_n), _tensor(actions), _tensor(deltas_n)
        gen = torch.Generator().manual_seed(net_seed(config.seed, "dynamics/batches"))
        info = _optimise(
            net,
            lambda i: torch.mean((net(x[i], a[i]) - y[i]) ** 2),
            _batches(len(x), config.dynamics_batch, config.dynamics_steps, gen),
            config.dynamics_steps,
            config.dynamics_lr,
            config.dynamics_lr_decay,
            progress,
        )
    return net, info


def train_dae(
    states_n: np.ndarray,
    config: TrainConfig,
    progress: _Progress | None = None,
) -> tuple[DenoisingAutoencoder, dict[str, float]]:
    """Train the DAE to map ``x + N(0, sigma^2)`` back to the clean normalised ``x``."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(net_seed(config.seed, "dae"))
        net = DenoisingAutoencoder(states_n.shape[1], config.dae_hidden, config.dae_activation)
        x = _tensor(states_n)
        gen = torch.Generator().manual_seed(net_seed(config.seed, "dae/batches"))
        sigma = config.dae_noise_std

        def loss_of(i: torch.Tensor) -> torch.Tensor:
            clean = x[i]
            noisy = clean + sigma * torch.randn(clean.shape, generator=gen)
            # Mean over rows of the paper's per-state error sum_i (x_i - g(x~)_i)^2.
            return torch.mean(torch.sum((net(noisy) - clean) ** 2, dim=1))

        info = _optimise(
            net,
            loss_of,
            _batches(len(x), config.dae_batch, config.dae_steps, gen),
            config.dae_steps,
            config.dae_lr,
            config.dae_lr_decay,
            progress,
        )
    return net, info


# --- the bundle ------------------------------------------------------------------------------


class FastNets:
    """The bundle's networks in numpy form, for cheap batched inference in normalised space.

    Built once per bundle (:attr:`ModelBundle.fast`).

    **Work rows.** The per-step paths (acting, scoring, imagined rollouts) keep each state in
    one float32 row ``[a (4) | x_n (D) | 1]``: an action slot, the normalised state (non-goal
    features, then the goal) and the constant 1 that carries the biases
    (:class:`~aril.nets.FastMLP`). The policy and the DAE read the row's ``[x_n | 1]`` tail
    in place; the policy writes its action into the slot, and the row-layout dynamics model
    (:attr:`dynamics_rows`) reads action and non-goal state from the same row. An imagined
    step therefore copies nothing but the state update, and a state is normalised once per
    control step however many networks look at it. Acting and scoring the same states use
    the same row layout, so the action of a rollout's first step is bit-identical to
    :meth:`act`.

    The dynamics models have the delta de-normalisation folded in: they map a state straight
    to the change of its *state-normalised* non-goal features, so that an imagined rollout
    never leaves normalised space.
    """

    def __init__(self, bundle: ModelBundle) -> None:
        s, d = bundle.state_normalizer, bundle.delta_normalizer
        dim = bundle.spec.state_dim
        ng = dim - 3
        self.dim = dim
        """Number of state features."""
        self.n_free = ng
        """Number of non-goal features (the goal is the last 3)."""
        self.width = ACTION_DIM + dim + 1
        """Floats per work row."""
        self.mean = s.mean
        """The state normaliser's mean (float64)."""
        self.std = s.std
        """The state normaliser's std (float64)."""
        self.policy = FastMLP.from_torch(bundle.policy)
        self.dae = FastMLP.from_torch(bundle.dae)
        self.dynamics: FastMLP | None = None
        """Dynamics on ``[x_n (non-goal), a]`` inputs (``None``: the bundle has none)."""
        self.dynamics_rows: FastMLP | None = None
        """Dynamics on whole work rows (the goal's inputs have zero weight)."""
        if bundle.dynamics is not None:
            # z_delta = d.std * y + d.mean (raw delta); in state-normalised units, / s.std.
            self.dynamics = FastMLP.from_torch(bundle.dynamics).with_output_affine(
                d.std / s.std[:ng], d.mean / s.std[:ng]
            )
            # Its inputs [x_n (non-goal), a] sit at [4 .. 4 + ng) and [0 .. 4) of a work row.
            self.dynamics_rows = self.dynamics.with_input_rows(
                [*range(ACTION_DIM, ACTION_DIM + ng), *range(ACTION_DIM)], self.width - 1
            )
        self.mc_dropout = (
            FastMLP.from_torch(bundle.mc_dropout) if bundle.mc_dropout is not None else None
        )
        self.ensemble = FastMLP.from_torch(bundle.ensemble) if bundle.ensemble is not None else None
        self._rows: dict[int, np.ndarray] = {}
        self._rollouts: dict[tuple[int, int], np.ndarray] = {}
        self._step_rows: dict[int, np.ndarray] = {}
        self._centred: dict[int, np.ndarray] = {}

    # --- work rows ------------------------------------------------------------------------

    def new_rows(self, *lead: int) -> np.ndarray:
        """Fresh work rows ``(*lead, width)``: zero actions and states, the carrier set."""
        r = np.zeros((*lead, self.width), dtype=np.float32)
        r[..., -1] = 1.0
        return r

    @staticmethod
    def _cached(cache: dict, key: Any, rows: int, make: Callable[[], np.ndarray]) -> np.ndarray:
        # Buffers of small batches (every control step) are kept; a large batch's are not
        # (see FastMLP.CACHE_ROWS).
        buf = cache.get(key)
        if buf is None:
            buf = make()
            if rows <= FastMLP.CACHE_ROWS:
                cache[key] = buf
        return buf

    def rows(self, states: np.ndarray) -> np.ndarray:
        """Work rows of raw states ``(B, D)``, in a buffer reused for each batch size."""
        b = states.shape[0]
        r = self._cached(self._rows, b, b, lambda: self.new_rows(b))
        self.normalize(states, out=r[:, ACTION_DIM:-1])
        return r

    @staticmethod
    def state_part(rows: np.ndarray) -> np.ndarray:
        """The ``[x_n | 1]`` tail of work rows: the input of policy, DAE and baselines."""
        return rows[:, ACTION_DIM:]

    @staticmethod
    def action_part(rows: np.ndarray) -> np.ndarray:
        """The action slots ``(B, 4)`` of work rows."""
        return rows[:, :ACTION_DIM]

    def act_rows(self, rows: np.ndarray) -> np.ndarray:
        """The policy's actions for work rows ``(B, width)``, written into their action
        slots; returns that ``(B, 4)`` float32 view."""
        return self.policy.forward(self.state_part(rows), out=self.action_part(rows))

    def dae_error_rows(
        self, rows: np.ndarray, rng: np.random.Generator | None = None, noise_std: float = 0.0
    ) -> np.ndarray:
        """The paper's denoising error ``sum_i (x_i - g(x)_i)^2`` of work rows (new array).

        Args:
            rows: work rows ``(N, width)``.
            rng, noise_std: with ``noise_std > 0``, the DAE sees ``x_n`` plus Gaussian noise
                (drawn from ``rng``, ``(N, D)`` in row order); the error is to the clean state.
        """
        x = rows[:, ACTION_DIM:]
        if noise_std > 0.0:
            noisy = x.copy()
            noisy[:, :-1] += np.float32(noise_std) * rng.standard_normal(  # type: ignore[union-attr]
                (x.shape[0], self.dim), dtype=np.float32
            )
            r = self.dae.forward(noisy)
        else:
            r = self.dae.forward(x)
        r -= x[:, :-1]  # r is the DAE's own output buffer, rewritten by its next call anyway
        return np.einsum("ij,ij->i", r, r)

    def rollout(self, states: np.ndarray, horizon: int) -> np.ndarray:
        """An imagined rollout of ``horizon`` steps from raw states ``(B, D)``.

        Returns:
            Work rows ``(horizon + 1, B, width)`` (a reused buffer): block ``t`` holds the
            imagined state ``t`` (0: the real one) and, for ``t < horizon``, the policy's
            action in it. The goal is carried unchanged.
        """
        b, a, ng = states.shape[0], ACTION_DIM, self.n_free
        rows = (horizon + 1) * b
        x = self._cached(self._rollouts, (horizon, b), rows, lambda: self.new_rows(horizon + 1, b))
        first = x[0]
        self.normalize(states, out=first[:, a:-1])
        if horizon:
            x[1:, :, a + ng : -1] = first[:, a + ng : -1]  # the goal does not move
        policy, dynamics = self.policy, self.dynamics_rows
        if horizon and dynamics is None:
            raise ValueError(NO_DYNAMICS)
        for t in range(horizon):
            row = x[t]
            policy.forward(row[:, a:], out=row[:, :a])
            np.add(row[:, a : a + ng], dynamics.forward(row), out=x[t + 1][:, a : a + ng])
        return x

    # --- plain arrays (kept for callers outside the per-step paths) ------------------------

    def normalize(self, states: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """float32 normalised states ``(B, D)``; into ``out`` (e.g. a view of work rows) or a
        new array.

        Computed in float64 and rounded once, so it is exactly the float32 cast of
        :meth:`Normalizer.normalize`, which is what the torch networks are fed.
        """
        b = states.shape[0]
        if out is None:
            out = np.empty((b, self.dim), dtype=np.float32)
        tmp = self._cached(self._centred, b, b, lambda: np.empty((b, self.dim)))
        np.subtract(states, self.mean, out=tmp)
        np.divide(tmp, self.std, out=out)
        return out

    def act(self, states: np.ndarray) -> np.ndarray:
        """The policy's actions ``(B, 4)`` float64 for raw states ``(B, D)`` (new array)."""
        return self.act_rows(self.rows(states)).astype(np.float64)

    def dae_error(self, xn: np.ndarray) -> np.ndarray:
        """The denoising error of normalised states ``(B, D)`` (new array)."""
        r = self.new_rows(xn.shape[0])
        r[:, ACTION_DIM:-1] = xn
        return self.dae_error_rows(r)

    def step(self, xn: np.ndarray, actions: np.ndarray) -> None:
        """Advance normalised states ``xn`` ``(B, D)`` one imagined step in place (goal
        unchanged)."""
        b = xn.shape[0]
        r = self._cached(self._step_rows, b, b, lambda: self.new_rows(b))
        r[:, ACTION_DIM:-1] = xn
        r[:, :ACTION_DIM] = actions
        if self.dynamics_rows is None:
            raise ValueError(NO_DYNAMICS)
        xn[:, : self.n_free] += self.dynamics_rows.forward(r)


class ModelBundle:
    """Everything a learner deploys: networks, normalisers, config and train-set statistics.

    Treat a bundle as immutable once built (:func:`fit`, :meth:`load`): its numpy inference
    form (:attr:`fast`) is built once from the weights. Every retrain makes a new bundle.
    """

    def __init__(
        self,
        task: str,
        config: TrainConfig,
        state_normalizer: Normalizer,
        delta_normalizer: Normalizer,
        policy: Policy,
        dynamics: Dynamics | None,
        dae: DenoisingAutoencoder,
        train_states: np.ndarray,
        train_actions: np.ndarray,
        mc_dropout: Policy | None = None,
        ensemble: PolicyEnsemble | None = None,
        score_stats: dict[str, dict[str, float]] | None = None,
        info: dict[str, Any] | None = None,
    ) -> None:
        self.spec: Task = get_task(task)
        self.task = task
        self.config = config
        self.state_normalizer = state_normalizer
        """Per-feature normaliser of the flat state (all ``state_dim`` features)."""
        self.delta_normalizer = delta_normalizer
        """Normaliser of the one-step difference of the non-goal features (dynamics target)."""
        self.policy = policy
        """The policy that acts (and that imagined rollouts use)."""
        self.dynamics = dynamics
        """The dynamics model, or ``None`` if it was not trained (``fit(with_dynamics=False)``:
        nothing but an imagined rollout uses it)."""
        self.dae = dae
        self.mc_dropout = mc_dropout
        """MC-dropout baseline policy (scoring only), or ``None``."""
        self.ensemble = ensemble
        """Bootstrap ensemble baseline (scoring only), or ``None``."""
        self.train_states = np.asarray(train_states, dtype=np.float64)
        """The states the networks were trained on ``(N, D)`` (train-set score statistics)."""
        self.train_actions = np.asarray(train_actions, dtype=np.float64)
        """Their expert actions ``(N, 4)`` (to add a baseline later)."""
        self.score_stats: dict[str, dict[str, float]] = dict(score_stats or {})
        """Train-set score statistics per estimator key (see :mod:`aril.uncertainty`)."""
        self.info: dict[str, Any] = dict(info or {})
        """Training record: losses, times, dataset size."""
        self._fast: FastNets | None = None

    @property
    def state_dim(self) -> int:
        """Flat state size of the task."""
        return self.spec.state_dim

    @property
    def state_layout(self) -> tuple[str, ...]:
        """One name per flat-state feature."""
        return self.spec.state_layout

    @property
    def fast(self) -> FastNets:
        """The numpy inference form, built on first use."""
        if self._fast is None:
            self._fast = FastNets(self)
        return self._fast

    def check_states(self, states: np.ndarray) -> np.ndarray:
        """``states`` as a ``(B, state_dim)`` array; raises ``ValueError`` on another shape."""
        s = np.asarray(states)
        if s.ndim != 2 or s.shape[1] != self.state_dim:
            raise ValueError(
                f"states must have shape (B, {self.state_dim}) for task "
                f"{self.task!r}, got {s.shape}"
            )
        return s

    def act(self, states: np.ndarray) -> np.ndarray:
        """The policy's actions ``(B, 4)`` (float64, in [-1, 1]) for raw states ``(B, D)``."""
        return self.fast.act(self.check_states(states))

    def predict_next(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The dynamics model's next raw states ``(B, D)``; the goal is copied unchanged."""
        s = self.check_states(states)
        a = np.asarray(actions, dtype=np.float32).reshape(s.shape[0], ACTION_DIM)
        f = self.fast
        xn = f.normalize(s)
        f.step(xn, a)
        nxt = xn.astype(np.float64) * self.state_normalizer.std + self.state_normalizer.mean
        nxt[:, self.spec.goal_slice] = s[:, self.spec.goal_slice]
        return nxt

    # --- persistence ------------------------------------------------------------------------

    def nets(self) -> dict[str, nn.Module]:
        """The trained networks by name (baselines only if present)."""
        out: dict[str, nn.Module] = {"policy": self.policy, "dae": self.dae}
        if self.dynamics is not None:
            out["dynamics"] = self.dynamics
        if self.mc_dropout is not None:
            out["mc_dropout"] = self.mc_dropout
        if self.ensemble is not None:
            out["ensemble"] = self.ensemble
        return out

    def manifest(self) -> dict[str, Any]:
        """The JSON manifest written by :meth:`save`."""
        from aril import __version__

        return {
            "format": BUNDLE_FORMAT,
            "format_version": BUNDLE_VERSION,
            "aril_version": __version__,
            "task": self.task,
            "state_dim": self.state_dim,
            "state_layout": list(self.state_layout),
            "config": self.config.to_dict(),
            "normalizers": {
                "state": self.state_normalizer.to_dict(),
                "delta": self.delta_normalizer.to_dict(),
            },
            "nets": {
                name: {
                    "file": NET_FILES[name],
                    "shapes": {k: list(v.shape) for k, v in net.state_dict().items()},
                }
                for name, net in self.nets().items()
            },
            "train_data": {"file": TRAIN_DATA, "rows": int(self.train_states.shape[0])},
            "score_stats": self.score_stats,
            "info": self.info,
        }

    def save(self, path: str | os.PathLike) -> Path:
        """Write the bundle to directory ``path`` atomically.

        Everything goes to a temporary sibling directory first, which is then renamed into
        place; an existing bundle at ``path`` is replaced only after the new one is complete.
        A reader sees the old bundle or the new one, never a half-written one.

        Raises:
            FileExistsError: ``path`` exists and is not a model bundle (nothing is touched).
        """
        path = Path(path)
        if path.exists() and not (
            path.is_dir() and ((path / MANIFEST).is_file() or not any(path.iterdir()))
        ):
            raise FileExistsError(f"{path}: exists and is not a model bundle; not overwriting")
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
        try:
            tmp.chmod(umask_mode(0o777))
            for name, net in self.nets().items():
                torch.save(net.state_dict(), tmp / NET_FILES[name])
            np.savez(tmp / TRAIN_DATA, states=self.train_states, actions=self.train_actions)
            (tmp / MANIFEST).write_text(json.dumps(self.manifest(), indent=1))
            for f in tmp.iterdir():
                with open(f, "rb") as fh:
                    os.fsync(fh.fileno())
            if path.exists():
                old = Path(
                    tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=path.parent)
                )
                os.replace(path, old / "bundle")
                os.replace(tmp, path)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(tmp, path)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return path

    @classmethod
    def load(cls, path: str | os.PathLike, task: str | None = None) -> ModelBundle:
        """Load a bundle directory, checking it against its task.

        Args:
            path: the directory written by :meth:`save`.
            task: if given, the task the bundle must be for.

        Raises:
            FileNotFoundError: ``path`` does not exist.
            BundleError: one line naming the path and the problem (wrong task, missing file,
                corrupt manifest, weights whose shapes do not fit the config).
        """
        path = Path(path)

        def fail(problem: str) -> BundleError:
            return BundleError(f"{path}: {problem}")

        if not path.exists():
            raise FileNotFoundError(f"{path}: no such model bundle directory")
        if not path.is_dir():
            raise fail("not a directory (a model bundle is a directory)")
        mpath = path / MANIFEST
        if not mpath.is_file():
            raise fail(f"not a model bundle (missing {MANIFEST})")
        try:
            man = json.loads(mpath.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise fail(f"corrupt {MANIFEST} ({e})") from None
        if not isinstance(man, dict) or man.get("format") != BUNDLE_FORMAT:
            raise fail(f"{MANIFEST} is not an aril model bundle manifest")
        if man.get("format_version") != BUNDLE_VERSION:
            raise fail(f"unsupported bundle format version {man.get('format_version')!r}")
        spec = check_stored_task(man, task, "model bundle", fail)
        btask = spec.name
        try:
            config = TrainConfig.from_dict(man["config"])
            s_norm = Normalizer.from_dict(man["normalizers"]["state"])
            d_norm = Normalizer.from_dict(man["normalizers"]["delta"])
        except (KeyError, TypeError, ValueError) as e:
            raise fail(f"invalid manifest ({type(e).__name__}: {e})") from None
        if s_norm.dim != spec.state_dim or d_norm.dim != spec.state_dim - 3:
            raise fail("normaliser sizes do not match the task's state")
        listed = man.get("nets", {})
        missing = [n for n in ("policy", "dae") if n not in listed]
        if missing:
            raise fail(f"manifest lists no {', '.join(missing)} network")
        built = _build_nets(spec, config, listed)
        for name, net in built.items():
            f = path / NET_FILES[name]
            if not f.is_file():
                raise fail(f"missing weight file {NET_FILES[name]}")
            try:
                sd = torch.load(f, map_location="cpu", weights_only=True)
            except Exception as e:  # torch raises many types for a bad file
                raise fail(f"cannot read {NET_FILES[name]} ({type(e).__name__})") from None
            _check_state_dict(fail, NET_FILES[name], net, sd)
            net.load_state_dict(sd)
            net.eval()
        tpath = path / TRAIN_DATA
        if not tpath.is_file():
            raise fail(f"missing {TRAIN_DATA}")
        try:
            with np.load(tpath, allow_pickle=False) as z:
                tstates, tactions = z["states"], z["actions"]
        except (OSError, ValueError, KeyError, EOFError) as e:
            raise fail(f"cannot read {TRAIN_DATA} ({e})") from None
        if (
            tstates.ndim != 2
            or tstates.shape[1] != spec.state_dim
            or tactions.shape != (tstates.shape[0], ACTION_DIM)
        ):
            raise fail(
                f"{TRAIN_DATA} has shapes {tstates.shape}, {tactions.shape}; expected "
                f"(N, {spec.state_dim}) and (N, {ACTION_DIM})"
            )
        return cls(
            btask,
            config,
            s_norm,
            d_norm,
            built["policy"],
            built.get("dynamics"),
            built["dae"],
            tstates,
            tactions,
            built.get("mc_dropout"),
            built.get("ensemble"),
            man.get("score_stats", {}),
            man.get("info", {}),
        )


def _build_nets(spec: Task, config: TrainConfig, names) -> dict[str, nn.Module]:
    d = spec.state_dim
    nets: dict[str, nn.Module] = {
        "policy": Policy(d, config.policy_hidden, ACTION_DIM, config.activation),
        "dae": DenoisingAutoencoder(d, config.dae_hidden, config.dae_activation),
    }
    if "dynamics" in names:
        nets["dynamics"] = Dynamics(d - 3, config.dynamics_hidden, ACTION_DIM, config.activation)
    if "mc_dropout" in names:
        nets["mc_dropout"] = Policy(
            d, config.policy_hidden, ACTION_DIM, config.activation, config.mc_dropout_p
        )
    if "ensemble" in names:
        nets["ensemble"] = PolicyEnsemble(
            config.ensemble_size, d, config.policy_hidden, ACTION_DIM, config.activation
        )
    return nets


def _check_state_dict(fail, fname: str, net: nn.Module, sd: Any) -> None:
    if not isinstance(sd, dict):
        raise fail(f"{fname} is not a state_dict")
    want = net.state_dict()
    if set(sd) != set(want):
        extra, lack = sorted(set(sd) - set(want)), sorted(set(want) - set(sd))
        raise fail(
            f"{fname} does not match the config's network (unexpected {extra}, missing {lack})"
        )
    for k, v in want.items():
        got = tuple(getattr(sd[k], "shape", ()))
        if got != tuple(v.shape):
            raise fail(
                f"{fname}: {k} has shape {list(got)}, the config's network needs {list(v.shape)}"
            )


# --- fit -------------------------------------------------------------------------------------


def fit(
    dataset: DemoDataset,
    config: TrainConfig | None = None,
    progress: bool = False,
    threads: int | None = 1,
    only_successful: bool = True,
    with_dynamics: bool = True,
) -> ModelBundle:
    """Train policy, dynamics and DAE (and any baselines the config asks for).

    Args:
        dataset: demonstrations of one task.
        config: hyperparameters; default :meth:`TrainConfig.for_task`.
        progress: show one progress bar on stderr.
        threads: torch threads during training (restored afterwards); ``None`` leaves the
            caller's setting.
        only_successful: train on successful trajectories only (a failed expert demo is not
            a demonstration of the task).
        with_dynamics: also train the dynamics model. Only imagined rollouts
            (``dae_rollout``) use it, and every network draws from its own seed stream, so
            leaving it out changes no weight of the others; it only saves its training time.

    Returns:
        A new :class:`ModelBundle`, with train-set score statistics of the standard
        estimators (:func:`aril.uncertainty.record_train_stats`).

    Raises:
        ValueError: no transitions to learn from.
    """
    from aril import uncertainty

    config = config or TrainConfig.for_task(dataset.task)
    ds = dataset.successful() if only_successful else dataset
    arr = ds.arrays()
    states, actions, nexts = arr["states"], arr["actions"], arr["next_states"]
    if states.shape[0] < 2:
        raise ValueError(
            f"need at least 2 transitions to train on, got {states.shape[0]} "
            f"(from {len(ds)} of {len(dataset)} trajectories)"
        )
    spec = get_task(dataset.task)
    ng = spec.state_dim - 3
    t0 = time.perf_counter()
    s_norm = Normalizer.fit(states, config.state_std_floor)
    # next_states[t] is the successor of states[t] inside its own trajectory, so these
    # deltas never span the boundary between two trajectories.
    deltas = nexts[:, :ng] - states[:, :ng]
    d_norm = Normalizer.fit(deltas, config.delta_std_floor)
    xn = s_norm.normalize(states)
    baselines = [
        b
        for b, on in (("mc_dropout", config.train_mc_dropout), ("ensemble", config.train_ensemble))
        if on
    ]
    total = (
        config.policy_steps
        + config.dae_steps
        + config.dynamics_steps * with_dynamics
        + config.policy_steps * len(baselines)
    )
    bar = _Progress(total, progress)
    timings: dict[str, float] = {}
    losses: dict[str, dict[str, float]] = {}
    dynamics = None
    jobs = [
        ("policy", lambda: train_policy(xn, actions, config, progress=bar)),
        ("dae", lambda: train_dae(xn, config, progress=bar)),
    ]
    if with_dynamics:
        jobs.append(
            (
                "dynamics",
                lambda: train_dynamics(xn[:, :ng], actions, d_norm.normalize(deltas), config, bar),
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
            if baselines:
                bundle = _add_baselines(bundle, baselines, bar)
    finally:
        bar.close()
    bundle.info["seconds"]["total"] = time.perf_counter() - t0
    uncertainty.record_train_stats(bundle)
    return bundle


def _add_baselines(bundle: ModelBundle, kinds: Sequence[str], bar: _Progress) -> ModelBundle:
    xn = bundle.state_normalizer.normalize(bundle.train_states)
    cfg = bundle.config
    extra: dict[str, nn.Module] = {}
    for kind in kinds:
        bar.stage(kind)
        t = time.perf_counter()
        if kind == "mc_dropout":
            net, loss = train_policy(
                xn,
                bundle.train_actions,
                cfg,
                name="mc_dropout",
                dropout=cfg.mc_dropout_p,
                progress=bar,
            )
        else:
            net, loss = train_ensemble(xn, bundle.train_actions, cfg, progress=bar)
        extra[kind] = net
        bundle.info.setdefault("losses", {})[kind] = loss
        bundle.info.setdefault("seconds", {})[kind] = time.perf_counter() - t
    return ModelBundle(
        bundle.task,
        cfg,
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
    )


def train_baselines(
    bundle: ModelBundle,
    kinds: Sequence[str] = BASELINES,
    progress: bool = False,
    threads: int | None = 1,
) -> ModelBundle:
    """A copy of ``bundle`` with the baseline networks ``kinds`` trained (if missing).

    They train on the bundle's own training data with its config's seed, so the weights are
    the same as if :func:`fit` had trained them (``train_mc_dropout`` / ``train_ensemble``).
    The main policy, dynamics and DAE are shared, not retrained.
    """
    from aril import uncertainty

    bad = [k for k in kinds if k not in BASELINES]
    if bad:
        raise ValueError(f"unknown baseline(s) {bad}; valid: {', '.join(BASELINES)}")
    todo = [k for k in kinds if getattr(bundle, k) is None]
    if not todo:
        return bundle
    bar = _Progress(bundle.config.policy_steps * len(todo), progress)
    try:
        with torch_threads(threads):
            out = _add_baselines(bundle, todo, bar)
    finally:
        bar.close()
    uncertainty.record_train_stats(out)
    return out


# --- dynamics evaluation ---------------------------------------------------------------------


def dynamics_error(
    bundle: ModelBundle,
    trajectories: DemoDataset | Sequence[Trajectory],
    horizons: Sequence[int] = (1, 2, 5, 10),
) -> dict[int, dict[str, float]]:
    """Open-loop k-step prediction error of the dynamics model on recorded trajectories.

    From every state ``s_t`` of every trajectory that has ``k`` more steps, the model is fed
    the recorded actions ``a_t .. a_{t+k-1}`` and its own predictions; the prediction of
    ``s_{t+k}`` is compared with the recorded one. The "no change" baseline predicts
    ``s_{t+k} = s_t``. Errors are mean squared errors over the non-goal features in
    state-normalised units (so that metres, radians and velocities weigh alike).

    Returns:
        ``{k: {"model_mse", "no_change_mse", "ratio", "starts"}}``; ``ratio`` is model /
        no-change (below 1 is better than standing still).
    """
    trajs = (
        trajectories.trajectories if isinstance(trajectories, DemoDataset) else list(trajectories)
    )
    f = bundle.fast
    ng = f.n_free
    out: dict[int, dict[str, float]] = {}
    for k in horizons:
        if k < 1:
            raise ValueError(f"horizons must be >= 1, got {k}")
        starts, acts, targets = [], [], []
        for tr in trajs:
            n = len(tr)
            if n < k:
                continue
            idx = np.arange(n - k + 1)
            starts.append(tr.states[idx])
            acts.append(np.stack([tr.actions[idx + j] for j in range(k)], axis=1))
            targets.append(tr.next_states[idx + k - 1])
        if not starts:
            out[k] = {
                "model_mse": math.nan,
                "no_change_mse": math.nan,
                "ratio": math.nan,
                "starts": 0,
            }
            continue
        s0 = np.concatenate(starts)
        a = np.concatenate(acts).astype(np.float32)
        target_n = bundle.state_normalizer.normalize(np.concatenate(targets))[:, :ng]
        xn = f.normalize(s0, out=np.empty(s0.shape, dtype=np.float32))
        start_n = xn[:, :ng].astype(np.float64)
        for j in range(k):
            f.step(xn, a[:, j])
        model = float(np.mean((xn[:, :ng] - target_n) ** 2))
        still = float(np.mean((start_n - target_n) ** 2))
        out[k] = {
            "model_mse": model,
            "no_change_mse": still,
            "ratio": model / still if still > 0 else math.nan,
            "starts": len(s0),
        }
    return out


__all__ = [
    "BASELINES",
    "BundleError",
    "FastNets",
    "ModelBundle",
    "Normalizer",
    "dynamics_error",
    "fit",
    "net_seed",
    "torch_threads",
    "train_baselines",
    "train_dae",
    "train_dynamics",
    "train_ensemble",
    "train_policy",
]
