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
==========================  ============================================================

The loss's gradient is a product of ``d`` and a power of two times ``1 / n``, rounded once
either way, so the weights after any number of steps are the ones autograd gives, bit for bit
(``tests/test_fast_mlp.py``; the pinned weights of ``tests/test_fit.py``). Networks with
dropout, another activation (ReLU, tanh and ELU are written out) or another shape (the
ensemble, RND) train with autograd.
"""

from __future__ import annotations

import torch
from torch import nn

from aril.nets import DenoisingAutoencoder, Dynamics, Policy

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
        one = torch.ones((), dtype=d.dtype)
        return (mean_squared(d, per_row) if value else None), d * ((one / n) * 2)


def mean_squared(d: torch.Tensor, per_row: bool) -> torch.Tensor:
    """``mean(d ** 2)``, or with ``per_row`` the mean over rows of ``sum(d ** 2, 1)``: the
    losses of the training loops, with autograd or without."""
    sq = d**2
    return torch.mean(torch.sum(sq, dim=1)) if per_row else torch.mean(sq)


class MlpStep:
    """One network's forward (activations kept) and backward (``p.grad`` set), by hand.

    Build it with :meth:`of`; ``None`` there means the network trains with autograd."""

    def __init__(self, body: nn.Sequential, out_tanh: bool) -> None:
        mods = list(body)
        # Each linear layer and the activation module after it (None after the last).
        self.layers = [
            (mods[k], mods[k + 1] if k + 1 < len(mods) else None) for k in range(0, len(mods), 2)
        ]
        self.out_tanh = out_tanh
        self.saved: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []

    @classmethod
    def of(cls, net: nn.Module) -> MlpStep | None:
        """The step of a :class:`~aril.nets.Policy` without dropout, a
        :class:`~aril.nets.Dynamics` or a :class:`~aril.nets.DenoisingAutoencoder` whose
        hidden activations are ReLU, tanh or ELU; ``None`` for any other network."""
        if isinstance(net, Policy):
            if net.dropout:
                return None
            out_tanh = True
        elif isinstance(net, (Dynamics, DenoisingAutoencoder)):
            out_tanh = False
        else:
            return None
        mods = list(net.body)
        linear, acts = mods[::2], mods[1::2]
        if not all(type(m) is nn.Linear and m.bias is not None for m in linear):
            return None
        if len(linear) != len(acts) + 1 or not all(type(m) in _ACTIVATIONS for m in acts):
            return None
        return cls(net.body, out_tanh)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """The network's output for the 2-D input ``x``, as ``net(x)`` computes it."""
        self.saved = []
        h = x
        with torch.no_grad():
            for k, (lin, act) in enumerate(self.layers):
                z = torch.addmm(lin.bias, h, lin.weight.t())
                if act is not None:
                    out = act(z)
                elif self.out_tanh and k == len(self.layers) - 1:
                    out = torch.tanh(z)
                else:
                    out = z
                self.saved.append((h, z, out))
                h = out
        return h

    def backward(self, grad: torch.Tensor) -> None:
        """Set every parameter's ``.grad`` from ``grad``, the loss's gradient with respect to
        the last :meth:`forward`'s output."""
        g = grad
        last = len(self.layers) - 1
        with torch.no_grad():
            for k in range(last, -1, -1):
                (lin, act), (h, z, out) = self.layers[k], self.saved[k]
                if isinstance(act, nn.ReLU):
                    g = _THRESHOLD_BACKWARD(g, out, 0)
                elif isinstance(act, nn.Tanh) or (act is None and self.out_tanh and k == last):
                    g = _TANH_BACKWARD(g, out)
                elif isinstance(act, nn.ELU):
                    g = _ELU_BACKWARD(g, act.alpha, 1, 1, False, z)
                lin.weight.grad = torch.mm(g.t(), h)
                lin.bias.grad = g.sum(0)
                if k:
                    g = torch.mm(g, lin.weight)
        self.saved = []


__all__ = ["MlpStep", "squared_error"]
