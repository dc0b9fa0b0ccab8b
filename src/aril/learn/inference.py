"""The numpy inference path: trained networks as float32 numpy, fused into one row layout.

Inference runs at every control step and inside imagined rollouts. At batch 1 a torch call
costs several microseconds per operator (~7 us for one ``nn.Linear``); a numpy call costs
0.3-1.4 us, which is what keeps a monitor step with the DAE at a few percent of an env step.
So torch only hands over the weights: :class:`FastMLP` holds one trained network (or a
stack of them) as contiguous float32 arrays with the biases folded in, evaluated with
preallocated buffers and no autograd, and :class:`FastNets` holds a bundle's networks on one
shared row layout in normalised space (:attr:`aril.learn.bundle.ModelBundle.fast`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import torch
from torch import nn

from aril.learn.actions import from_unit
from aril.learn.nets import ACTIVATIONS, Policy, PolicyEnsemble

if TYPE_CHECKING:
    from aril.tasks import Task


class TrainedNets(Protocol):
    """What :class:`FastNets` reads of a bundle (a :class:`aril.learn.bundle.ModelBundle`): a
    protocol, since the bundle module builds a :class:`FastNets` and imports this one."""

    state_normalizer: Any
    delta_normalizer: Any
    policy: nn.Module
    dae: nn.Module
    dynamics: nn.Module | None
    mc_dropout: nn.Module | None
    ensemble: nn.Module | None
    rnd: Any
    spec: Task


NO_DYNAMICS = (
    "this model bundle has no dynamics model (trained with with_dynamics=False), so it "
    "cannot imagine rollouts; retrain it with the dynamics model"
)
"""The error message of every imagined step asked of a bundle without a dynamics model."""

# --- one network ------------------------------------------------------------------------------


class _Plan:
    """One :class:`FastMLP`'s buffers for one input shape (allocated once, then reused) and
    the forward loop over them."""

    __slots__ = ("act", "aug", "aug2", "dropout", "hidden", "last", "masks", "result", "stack")

    def __init__(self, net: FastMLP, lead: tuple[int, ...]) -> None:
        # ``lead`` is the input's leading shape; a stack given 2-D input broadcasts to every
        # member, so its hidden and output buffers gain the member axis in front.
        self.stack = bool(net.members)
        self.act = net.activation
        self.dropout = net.dropout
        out_lead = (net.members, *lead) if self.stack and len(lead) == 1 else lead
        self.aug = np.empty((*lead, net.in_dim + 1), dtype=np.float32)
        self.aug[..., -1] = 1.0
        outs = [np.empty((*out_lead, w.shape[-1]), dtype=np.float32) for w in net.layers]
        self.result = outs[-1]
        # Plain nets run on 2-D views (one BLAS call for all leading axes); a stack runs on its
        # (M, B, .) buffers with a batched matmul.
        self.aug2 = self.aug if self.stack else self.aug.reshape(-1, net.in_dim + 1)
        outs2 = outs if self.stack else [o.reshape(-1, o.shape[-1]) for o in outs]
        # Per hidden layer: (weights, output, helper, helper2): what its activation needs
        # besides the output. ReLU: zero. ELU: a scratch array and zero. tanh: the view
        # without the carrier, twice. At a control loop's few rows numpy takes a zero *array*
        # operand faster than a scalar (~0.3 vs ~0.45 us); at thousands of rows the scalar
        # saves reading the array.
        small = int(np.prod(lead)) <= _SMALL_ROWS
        self.hidden = []
        for w, o in zip(net.layers[:-1], outs2[:-1], strict=True):
            zero = np.zeros_like(o) if small else _ZERO
            if self.act == "tanh":
                helper = helper2 = o[..., :-1]
            elif self.act == "elu":
                helper, helper2 = np.empty_like(o), zero
            else:
                helper = helper2 = zero
            self.hidden.append((w, o, helper, helper2))
        self.last = (net.layers[-1], outs2[-1])
        # Dropout masks cover the real (non-carrier) units, drawn in the shape and order of
        # the hidden activations.
        self.masks = (
            [np.empty((*o.shape[:-1], o.shape[-1] - 1), dtype=np.float32) for o in outs2[:-1]]
            if net.dropout > 0
            else []
        )

    def run(
        self, h: np.ndarray, start: int, rng: np.random.Generator | None, out_tanh: bool
    ) -> np.ndarray:
        """Layers ``start ..`` on ``h`` (rows ending in the carrier); returns the output
        buffer, before the output tanh unless ``out_tanh``."""
        # This runs at every control step on a handful of rows, where Python overhead is a
        # good part of the cost: one loop per activation, the ufuncs looked up once.
        if self.dropout > 0 and rng is None:
            raise ValueError("a dropout network needs an rng to sample its masks")
        maximum = np.maximum
        hidden = self.hidden[start:] if start else self.hidden
        if self.stack:
            matmul = np.matmul
            for i, (w, o, helper, helper2) in enumerate(hidden, start):
                matmul(h, w, out=o)
                self._activate(o, helper, helper2)
                if self.dropout > 0:
                    _drop(o, self.masks[i], rng, self.dropout)  # type: ignore[arg-type]
                h = o
            w, o = self.last
            matmul(h, w, out=o)
        elif self.dropout > 0:
            for i, (w, o, helper, helper2) in enumerate(hidden, start):
                h.dot(w, out=o)
                self._activate(o, helper, helper2)
                _drop(o, self.masks[i], rng, self.dropout)  # type: ignore[arg-type]
                h = o
            w, o = self.last
            h.dot(w, out=o)
        elif self.act == "relu":
            for w, o, zero, _ in hidden:
                h.dot(w, out=o)  # ndarray.dot: numpy's cheapest way into BLAS
                maximum(o, zero, out=o)  # the carrier 1 stays 1
                h = o
            w, o = self.last
            h.dot(w, out=o)
        else:
            for w, o, helper, helper2 in hidden:
                h.dot(w, out=o)
                self._activate(o, helper, helper2)
                h = o
            w, o = self.last
            h.dot(w, out=o)
        res = self.result  # o is a view of it
        if out_tanh:
            np.tanh(res, out=res)
        return res

    def _activate(self, o: np.ndarray, helper: np.ndarray, helper2: np.ndarray) -> None:
        if self.act == "relu":
            np.maximum(o, helper, out=o)  # the carrier 1 stays 1
        elif self.act == "elu":  # alpha 1 (torch's default): max(h, expm1(min(h, 0))), e^h - 1 > h
            np.minimum(o, helper2, out=helper)
            np.expm1(helper, out=helper)
            np.maximum(o, helper, out=o)  # elu(1) = 1: the carrier stays 1
        else:
            np.tanh(helper, out=helper)  # tanh(1) != 1: the carrier is left out


_ZERO = np.float32(0.0)
_SMALL_ROWS = 64


def _drop(h: np.ndarray, mask: np.ndarray, rng: np.random.Generator, p: float) -> None:
    """Inverted dropout of the non-carrier units of ``h``, the masks drawn from ``rng``; the
    1/keep rescaling is folded into the next layer's weights."""
    rng.random(out=mask, dtype=np.float32)
    np.less(mask, np.float32(1.0 - p), out=mask)
    v = h[..., :-1]
    np.multiply(v, mask, out=v)


