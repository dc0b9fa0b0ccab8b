"""The three networks of the paper and their fast numpy inference form.

Training uses the torch modules (:class:`Policy`, :class:`Dynamics`,
:class:`DenoisingAutoencoder`, :class:`PolicyEnsemble`). Inference, which runs at every control
step and inside imagined rollouts, uses :class:`FastMLP`: the same weights as contiguous
float32 numpy arrays with the biases folded in, evaluated with preallocated buffers and no
autograd. At batch 1 a torch call costs several microseconds per operator (~7 us for one
``nn.Linear``); a numpy call costs 0.3-1.4 us, which is what keeps a monitor step with the
DAE at a few percent of an env step.

Every network here works on *normalised* inputs (see :class:`aril.fit.Normalizer`); the
:class:`aril.fit.ModelBundle` owns the normalisers and converts raw flat states.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from aril import config

_ACTIVATION_MODULES: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}

ACTIVATIONS: dict[str, type[nn.Module]] = {n: _ACTIVATION_MODULES[n] for n in config.ACTIVATIONS}
"""Hidden-layer activations by name (a config stores the name; the names live in
:data:`aril.config.ACTIVATIONS` so that a config validates without importing torch)."""


def mlp(
    in_dim: int,
    hidden: Sequence[int],
    out_dim: int,
    activation: str = "relu",
    dropout: float = 0.0,
) -> nn.Sequential:
    """A fully connected network: ``Linear -> act [-> Dropout]`` per hidden layer, then ``Linear``.

    Args:
        in_dim: input size.
        hidden: width of each hidden layer, e.g. ``(128, 128)`` for two layers of 128.
        out_dim: output size (the last layer is linear).
        activation: a key of :data:`ACTIVATIONS`.
        dropout: dropout probability after each hidden activation (0 for none).
    """
    if activation not in ACTIVATIONS:
        raise ValueError(f"unknown activation {activation!r}; valid: {', '.join(ACTIVATIONS)}")
    if not 0.0 <= dropout < 1.0:
        raise ValueError(f"dropout must be in [0, 1), got {dropout}")
    layers: list[nn.Module] = []
    d = in_dim
    for h in hidden:
        layers += [nn.Linear(d, h), ACTIVATIONS[activation]()]
        if dropout > 0:
            layers.append(nn.Dropout(dropout))
        d = h
    layers.append(nn.Linear(d, out_dim))
    return nn.Sequential(*layers)


class Policy(nn.Module):
    """Behavioural-cloning policy: normalised state (goal included) -> action in [-1, 1].

    The tanh output keeps every action inside the Fetch action box by construction.
    """

    def __init__(
        self,
        state_dim: int,
        hidden: Sequence[int],
        action_dim: int = 4,
        activation: str = "relu",
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        self.dropout = float(dropout)
        self.activation = activation
        self.body = mlp(state_dim, hidden, action_dim, activation, dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Actions ``(B, action_dim)`` for normalised states ``(B, state_dim)``."""
        return torch.tanh(self.body(x))


class PolicyEnsemble(nn.Module):
    """``members`` policies of one architecture, stored as stacked weights.

    Evaluating the members as one batched matrix product (``baddbmm``) instead of a loop is
    what makes training and scoring the ensemble baseline cost little more than one policy.
    Input ``(M, B, state_dim)`` gives member ``m`` its own rows (bootstrap training);
    input ``(B, state_dim)`` is broadcast to every member.
    """

    def __init__(
        self,
        members: int,
        state_dim: int,
        hidden: Sequence[int],
        action_dim: int = 4,
        activation: str = "relu",
    ) -> None:
        super().__init__()
        if members < 1:
            raise ValueError(f"an ensemble needs at least one member, got {members}")
        self.members = int(members)
        self.activation = activation
        self.act = ACTIVATIONS[activation]()
        sizes = [state_dim, *hidden, action_dim]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for d_in, d_out in itertools.pairwise(sizes):
            # Each member gets nn.Linear's default initialisation, drawn independently.
            ws, bs = [], []
            for _ in range(members):
                lin = nn.Linear(d_in, d_out)
                ws.append(lin.weight.detach().T.clone())
                bs.append(lin.bias.detach().clone())
            self.weights.append(nn.Parameter(torch.stack(ws)))  # (M, in, out)
            self.biases.append(nn.Parameter(torch.stack(bs)[:, None, :]))  # (M, 1, out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Actions ``(M, B, action_dim)``."""
        h = x if x.dim() == 3 else x.expand(self.members, *x.shape)
        n = len(self.weights)
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = torch.baddbmm(b, h, w)
            if i < n - 1:
                h = self.act(h)
        return torch.tanh(h)


class Dynamics(nn.Module):
    """Learned dynamics: (normalised non-goal state, action) -> normalised state difference.

    The next state is ``s + delta`` (Nagabandi et al. 2018, as in the paper). The desired
    goal is neither an input nor an output: physics does not depend on it, and it does not
    change within an episode, so the bundle carries it through unchanged.
    """

    def __init__(
        self,
        state_dim: int,
        hidden: Sequence[int],
        action_dim: int = 4,
        activation: str = "relu",
    ) -> None:
        super().__init__()
        self.activation = activation
        self.body = mlp(state_dim + action_dim, hidden, state_dim, activation)

    def forward(self, x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """Normalised deltas ``(B, state_dim)`` of states ``(B, state_dim)``, actions ``(B, 4)``."""
        return self.body(torch.cat([x, a], dim=-1))


class DenoisingAutoencoder(nn.Module):
    """The paper's uncertainty network ``g``: reconstructs a clean normalised state.

    Training corrupts the input with Gaussian noise (:func:`aril.fit.train_dae`); scoring
    feeds the clean state and reads the denoising error ``sum_i (x_i - g(x)_i)^2``.
    """

    def __init__(self, dim: int, hidden: Sequence[int], activation: str = "relu") -> None:
        super().__init__()
        self.activation = activation
        self.body = mlp(dim, hidden, dim, activation)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Reconstruction ``(B, dim)`` of normalised states ``(B, dim)``."""
        return self.body(x)


# --- numpy inference ------------------------------------------------------------------------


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
        """Convert a :class:`Policy`, :class:`Dynamics`, :class:`DenoisingAutoencoder` or
        :class:`PolicyEnsemble` (an ensemble becomes a stack)."""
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

        Lets several networks read one shared row layout (see :class:`aril.fit.FastNets`).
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

        The fused paths of :class:`aril.fit.FastNets` keep their rows in this form, so that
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


__all__ = [
    "ACTIVATIONS",
    "DenoisingAutoencoder",
    "Dynamics",
    "FastMLP",
    "Policy",
    "PolicyEnsemble",
    "mlp",
]
