"""The training loop's Adam step (:class:`aril.learn.fast_adam.AdamStep`): the same weights as
``torch.optim.Adam(..., fused=True).step()``, bit for bit, without building the optimiser."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from aril.learn.fast_adam import AdamStep
from aril.learn.train import _rows


def _train(mode: str, frozen: bool = False, gap: bool = False) -> list[torch.Tensor]:
    """Six steps of one net: ``mode`` "optim" (``torch.optim.Adam``), "fast" (AdamStep's
    kernels) or "fallback" (AdamStep refused after its second step)."""
    gen = torch.Generator().manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(5, 4), torch.nn.ELU(), torch.nn.Linear(4, 3))
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.randn(p.shape, generator=gen))
    if frozen:  # a parameter that never trains (as RND's target): no gradient, ever
        net[2].bias.requires_grad_(False)
    x, y = torch.randn(32, 5, generator=gen), torch.randn(32, 3, generator=gen)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2, fused=True) if mode == "optim" else None
    adam = AdamStep(net.parameters(), lr=1e-2)
    assert adam.fast
    for step in range(6):
        lr = 1e-2 * 0.5**step
        i = torch.randperm(32, generator=gen)[:8]
        loss = torch.mean((net(_rows(x, i)) - _rows(y, i)) ** 2)
        if mode == "fallback" and step == 2:
            adam.fast = False  # as after a refused kernel call
        if opt is not None:
            opt.param_groups[0]["lr"] = lr
            opt.zero_grad(set_to_none=True)
        else:
            adam.lr = lr
            adam.zero_grad()
        loss.backward()
        if gap and step in (1, 2):  # a step where the first layer has no gradient
            net[0].weight.grad = None
        (opt or adam).step()
    assert (adam.opt is not None) == (mode == "fallback")
    return [p.detach().clone() for p in net.parameters()]


@pytest.mark.parametrize("mode", ["fast", "fallback"])
@pytest.mark.parametrize("frozen", [False, True])
@pytest.mark.parametrize("gap", [False, True])
def test_adam_step_is_bit_identical_to_the_optimizer(mode, frozen, gap):
    ref, got = _train("optim", frozen, gap), _train(mode, frozen, gap)
    assert all(torch.equal(a, b) for a, b in zip(ref, got, strict=True))
    # and the gap matters: without the same skipped steps the weights differ
    if gap:
        other = _train(mode, frozen, gap=False)
        assert not all(torch.equal(a, b) for a, b in zip(got, other, strict=True))


def test_adam_step_builds_no_optimizer_and_imports_no_dynamo():
    """The point of building no ``torch.optim`` optimiser: the first one a process builds
    imports ``torch._dynamo`` (seconds). A fresh interpreter trains a net and checks."""
    code = (
        "import sys, torch\n"
        "from aril.learn.fast_adam import AdamStep\n"
        "net = torch.nn.Linear(3, 2)\n"
        "adam = AdamStep(net.parameters(), 1e-3)\n"
        "for _ in range(3):\n"
        "    adam.zero_grad(); net(torch.ones(4, 3)).sum().backward(); adam.step()\n"
        "assert adam.opt is None and len(adam.moments) == 2\n"
        "print('torch._dynamo' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_rows_is_advanced_indexing():
    x = torch.arange(12.0).reshape(6, 2)
    i = torch.tensor([4, 0, 4])
    assert torch.equal(_rows(x, i), x[i])