class FastMLP:
    """Float32 numpy forward pass of a trained MLP (or stack of MLPs), with no autograd.

    Each layer's bias is folded into its weight matrix as an extra input row, fed by a
    constant 1 that every hidden layer carries along as an extra unit (an identity column of
    the weight; ReLU and ELU leave the 1 unchanged, a tanh layer skips it). A layer is then
    one BLAS call and one in-place activation: at the small batches of a control loop numpy's
    cost is per call, not per multiply, so this halves it.

    Buffers are allocated once per input shape and reused (up to :attr:`CACHE_ROWS` rows), so
    the array returned by :meth:`__call__` or :meth:`forward` is overwritten by the next call
    with the same shape: copy it if you keep it. Not thread-safe (one instance per thread).

    Args:
        weights: per layer, ``(in, out)`` or, for a stack of ``M`` networks, ``(M, in, out)``.
        biases: per layer, ``(out,)`` or ``(M, 1, out)``.
        activation: hidden activation name (``relu``, ``tanh`` or ``elu``).
        out_tanh: apply tanh to the output (policies).
        dropout: if > 0, :meth:`__call__` takes an ``rng`` and drops hidden units with this
            probability (MC dropout); the 1/(1-p) rescaling is folded into the next layer.
    """

    CACHE_ROWS = 512
    """Batches of at most this many rows keep their buffers between calls; larger ones
    (train-set statistics: thousands of rows, tens of MB) get fresh buffers per call."""

    def __init__(
        self,
        weights: Sequence[np.ndarray],
        biases: Sequence[np.ndarray],
        activation: str = "relu",
        out_tanh: bool = False,
        dropout: float = 0.0,
    ) -> None:
        if activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {activation!r}")
        if len(weights) != len(biases) or not weights:
            raise ValueError("need one bias per weight matrix, and at least one layer")
        self.activation = activation
        self.out_tanh = out_tanh
        self.dropout = float(dropout)
        keep = 1.0 - self.dropout
        ws = []
        for i, w in enumerate(weights):
            w = np.asarray(w, dtype=np.float32)
            if i > 0 and self.dropout > 0:
                w = w / np.float32(keep)
            ws.append(np.ascontiguousarray(w))
        self.weights = ws
        """Per layer ``(in, out)`` (or ``(M, in, out)``), float32, dropout rescaling folded."""
        self.biases = [np.ascontiguousarray(b, dtype=np.float32) for b in biases]
        """Per layer ``(out,)`` (or ``(M, 1, out)``), float32."""
        self.members = int(ws[0].shape[0]) if ws[0].ndim == 3 else 0
        """Networks in the stack (0: a single network)."""
        self.in_dim = int(ws[0].shape[-2])
        self.out_dim = int(ws[-1].shape[-1])
        last = len(ws) - 1
        self.layers = [
            _fold(w, b, carry=i < last)
            for i, (w, b) in enumerate(zip(ws, self.biases, strict=True))
        ]
        """Per layer the folded ``[[W, 0], [b, 1]]`` (``[[W], [b]]`` for the last layer):
        ``(in + 1, out + 1)``, or ``(M, in + 1, out + 1)`` for a stack."""
        self._plans: dict[tuple[int, ...], _Plan] = {}
        self._row_plans: dict[int, _Plan] = {}

    @classmethod
    def from_torch(cls, module: nn.Module) -> FastMLP:
        """Convert a :class:`~aril.learn.nets.Policy`, :class:`~aril.learn.nets.Dynamics`,
        :class:`~aril.learn.nets.DenoisingAutoencoder` or :class:`~aril.learn.nets.PolicyEnsemble`
        (an ensemble becomes a stack)."""
        out_tanh = isinstance(module, Policy | PolicyEnsemble)
        with torch.no_grad():
            if isinstance(module, PolicyEnsemble):
                ws = [w.detach().numpy() for w in module.weights]
                bs = [b.detach().numpy() for b in module.biases]
                return cls(ws, bs, module.activation, out_tanh=True)
            lins = [m for m in module.body if isinstance(m, nn.Linear)]
            ws = [lin.weight.detach().numpy().T for lin in lins]
            bs = [lin.bias.detach().numpy() for lin in lins]
        return cls(
            ws, bs, module.activation, out_tanh=out_tanh, dropout=getattr(module, "dropout", 0.0)
        )

    def _raw(self) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """float64 weights and biases with the dropout rescaling undone (the constructor's
        input), for building a modified copy."""
        ws = [w.astype(np.float64) for w in self.weights]
        bs = [b.astype(np.float64) for b in self.biases]
        if self.dropout > 0:
            keep = 1.0 - self.dropout
            ws = [w if i == 0 else w * keep for i, w in enumerate(ws)]
        return ws, bs

    def with_output_affine(self, scale: np.ndarray, shift: np.ndarray) -> FastMLP:
        """The same network with ``y * scale + shift`` folded into its last layer."""
        ws, bs = self._raw()
        scale = np.asarray(scale, dtype=np.float64)
        ws[-1] = ws[-1] * scale
        bs[-1] = bs[-1] * scale + np.asarray(shift, dtype=np.float64)
        return FastMLP(ws, bs, self.activation, self.out_tanh, self.dropout)

    def with_input_rows(self, rows: Sequence[int], in_dim: int) -> FastMLP:
        """The same network reading a wider input: its input ``i`` is input ``rows[i]`` of an
        ``in_dim``-wide vector, and the other inputs are ignored (zero weights).

        Lets several networks read one shared row layout (see :class:`FastNets`).
        """
        ws, bs = self._raw()
        rows = np.asarray(rows, dtype=np.intp)
        if rows.shape != (self.in_dim,) or len(set(rows.tolist())) != rows.size:
            raise ValueError(f"rows must name {self.in_dim} distinct inputs, got {rows.tolist()}")
        w0 = np.zeros((*ws[0].shape[:-2], in_dim, ws[0].shape[-1]))
        w0[..., rows, :] = ws[0]
        ws[0] = w0
        return FastMLP(ws, bs, self.activation, self.out_tanh, self.dropout)

    def _plan(self, lead: tuple[int, ...]) -> _Plan:
        plan = self._plans.get(lead)
        if plan is None:
            plan = _Plan(self, lead)
            # Small batches recur at every control step: keep their buffers. A large batch
            # (train-set statistics, thousands of rows) is rare and its buffers are tens of
            # MB: allocate them per call, which costs little next to its products.
            if int(np.prod(lead)) <= self.CACHE_ROWS:
                self._plans[lead] = plan
        return plan

    def __call__(self, x: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """Forward ``x`` (``(..., in)``; a stack also takes ``(M, B, in)``, one row block per
        member, or ``(B, in)``, broadcast to every member).

        Returns:
            ``(..., out)``, or ``(M, B, out)`` for a stack: a reused buffer (see the class note).
        """
        if x.shape[-1] != self.in_dim:
            raise ValueError(f"expected inputs of width {self.in_dim}, got shape {x.shape}")
        plan = self._plan(x.shape[:-1])
        plan.aug[..., :-1] = x
        return plan.run(plan.aug2, 0, rng, self.out_tanh)

    def forward(
        self,
        xa: np.ndarray,
        rng: np.random.Generator | None = None,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """Forward rows that already end in the constant 1 (``(B, in + 1)``, float32).

        The fused paths of :class:`FastNets` keep their rows in this form, so that
        no input copy is needed. ``out``, if given, receives the output (e.g. a slice of a
        row buffer); otherwise a reused buffer is returned.
        """
        plan = self._row_plans.get(xa.shape[0])
        if plan is None:
            if xa.ndim != 2 or xa.shape[1] != self.in_dim + 1:
                raise ValueError(f"expected (B, {self.in_dim + 1}) rows, got shape {xa.shape}")
            plan = self._plan(xa.shape[:1])
            if xa.shape[0] <= self.CACHE_ROWS:
                self._row_plans[xa.shape[0]] = plan
        # (A later call with a wrong width fails in the first matrix product.)
        if out is None:
            return plan.run(xa, 0, rng, self.out_tanh)
        res = plan.run(xa, 0, rng, False)
        if self.out_tanh:
            np.tanh(res, out=out)
        else:
            np.copyto(out, res)
        return out

    def sample(self, x: np.ndarray, passes: int, rng: np.random.Generator) -> np.ndarray:
        """``passes`` stochastic (dropout) passes over rows ``x`` that end in the constant 1.

        Equals :meth:`__call__` on ``x`` broadcast to ``(passes, B, in)`` with the same
        ``rng``: the masks are drawn in the same shapes and order. The first layer's
        pre-activation is the same for every pass, so it is computed once for the B rows.

        Returns:
            ``(passes, B, out)``: a reused buffer.
        """
        if self.dropout <= 0 or self.members:
            raise ValueError("sample() is for a single network trained with dropout")
        if x.ndim != 2 or x.shape[1] != self.in_dim + 1:
            raise ValueError(f"expected (B, {self.in_dim + 1}) rows, got shape {x.shape}")
        b = x.shape[0]
        plan, once = self._plan((passes, b)), self._plan((b,))
        w, first, helper, helper2 = once.hidden[0]
        x.dot(w, out=first)
        once._activate(first, helper, helper2)
        h = plan.hidden[0][1]
        h.reshape(passes, b, -1)[...] = first  # every pass starts alike; the masks differ
        _drop(h, plan.masks[0], rng, self.dropout)
        return plan.run(h, 1, rng, self.out_tanh)


def _fold(w: np.ndarray, b: np.ndarray, carry: bool) -> np.ndarray:
    """``[[W], [b]]`` (``(.., in + 1, out)``), plus the carrier column ``[0, .., 0, 1]`` when
    ``carry`` (``(.., in + 1, out + 1)``)."""
    lead = w.shape[:-2]
    n_in, n_out = w.shape[-2:]
    f = np.zeros((*lead, n_in + 1, n_out + int(carry)), dtype=np.float32)
    f[..., :n_in, :n_out] = w
    f[..., n_in, :n_out] = b.reshape(*lead, n_out)
    if carry:
        f[..., n_in, n_out] = 1.0
    return f


# --- a bundle's networks ----------------------------------------------------------------------


class FastNets:
    """The bundle's networks in numpy form, for cheap batched inference in normalised space.

    Built once per bundle (:attr:`aril.learn.bundle.ModelBundle.fast`).

    **Work rows.** The per-step paths (acting, scoring, imagined rollouts) keep each state in
    one float32 row ``[a (4) | x_n (D) | 1]``: an action slot, the normalised state (non-goal
    features, then the goal) and the constant 1 that carries the biases (:class:`FastMLP`).
    The policy and the DAE read the row's ``[x_n | 1]`` tail in place; the policy writes its
    action into the slot, and the row-layout dynamics model (:attr:`dynamics_rows`) reads
    action and non-goal state from the same row. An imagined
    step therefore copies nothing but the state update, and a state is normalised once per
    control step however many networks look at it. Acting and scoring the same states use
    the same row layout, so the action of a rollout's first step is bit-identical to
    :meth:`act`.

    The dynamics models have the delta de-normalisation folded in: they map a state straight
    to the change of its *state-normalised* non-goal features, so that an imagined rollout
    never leaves normalised space.
    """

    def __init__(self, bundle: TrainedNets) -> None:
        s, d = bundle.state_normalizer, bundle.delta_normalizer
        dim = bundle.spec.state_dim
        ng = dim - bundle.spec.goal_dim
        self.a = bundle.spec.action_dim
        """Size of an action (the first floats of a work row)."""
        self.spec = bundle.spec
        """The task (its action bounds map the policy's unit actions to the env's)."""
        self.dim = dim
        """Number of state features."""
        self.n_free = ng
        """Number of non-goal features (the goal is the last ``goal_dim``)."""
        self.width = self.a + dim + 1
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
                [*range(self.a, self.a + ng), *range(self.a)], self.width - 1
            )
        self.mc_dropout = (
            FastMLP.from_torch(bundle.mc_dropout) if bundle.mc_dropout is not None else None
        )
        self.ensemble = FastMLP.from_torch(bundle.ensemble) if bundle.ensemble is not None else None
        self.rnd_target: FastMLP | None = None
        """RND's fixed random target on ``[x_n | 1]`` rows (``None``: no RND baseline)."""
        self.rnd_predictor: FastMLP | None = None
        """RND's trained predictor, on the same rows."""
        if bundle.rnd is not None:
            self.rnd_target = FastMLP.from_torch(bundle.rnd.target)
            self.rnd_predictor = FastMLP.from_torch(bundle.rnd.predictor)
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
        self.normalize(states, out=r[:, self.a : -1])
        return r

    def state_part(self, rows: np.ndarray) -> np.ndarray:
        """The ``[x_n | 1]`` tail of work rows: the input of policy, DAE and baselines."""
        return rows[:, self.a :]

    def action_part(self, rows: np.ndarray) -> np.ndarray:
        """The action slots ``(B, action_dim)`` of work rows, in unit actions
        (:meth:`env_actions` maps them to the env's)."""
        return rows[:, : self.a]

    def act_rows(self, rows: np.ndarray) -> np.ndarray:
        """The policy's actions for work rows ``(B, width)``, written into their action
        slots; returns that ``(B, action_dim)`` float32 view of unit actions."""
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
        x = rows[:, self.a :]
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

    def rnd_error_rows(self, rows: np.ndarray) -> np.ndarray:
        """RND's squared prediction error ``sum_j (f(x)_j - f^(x)_j)^2`` of work rows
        ``(N, width)`` (new float64 array)."""
        if self.rnd_target is None or self.rnd_predictor is None:
            raise ValueError("this model bundle has no rnd network")
        x = self.state_part(rows)
        d = self.rnd_predictor.forward(x).astype(np.float64)
        d -= self.rnd_target.forward(x)
        return np.einsum("ij,ij->i", d, d)

    def rollout(self, states: np.ndarray, horizon: int) -> np.ndarray:
        """An imagined rollout of ``horizon`` steps from raw states ``(B, D)``.

        Returns:
            Work rows ``(horizon + 1, B, width)`` (a reused buffer): block ``t`` holds the
            imagined state ``t`` (0: the real one) and, for ``t < horizon``, the policy's
            action in it. The goal is carried unchanged.
        """
        b, a, ng = states.shape[0], self.a, self.n_free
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
        :meth:`aril.learn.bundle.Normalizer.normalize`, which is what the torch networks are fed.
        """
        b = states.shape[0]
        if out is None:
            out = np.empty((b, self.dim), dtype=np.float32)
        tmp = self._cached(self._centred, b, b, lambda: np.empty((b, self.dim)))
        np.subtract(states, self.mean, out=tmp)
        np.divide(tmp, self.std, out=out)
        return out

    def act(self, states: np.ndarray) -> np.ndarray:
        """The policy's env actions ``(B, action_dim)`` float64 for raw states ``(B, D)``
        (new array)."""
        return self.env_actions(self.act_rows(self.rows(states)))

    def env_actions(self, units: np.ndarray) -> np.ndarray:
        """Unit actions (an action slot, the policy's output) as the env's actions, float64
        (:mod:`aril.learn.actions`: for a [-1, 1] task, the same numbers)."""
        return from_unit(self.spec, units)

    def dae_error(self, xn: np.ndarray) -> np.ndarray:
        """The denoising error of normalised states ``(B, D)`` (new array)."""
        r = self.new_rows(xn.shape[0])
        r[:, self.a : -1] = xn
        return self.dae_error_rows(r)

    def step(self, xn: np.ndarray, actions: np.ndarray) -> None:
        """Advance normalised states ``xn`` ``(B, D)`` one imagined step in place (goal
        unchanged)."""
        b = xn.shape[0]
        r = self._cached(self._step_rows, b, b, lambda: self.new_rows(b))
        r[:, self.a : -1] = xn
        r[:, : self.a] = actions
        if self.dynamics_rows is None:
            raise ValueError(NO_DYNAMICS)
        xn[:, : self.n_free] += self.dynamics_rows.forward(r)


__all__ = ["NO_DYNAMICS", "FastMLP", "FastNets"]
