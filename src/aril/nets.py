"""The three networks of the paper and their fast numpy inference form.

Training uses the torch modules (:class:`Policy`, :class:`Dynamics`,
:class:`DenoisingAutoencoder`, :class:`PolicyEnsemble`). Inference, which runs at every control
step and inside imagined rollouts, uses :class:`FastMLP`: the same weights as contiguous
float32 numpy arrays, evaluated with preallocated buffers and no autograd. At batch 1 a torch
call costs several microseconds per operator; numpy's costs about one, which is what keeps a
DAE score far below the 1 ms of an env step.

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


class FastMLP:
    """Allocation-free float32 numpy forward pass of a trained MLP (or stack of MLPs).

    Output buffers are allocated once per input batch shape and reused, so the array
    returned by :meth:`__call__` is overwritten by the next call with the same shape:
    copy it if you keep it. Not thread-safe (one instance per thread).

    Args:
        weights: per layer, ``(in, out)`` or, for a stack of ``M`` networks, ``(M, in, out)``.
        biases: per layer, ``(out,)`` or ``(M, 1, out)``.
        activation: hidden activation name (``relu``, ``tanh`` or ``elu``).
        out_tanh: apply tanh to the output (policies).
        dropout: if > 0, :meth:`__call__` takes an ``rng`` and drops hidden units with this
            probability (MC dropout); the 1/(1-p) rescaling is folded into the next layer.
    """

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
        self.biases = [np.ascontiguousarray(b, dtype=np.float32) for b in biases]
        self.in_dim = self.weights[0].shape[-2]
        self.out_dim = self.weights[-1].shape[-1]
        self._plans: dict[tuple[int, ...], list[tuple[np.ndarray, ...]]] = {}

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

    def with_output_affine(self, scale: np.ndarray, shift: np.ndarray) -> FastMLP:
        """The same network with ``y * scale + shift`` folded into its last layer."""
        scale = np.asarray(scale, dtype=np.float64)
        ws = [w.astype(np.float64) for w in self.weights]
        bs = [b.astype(np.float64) for b in self.biases]
        if self.dropout > 0:  # undo the folded rescaling; the constructor applies it again
            keep = 1.0 - self.dropout
            ws = [w if i == 0 else w * keep for i, w in enumerate(ws)]
        ws[-1] = ws[-1] * scale
        bs[-1] = bs[-1] * scale + np.asarray(shift, dtype=np.float64)
        return FastMLP(ws, bs, self.activation, self.out_tanh, self.dropout)

    def _plan(self, shape: tuple[int, ...]) -> list[tuple[np.ndarray, ...]]:
        """Per layer ``(w, b, out, scratch)`` for inputs of ``shape``, built once."""
        plan = self._plans.get(shape)
        if plan is None:
            lead = shape[:-1]
            if self.weights[0].ndim == 3 and len(lead) == 1:
                lead = (self.weights[0].shape[0], *lead)
            plan = []
            for w, b in zip(self.weights, self.biases, strict=True):
                out = np.empty((*lead, w.shape[-1]), dtype=np.float32)
                plan.append((w, b, out, np.empty_like(out)))
            self._plans[shape] = plan
        return plan

    def __call__(self, x: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """Forward ``x`` (float32, ``(B, in)``; for a stack also ``(M, B, in)``).

        Returns:
            ``(B, out)``, or ``(M, B, out)`` for a stack: a reused buffer (see the class note).
        """
        plan = self._plan(x.shape)
        if self.dropout > 0 and rng is None:
            raise ValueError("a dropout network needs an rng to sample its masks")
        act = self.activation
        keep = np.float32(1.0 - self.dropout)
        h = x
        for w, b, out, scratch in plan[:-1]:
            np.matmul(h, w, out=out)
            out += b
            if act == "relu":
                np.maximum(out, 0.0, out=out)
            elif act == "tanh":
                np.tanh(out, out=out)
            else:  # elu (alpha 1, torch's default): max(h, expm1(min(h, 0))), as e^h - 1 > h
                np.minimum(out, 0.0, out=scratch)
                np.expm1(scratch, out=scratch)
                np.maximum(out, scratch, out=out)
            if rng is not None and self.dropout > 0:
                # Inverted dropout; the 1/keep rescaling is folded into the next layer.
                rng.random(out=scratch, dtype=np.float32)
                np.less(scratch, keep, out=scratch)
                out *= scratch
            h = out
        w, b, out, _ = plan[-1]
        np.matmul(h, w, out=out)
        out += b
        if self.out_tanh:
            np.tanh(out, out=out)
        return out


__all__ = [
    "ACTIVATIONS",
    "DenoisingAutoencoder",
    "Dynamics",
    "FastMLP",
    "Policy",
    "PolicyEnsemble",
    "mlp",
]
