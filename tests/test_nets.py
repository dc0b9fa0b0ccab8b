"""Networks: shapes, action bounds, and the numpy inference form against torch."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from aril.learn import config
from aril.learn.inference import FastMLP
from aril.learn.nets import (
    ACTIVATIONS,
    DenoisingAutoencoder,
    Dynamics,
    Policy,
    PolicyEnsemble,
    mlp,
)


def test_activation_names_match_config():
    assert tuple(ACTIVATIONS) == config.ACTIVATIONS


def test_mlp_layers_and_validation():
    net = mlp(31, (128, 128), 4)
    linears = [m for m in net if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(31, 128), (128, 128), (128, 4)]
    assert mlp(5, (8,), 2, dropout=0.2)[2].__class__ is torch.nn.Dropout
    with pytest.raises(ValueError, match="sigmoid"):
        mlp(3, (4,), 2, activation="sigmoid")
    with pytest.raises(ValueError, match=r"1\.5"):
        mlp(3, (4,), 2, dropout=1.5)


def test_shapes_and_action_bounds():
    torch.manual_seed(0)
    x = torch.randn(7, 31) * 1000.0  # far outside anything normalised: the bound must hold
    pol = Policy(31, (128, 128))
    a = pol(x)
    assert a.shape == (7, 4)
    assert torch.all(a.abs() <= 1.0)
    dyn = Dynamics(28, (128,) * 4)
    assert dyn(torch.randn(7, 28), a).shape == (7, 28)
    dae = DenoisingAutoencoder(31, (8, 8), "elu")
    assert dae(torch.randn(7, 31)).shape == (7, 31)
    ens = PolicyEnsemble(5, 31, (16, 16))
    out = ens(x)
    assert out.shape == (5, 7, 4)
    assert torch.all(out.abs() <= 1.0)
    assert ens(torch.randn(5, 3, 31)).shape == (5, 3, 4)
    # Members are initialised independently, so they disagree.
    assert not torch.allclose(out[0], out[1])


@pytest.mark.parametrize("activation", ["relu", "tanh", "elu"])
def test_fast_mlp_matches_torch(activation):
    torch.manual_seed(1)
    x = torch.randn(33, 31)
    for net in (
        Policy(31, (64, 64), activation=activation),
        DenoisingAutoencoder(31, (8, 8), activation),
    ):
        with torch.no_grad():
            want = net(x).numpy()
        got = FastMLP.from_torch(net)(x.numpy())
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    dyn = Dynamics(28, (32,) * 4, activation=activation)
    a = torch.rand(33, 4) * 2 - 1
    with torch.no_grad():
        want = dyn(x[:, :28], a).numpy()
    got = FastMLP.from_torch(dyn)(np.concatenate([x[:, :28].numpy(), a.numpy()], axis=1))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def test_fast_stack_matches_each_member():
    torch.manual_seed(2)
    ens = PolicyEnsemble(3, 31, (16, 16))
    x = torch.randn(9, 31)
    with torch.no_grad():
        want = ens(x).numpy()
    np.testing.assert_allclose(FastMLP.from_torch(ens)(x.numpy()), want, rtol=1e-5, atol=1e-6)


def test_fast_mlp_reuses_buffers_and_folds_affine():
    torch.manual_seed(3)
    net = Dynamics(28, (32, 32))
    f = FastMLP.from_torch(net)
    x = np.random.default_rng(0).standard_normal((4, 32)).astype(np.float32)
    y1 = f(x)
    y1_copy = y1.copy()
    assert f(x * 2) is y1  # same shape: same buffer, as documented
    scale, shift = np.linspace(0.5, 2.0, 28), np.linspace(-1, 1, 28)
    g = f.with_output_affine(scale, shift)
    np.testing.assert_allclose(g(x), y1_copy * scale + shift, rtol=1e-5, atol=1e-5)


def test_fast_dropout_masks_units():
    torch.manual_seed(4)
    pol = Policy(31, (128, 128), dropout=0.2)
    f = FastMLP.from_torch(pol)
    x = np.zeros((1, 31), dtype=np.float32)
    with pytest.raises(ValueError, match="rng"):
        f(x)
    rng = np.random.default_rng(0)
    xs = np.broadcast_to(
        np.random.default_rng(1).standard_normal(31).astype(np.float32), (2000, 31)
    )
    outs = f(xs, rng=rng).copy()
    assert outs.std(axis=0).min() > 0  # passes differ
    # Inverted dropout keeps the expected pre-activation: the mean over many passes is close
    # to the deterministic (eval-mode) output.
    with torch.no_grad():
        det = pol(torch.from_numpy(xs[:1].copy())).numpy()[0]
    assert np.abs(outs.mean(axis=0) - det).max() < 0.1
    # Same seed, same masks.
    a = f(xs[:5], rng=np.random.default_rng(7)).copy()
    b = f(xs[:5], rng=np.random.default_rng(7)).copy()
    np.testing.assert_array_equal(a, b)
