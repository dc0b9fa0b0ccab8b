"""The three networks of the paper (and the baselines), as torch modules.

Training uses these modules (:class:`Policy`, :class:`Dynamics`,
:class:`DenoisingAutoencoder`, :class:`PolicyEnsemble`); inference converts them to numpy
(:mod:`aril.learn.inference`), which is far cheaper per call at the batch sizes of a control loop.

Every network here works on *normalised* inputs (see :class:`aril.learn.bundle.Normalizer`); the
:class:`aril.learn.bundle.ModelBundle` owns the normalisers and converts raw flat states.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch
from torch import nn

from aril.learn import config

ACTION_DIM = 4
"""Fetch action: end-effector displacement (3) and gripper (1)."""

_ACTIVATION_MODULES: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}

ACTIVATIONS: dict[str, type[nn.Module]] = {n: _ACTIVATION_MODULES[n] for n in config.ACTIVATIONS}
"""Hidden-layer activations by name (a config stores the name; the names live in
:data:`aril.learn.config.ACTIVATIONS` so that a config validates without importing torch)."""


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
        action_dim: int = ACTION_DIM,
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
        action_dim: int = ACTION_DIM,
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
        action_dim: int = ACTION_DIM,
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

    Training corrupts the input with Gaussian noise (:func:`aril.learn.train.train_dae`); scoring
    feeds the clean state and reads the denoising error ``sum_i (x_i - g(x)_i)^2``.
    """

    def __init__(self, dim: int, hidden: Sequence[int], activation: str = "relu") -> None:
        super().__init__()
        self.activation = activation
        self.body = mlp(dim, hidden, dim, activation)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Reconstruction ``(B, dim)`` of normalised states ``(B, dim)``."""
        return self.body(x)


class FeatureNet(nn.Module):
    """A plain MLP from normalised states to an embedding (half of :class:`RandomDistillation`)."""

    def __init__(self, dim: int, hidden: Sequence[int], out_dim: int, activation: str) -> None:
        super().__init__()
        self.activation = activation
        self.body = mlp(dim, hidden, out_dim, activation)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Embeddings ``(B, out_dim)`` of normalised states ``(B, dim)``."""
        return self.body(x)


class RandomDistillation(nn.Module):
    """Random network distillation (Burda et al. 2019): a fixed, randomly initialised
    :attr:`target` and a :attr:`predictor` of the same shape trained to reproduce it on the
    training states. Where the predictor has seen data it matches the target; elsewhere it
    has no reason to, so the squared prediction error is a novelty score.

    The target's weights never train (``requires_grad`` is off), but they are saved with the
    bundle: a fresh random target would not match the trained predictor.
    """

    def __init__(self, dim: int, hidden: Sequence[int], out_dim: int, activation: str) -> None:
        super().__init__()
        self.activation = activation
        self.target = FeatureNet(dim, hidden, out_dim, activation)
        self.predictor = FeatureNet(dim, hidden, out_dim, activation)
        for p in self.target.parameters():
            p.requires_grad_(False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Squared prediction error ``sum_j (f(x)_j - f^(x)_j)^2`` ``(B,)`` of normalised
        states ``(B, dim)``."""
        return torch.sum((self.predictor(x) - self.target(x)) ** 2, dim=1)


__all__ = [
    "ACTION_DIM",
    "ACTIVATIONS",
    "DenoisingAutoencoder",
    "Dynamics",
    "FeatureNet",
    "Policy",
    "PolicyEnsemble",
    "RandomDistillation",
    "mlp",
]
