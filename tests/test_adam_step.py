"""The training loop's Adam step (:class:`aril.fast_adam.AdamStep`): the same weights as
``torch.optim.Adam(..., fused=True).step()``, bit for bit, without the optimiser's Python."""

from __future__ import annotations

import pytest
import torch

from aril.fast_adam import AdamStep
from aril.train import _rows


def _train(fast: bool, frozen: bool = False) -> list[torch.Tensor]:
    gen = torch.Generator().manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(5, 4), torch.nn.ELU(), torch.nn.Linear(4, 3))
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.randn(p.shape, generator=gen))
    if frozen:  # a parameter that never trains (as RND's target): no gradient, ever
        net[2].bias.requires_grad_(False)
    x, y = torch.randn(32, 5, generator=gen), torch.randn(32, 3, generator=gen)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2, fused=True)
    adam = AdamStep(opt)
    assert adam.fast
    for step in range(6):
        adam.group["lr"] = 1e-2 * 0.5**step
        i = torch.randperm(32, generator=gen)[:8]
        loss = torch.mean((net(_rows(x, i)) - _rows(y, i)) ** 2)
        if fast:
            adam.zero_grad()
            loss.backward()
            adam.step()
        else:
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
    return [p.detach().clone() for p in net.parameters()]


@pytest.mark.parametrize("frozen", [False, True])
def test_adam_step_is_bit_identical_to_the_optimizer(frozen):
    ref, got = _train(False, frozen), _train(True, frozen)
    assert all(torch.equal(a, b) for a, b in zip(ref, got, strict=True))


def test_adam_step_falls_back_for_other_optimizers():
    p = torch.nn.Parameter(torch.zeros(3))
    assert not AdamStep(torch.optim.Adam([p], lr=1e-3)).fast  # not fused
    assert not AdamStep(torch.optim.Adam([p], lr=1e-3, fused=True, weight_decay=0.1)).fast


def test_rows_is_advanced_indexing():
    x = torch.arange(12.0).reshape(6, 2)
    i = torch.tensor([4, 0, 4])
    assert torch.equal(_rows(x, i), x[i])
