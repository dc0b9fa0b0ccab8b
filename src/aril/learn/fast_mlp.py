"""A training step of aril's plain MLPs without autograd: the forward, the squared-error
loss and the backward written out with the kernels autograd itself would call.

At aril's sizes (a DAE of 31-8-8-31, a policy of 31-128-128-4) a training step is a few
hundred microseconds of arithmetic, and autograd's graph adds about as much again: a node, a
saved-tensor check, a ``detach`` and a gradient accumulation per operation, and for the
loss's ``mean``/``sum`` a gradient expanded with stride 0 that the element-wise kernels then
read slowly. :class:`MlpStep` keeps the activations of one forward and computes every
gradient with the same calls, on the same layouts, as the backward formulas of torch's
autograd (``derivatives.yaml`` and ``FunctionsManual.cpp``):

==========================  ============================================================
operation                   gradients
==========================  ============================================================
``addmm(b, h, W.t())``      ``gW = mm(g.t(), h)``, ``gb = g.sum(0)``, ``gh = mm(g, W)``
``relu(z)``                 ``threshold_backward(g, relu(z), 0)``
``tanh(z)``                 ``tanh_backward(g, tanh(z))``
``elu(z)``                  ``elu_backward(g, alpha, 1, 1, False, z)``
``mean(d ** 2)``            ``d * ((1 / numel) * 2)``: autograd's ``(1 / numel) * (2 d)``
``mean(sum(d ** 2, 1))``    ``d * ((1 / rows) * 2)``
``dropout(h, p)`` (train)   ``g * mask``, the mask drawn as ATen's dropout draws it
                            (``bernoulli_(1 - p)`` on the global generator, ``/ (1 - p)``)
==========================  ============================================================

The loss's gradient is a product of ``d`` and a power of two times ``1 / n``, rounded once
either way, so the weights after any number of steps are the ones autograd gives, bit for bit
(``tests/test_fast_mlp.py``; the pinned weights of ``tests/test_fit.py``). Networks with
another activation (ReLU, tanh and ELU are written out) or another shape (the ensemble, RND)
train with autograd.

The rest of a step's Python is trimmed the same way: the weights, their transposes and the
activations are looked up once per training, the loss's gradient scale is computed once per
batch size, :meth:`MlpStep.backward` returns the gradients for
:meth:`aril.learn.fast_adam.AdamStep.step` instead of setting ``.grad``, and
:func:`scaled_normal` draws a DAE batch's noise already scaled.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from aril.learn.nets import DenoisingAutoencoder, Dynamics, Policy

ENABLED = True
"""Whether the training loops use :class:`MlpStep` where they can (``False``: autograd
everywhere, as before; the bit-identity tests compare the two)."""

_ACTIVATIONS = (nn.ReLU, nn.Tanh, nn.ELU)
"""The hidden activations :class:`MlpStep` writes out."""
_THRESHOLD_BACKWARD = torch.ops.aten.threshold_backward.default
_TANH_BACKWARD = torch.ops.aten.tanh_backward.default
_ELU_BACKWARD = torch.ops.aten.elu_backward.default


def squared_error(
    pred: torch.Tensor, target: torch.Tensor, per_row: bool, value: bool = True
) -> tuple[torch.Tensor | None, torch.Tensor]:
    """The loss ``mean((pred - target) ** 2)`` (``per_row``: the mean over rows of the sum
    over columns) and its gradient with respect to ``pred``, as autograd would compute it.
    With ``value=False`` the loss itself is not computed (``None``): the gradient does not
    need it, and the training loops read it on a twentieth of their steps."""
    with torch.no_grad():
        d = pred - target
        n = d.shape[0] if per_row else d.numel()
        return (mean_squared(d, per_row) if value else None), d * _grad_scale(n, d.dtype)


_SCALES: dict[tuple[int, torch.dtype], torch.Tensor] = {}


def _grad_scale(n: int, dtype: torch.dtype) -> torch.Tensor:
    """``(1 / n) * 2`` as a 0-dim tensor of ``dtype``, computed once per ``n`` (the same
    two roundings every time; a training loop's batches all have one size)."""
    key = (n, dtype)
    scale = _SCALES.get(key)
    if scale is None:
        if len(_SCALES) > 256:
            _SCALES.clear()
        scale = _SCALES[key] = (torch.ones((), dtype=dtype) / n) * 2
    return scale


def mean_squared(d: torch.Tensor, per_row: bool) -> torch.Tensor:
    """``mean(d ** 2)``, or with ``per_row`` the mean over rows of ``sum(d ** 2, 1)``: the
    losses of the training loops, with autograd or without."""
    sq = d**2
    return torch.mean(torch.sum(sq, dim=1)) if per_row else torch.mean(sq)


def scaled_normal(shape: torch.Size, std: float, gen: torch.Generator) -> torch.Tensor:
    """``std * torch.randn(shape, generator=gen)``, bit for bit, in one kernel where it can.

    For 16 numbers or more torch's ``normal_`` ends its Box-Muller transform with one
    rounding of ``n * std + 0`` (a fused multiply-add, or a product and a sum of zero), the
    same float as ``std * n`` rounded, so ``normal_(0, std)`` saves the separate product (a
    DAE batch of 1024 x 31). Below 16 ``normal_`` works in double and rounds differently,
    so those multiply (``tests/test_fast_mlp.py`` under both kernel capabilities)."""
    if math.prod(shape) < 16:
        return std * torch.randn(shape, generator=gen)
    return torch.empty(shape).normal_(0.0, std, generator=gen)


class _Layer:
    """One linear layer of an :class:`MlpStep` and the activation after it, looked up once:
    the weight, its transpose (a view, so it follows Adam's in-place updates), the bias, the
    activation's kind (``"relu"``, ``"tanh"``, ``"elu"`` or ``None``) and the dropout after
    it, if any."""

    def __init__(
        self, lin: nn.Linear, act: nn.Module | None, out_tanh: bool, dropout: float = 0.0
    ) -> None:
        with torch.no_grad():
            self.weight, self.bias = lin.weight, lin.bias
            self.weight_t = lin.weight.t()
        self.dropout = float(dropout)
        """The probability of the ``nn.Dropout`` after the activation (0: none)."""
        self.alpha = 1.0
        self.kind: str | None = None
        if isinstance(act, nn.ReLU):
            self.kind = "relu"
        elif isinstance(act, nn.Tanh) or (act is None and out_tanh):
            self.kind = "tanh"
        elif isinstance(act, nn.ELU):
            self.kind, self.alpha = "elu", act.alpha


def _groups(body: nn.Sequential) -> list[tuple[nn.Linear, nn.Module | None, float]] | None:
    """``body`` as ``Linear (act [Dropout])* Linear``, every ``Linear`` with a bias: each
    linear layer with the activation after it (``None`` after the last) and the
    probability of the dropout after that (0 for none); ``None`` for any other pattern."""
    mods, k = list(body), 0
    out: list[tuple[nn.Linear, nn.Module | None, float]] = []
    while k < len(mods):
        lin = mods[k]
        if type(lin) is not nn.Linear or lin.bias is None:
            return None
        k += 1
        if k == len(mods):
            out.append((lin, None, 0.0))
            return out
        act = mods[k]
        if type(act) not in _ACTIVATIONS:
            return None
        k += 1
        drop = 0.0
        if k < len(mods) and type(mods[k]) is nn.Dropout:
            if mods[k].inplace:
                return None
            drop = float(mods[k].p)
            k += 1
        out.append((lin, act, drop))
    return None  # an activation (or dropout) after the last linear layer


class MlpStep:
    """One network's forward (activations kept) and backward (the gradients), by hand.

    Build it with :meth:`of`; ``None`` there means the network trains with autograd. The
    activations are called as the modules' own ``forward`` calls them (``torch.relu``,
    ``torch.tanh``, ``torch._C._nn.elu``), without the module call around them."""

    def __init__(
        self, groups: list[tuple[nn.Linear, nn.Module | None, float]], out_tanh: bool
    ) -> None:
        # Each linear layer, the activation after it and its dropout (see _groups).
        self.layers = [
            _Layer(lin, act, out_tanh and k == len(groups) - 1, drop)
            for k, (lin, act, drop) in enumerate(groups)
        ]
        self.params = [p for layer in self.layers for p in (layer.weight, layer.bias)]
        """The parameters, in the order of ``net.parameters()`` and of :meth:`backward`."""
        self.saved: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]] = []

    @classmethod
    def of(cls, net: nn.Module) -> MlpStep | None:
        """The step of a :class:`~aril.learn.nets.Policy` (with or without dropout), a
        :class:`~aril.learn.nets.Dynamics` or a :class:`~aril.learn.nets.DenoisingAutoencoder` whose
        hidden activations are ReLU, tanh or ELU; ``None`` for any other network."""
        if isinstance(net, Policy):
            out_tanh = True
        elif isinstance(net, (Dynamics, DenoisingAutoencoder)):
            out_tanh = False
        else:
            return None
        groups = _groups(net.body)
        if groups is None:
            return None
        step = cls(groups, out_tanh)
        trained = [p for p in net.parameters() if p.requires_grad]
        if len(trained) != len(step.params) or any(
            a is not b for a, b in zip(trained, step.params, strict=False)
        ):
            return None
        return step

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """The network's output for the 2-D input ``x``, as ``net(x)`` computes it in
        training mode (a dropout layer draws its mask from the global generator, as
        ``nn.Dropout`` does)."""
        saved = self.saved = []
        h = x
        with torch.no_grad():
            for layer in self.layers:
                z = torch.addmm(layer.bias, h, layer.weight_t)
                kind = layer.kind
                if kind == "relu":
                    out = torch.relu(z)
                elif kind == "tanh":
                    out = torch.tanh(z)
                elif kind == "elu":
                    out = torch._C._nn.elu(z, layer.alpha)
                else:
                    out = z
                noise = None
                if layer.dropout:
                    # ATen's dropout in training: a Bernoulli mask of the kept share,
                    # divided by that share, times the activation.
                    keep = 1.0 - layer.dropout
                    noise = torch.empty_like(out).bernoulli_(keep)
                    noise.div_(keep)
                saved.append((h, z, out, noise))
                h = out if noise is None else out * noise
        return h

    def backward(self, grad: torch.Tensor) -> list[torch.Tensor]:
        """The gradient of every parameter (in :attr:`params` order) from ``grad``, the
        loss's gradient with respect to the last :meth:`forward`'s output."""
        g = grad
        grads: list[torch.Tensor] = []
        with torch.no_grad():
            for k in range(len(self.layers) - 1, -1, -1):
                layer, (h, z, out, noise) = self.layers[k], self.saved[k]
                if noise is not None:
                    g = g * noise  # the product's gradient with respect to the activation
                kind = layer.kind
                if kind == "relu":
                    g = _THRESHOLD_BACKWARD(g, out, 0)
                elif kind == "tanh":
                    g = _TANH_BACKWARD(g, out)
                elif kind == "elu":
                    g = _ELU_BACKWARD(g, layer.alpha, 1, 1, False, z)
                grads += (g.sum(0), torch.mm(g.t(), h))
                if k:
                    g = torch.mm(g, layer.weight)
        self.saved = []
        grads.reverse()
        return grads


__all__ = ["MlpStep", "scaled_normal", "squared_error"]
