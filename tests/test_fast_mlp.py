"""The training loops' step without autograd (:mod:`aril.learn.fast_mlp`): the same weights as
autograd's step, bit for bit, for every network it serves, and autograd for the others."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import torch

from aril.learn import fast_mlp
from aril.learn.config import TrainConfig
from aril.learn.fast_mlp import MlpStep, scaled_normal
from aril.learn.nets import DenoisingAutoencoder, Dynamics, Policy, PolicyEnsemble
from aril.learn.train import train_dae, train_dynamics, train_policy


def _data(rows: int, dim: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(rows, dim)).astype(np.float32)


def _weights(net: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in net.parameters()]


def _both(train, monkeypatch):
    """(weights, stats) of ``train()`` with autograd, then with the manual step."""
    out = []
    for enabled in (False, True):
        monkeypatch.setattr(fast_mlp, "ENABLED", enabled)
        net, stats = train()
        out.append((_weights(net), stats))
    return out


CONFIGS = [
    # The default networks (ELU DAE, ReLU policy and dynamics), tanh and ReLU, input noise;
    # with 97 rows every batch is all rows, a size that is not a power of two.
    dict(policy_steps=40, dynamics_steps=40, dae_steps=40, policy_batch=256),
    dict(
        policy_steps=30, dynamics_steps=30, dae_steps=30, activation="tanh", dae_activation="relu"
    ),
    dict(policy_steps=30, dynamics_steps=30, dae_steps=30, policy_input_noise=0.1),
]


@pytest.mark.parametrize("rows", [300, 97])
@pytest.mark.parametrize("changes", CONFIGS)
def test_manual_step_trains_the_weights_autograd_does(rows, changes, monkeypatch):
    cfg = TrainConfig(**changes)
    x, a, d = _data(rows, 13), np.tanh(_data(rows, 4, 1)), _data(rows, 10, 2)
    cases = [
        lambda: train_policy(x, a, cfg),
        lambda: train_dae(x, cfg),
        lambda: train_dynamics(x[:, :10], a, d, cfg),
    ]
    for train in cases:
        (ref, ref_stats), (got, got_stats) = _both(train, monkeypatch)
        assert len(ref) == len(got) > 0
        assert all(torch.equal(p, q) for p, q in zip(ref, got, strict=True))
        assert ref_stats == got_stats
        assert ref_stats["final_loss"] != ref_stats["first_loss"]  # it trained


@pytest.mark.parametrize("rows", [300, 97])
@pytest.mark.parametrize("activation, rate", [("relu", 0.1), ("tanh", 0.3), ("elu", 0.5)])
def test_manual_step_trains_the_mc_dropout_policy(rows, activation, rate, monkeypatch):
    """The MC-dropout baseline's policy: the same masks drawn from the same generator, the
    same weights bit for bit, through one and two hidden layers of dropout."""
    cfg = TrainConfig(policy_steps=40, activation=activation, policy_input_noise=0.1)
    x, a = _data(rows, 13), np.tanh(_data(rows, 4, 1))
    for cfg_h in (cfg.replace(policy_hidden=(16,)), cfg.replace(policy_hidden=(32, 16))):
        train = functools.partial(train_policy, x, a, cfg_h, name="mc_dropout", dropout=rate)
        assert MlpStep.of(train()[0]) is not None
        (ref, ref_stats), (got, got_stats) = _both(train, monkeypatch)
        assert len(ref) == len(got) > 0
        assert all(torch.equal(p, q) for p, q in zip(ref, got, strict=True))
        assert ref_stats == got_stats
        assert ref_stats["final_loss"] != ref_stats["first_loss"]  # it trained


def test_manual_step_serves_the_plain_networks_only():
    assert MlpStep.of(Policy(5, (8,), 2)) is not None
    assert MlpStep.of(DenoisingAutoencoder(5, (4, 4), "elu")) is not None
    assert MlpStep.of(Dynamics(5, (8, 8), 2)) is not None
    assert MlpStep.of(Policy(5, (8,), 2, dropout=0.1)) is not None  # MC dropout, written out
    assert MlpStep.of(PolicyEnsemble(3, 5, (8,), 2)) is None


def test_manual_gradients_equal_autograd_for_every_activation():
    gen = torch.Generator().manual_seed(3)
    for act in ("relu", "tanh", "elu"):
        net = Policy(6, (16, 16), 3, act)
        x, y = torch.randn(64, 6, generator=gen), torch.randn(64, 3, generator=gen)
        fast_mlp.mean_squared(net(x) - y, False).backward()
        ref = [p.grad.clone() for p in net.parameters()]
        for p in net.parameters():
            p.grad = None
        step = MlpStep.of(net)
        value, grad = fast_mlp.squared_error(step.forward(x), y, False)
        assert torch.equal(value, fast_mlp.mean_squared(net(x) - y, False).detach())
        grads = step.backward(grad)
        assert all(p.grad is None for p in net.parameters())  # returned, not set
        assert all(torch.equal(r, g) for r, g in zip(ref, grads, strict=True))
        assert all(r.abs().sum() > 0 for r in ref)


@pytest.mark.parametrize("shape", [(1,), (3, 5), (16,), (17,), (2, 31), (1024, 31), (256, 40)])
def test_scaled_normal_equals_std_times_randn(shape):
    """The DAE's noise in one kernel is std * randn bit for bit, above and below the 16
    numbers where torch's normal_ changes method, and for a std float32 cannot hold."""
    for std in (0.1, 0.05, 0.3, 1.0):
        g1, g2 = torch.Generator().manual_seed(11), torch.Generator().manual_seed(11)
        for _ in range(20):
            a = std * torch.randn(shape, generator=g1)
            b = scaled_normal(torch.Size(shape), std, g2)
            assert torch.equal(a, b) and torch.equal(a.signbit(), b.signbit())
        assert torch.equal(g1.get_state(), g2.get_state())
