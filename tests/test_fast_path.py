"""The fast numpy inference paths against a plain torch reference, to 1e-5.

The reference is written the obvious way: float64 normalisers, the torch modules of the
bundle, imagined rollouts in raw state space. The fast paths (:mod:`aril.learn.inference`:
``FastNets``, ``FastMLP``) fold biases, normalisers and layouts into float32 numpy; these
tests pin that the numbers are the same.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from aril.data.demos import collect
from aril.gate.fitting import fit
from aril.gate.monitor import Monitor
from aril.gate.uncertainty import make_estimator, multiple_threshold
from aril.learn.bundle import ModelBundle
from aril.learn.config import TrainConfig

TOL = {"rtol": 1e-5, "atol": 1e-5}


@pytest.fixture(scope="module", params=["pick_and_place", "stack2"])
def bundle(request) -> ModelBundle:
    # The paper's network sizes (the layouts the fast path folds), briefly trained.
    task = request.param
    cfg = TrainConfig.for_task(
        task,
        policy_steps=40,
        dae_steps=40,
        dynamics_steps=40,
        train_mc_dropout=True,
        train_ensemble=True,
        train_rnd=True,
        rnd_steps=40,
    )
    return fit(collect(task, 4, seed=0), cfg)


def _states(bundle: ModelBundle, n: int) -> np.ndarray:
    # Training states plus a perturbed copy: values the networks were not fitted to as well.
    s = bundle.train_states
    rng = np.random.default_rng(0)
    idx = rng.integers(len(s), size=n)
    return s[idx] + rng.normal(0.0, 0.01, size=(n, s.shape[1])) * (np.arange(n) % 2)[:, None]


# --- the reference ---------------------------------------------------------------------------


def _t(x: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))


def ref_norm(bundle: ModelBundle, s: np.ndarray) -> torch.Tensor:
    return _t(bundle.state_normalizer.normalize(s))


@torch.no_grad()
def ref_act(bundle: ModelBundle, s: np.ndarray) -> np.ndarray:
    return bundle.policy(ref_norm(bundle, s)).double().numpy()


@torch.no_grad()
def ref_next(bundle: ModelBundle, s: np.ndarray, a: np.ndarray) -> np.ndarray:
    ng = bundle.state_dim - 3
    delta_n = bundle.dynamics(ref_norm(bundle, s)[:, :ng], _t(a)).double().numpy()
    nxt = s.copy()
    nxt[:, :ng] += bundle.delta_normalizer.denormalize(delta_n)
    return nxt


@torch.no_grad()
def ref_dae(bundle: ModelBundle, s: np.ndarray, noise: np.ndarray | None = None) -> np.ndarray:
    x = ref_norm(bundle, s)
    r = bundle.dae(x if noise is None else x + _t(noise)) - x
    return (r.double() ** 2).sum(dim=1).numpy()


def ref_rollout(
    bundle: ModelBundle, s: np.ndarray, horizon: int, include_current: bool = True
) -> np.ndarray:
    """Algorithm 2 in raw state space: act, predict, score, T times."""
    errs = [ref_dae(bundle, s)]
    x = s
    for _ in range(horizon):
        x = ref_next(bundle, x, ref_act(bundle, x))
        errs.append(ref_dae(bundle, x))
    if horizon and not include_current:
        errs = errs[1:]
    return np.mean(errs, axis=0)


@torch.no_grad()
def ref_mc_dropout(
    bundle: ModelBundle, s: np.ndarray, passes: int, rng: np.random.Generator
) -> np.ndarray:
    """The dropout policy with masks drawn as documented: per hidden layer, in layer order,
    ``rng.random((K, B, width), float32) < 1 - p``, inverted (scaled by 1 / (1 - p))."""
    net, p = bundle.mc_dropout, bundle.mc_dropout.dropout
    lins = [m for m in net.body if isinstance(m, torch.nn.Linear)]
    h = ref_norm(bundle, s).expand(passes, *s.shape)
    for lin in lins[:-1]:
        h = torch.relu(lin(h))
        keep = rng.random((passes, s.shape[0], lin.out_features), dtype=np.float32) < 1 - p
        h = h * _t(keep) / (1 - p)
    a = torch.tanh(lins[-1](h)).double().numpy()
    return a.std(axis=0).mean(axis=1)


@torch.no_grad()
def ref_ensemble(bundle: ModelBundle, s: np.ndarray) -> np.ndarray:
    a = bundle.ensemble(ref_norm(bundle, s)).double().numpy()
    return a.var(axis=0).mean(axis=1)


# --- the tests -------------------------------------------------------------------------------

BATCHES = [1, 8, 100]


@pytest.mark.parametrize("n", BATCHES)
def test_policy_actions(bundle, n):
    s = _states(bundle, n)
    np.testing.assert_allclose(bundle.act(s), ref_act(bundle, s), **TOL)


@pytest.mark.parametrize("n", BATCHES)
def test_dynamics_predictions(bundle, n):
    s = _states(bundle, n)
    a = np.random.default_rng(1).uniform(-1, 1, size=(n, 4))
    got = bundle.predict_next(s, a)
    np.testing.assert_allclose(got, ref_next(bundle, s, a), **TOL)
    np.testing.assert_array_equal(got[:, -3:], s[:, -3:])  # the goal is carried unchanged


@pytest.mark.parametrize("n", BATCHES)
def test_dae_errors(bundle, n):
    s = _states(bundle, n)
    np.testing.assert_allclose(make_estimator("dae", bundle).score(s), ref_dae(bundle, s), **TOL)


@pytest.mark.parametrize("horizon", [0, 1, 5])
@pytest.mark.parametrize("n", BATCHES)
def test_dae_rollout_scores(bundle, horizon, n):
    s = _states(bundle, n)
    est = make_estimator("dae_rollout", bundle, horizon=horizon)
    np.testing.assert_allclose(est.score(s), ref_rollout(bundle, s, horizon), **TOL)
    only = make_estimator("dae_rollout", bundle, horizon=horizon, include_current=False)
    np.testing.assert_allclose(only.score(s), ref_rollout(bundle, s, horizon, False), **TOL)


@pytest.mark.parametrize("passes", [5, 20])
@pytest.mark.parametrize("n", BATCHES)
def test_mc_dropout_with_a_fixed_seed(bundle, passes, n):
    s = _states(bundle, n)
    est = make_estimator("mc_dropout", bundle, passes=passes, seed=7)
    rng = np.random.default_rng(7)
    for _ in range(2):  # the mask stream continues from call to call
        np.testing.assert_allclose(est.score(s), ref_mc_dropout(bundle, s, passes, rng), **TOL)


@pytest.mark.parametrize("n", BATCHES)
def test_ensemble(bundle, n):
    s = _states(bundle, n)
    np.testing.assert_allclose(
        make_estimator("ensemble", bundle).score(s), ref_ensemble(bundle, s), **TOL
    )


@pytest.mark.parametrize("n", [1, 7, 600])
def test_rnd(bundle, n):
    # The numpy path equals the torch module: predictor minus target, squared, summed.
    s = _states(bundle, n)
    with torch.no_grad():
        ref = bundle.rnd(ref_norm(bundle, s)).numpy()
    got = make_estimator("rnd", bundle).score(s)
    np.testing.assert_allclose(got, ref, **TOL)
    assert got.dtype == np.float64 and got.shape == (n,)


@pytest.mark.parametrize("horizon", [0, 2])
def test_scoring_noise_follows_the_documented_stream(bundle, horizon):
    """With scoring noise, the DAE input of every scored state gets ``(B, D)`` normal draws,
    state after state along the rollout (t = 0, 1, ..)."""
    s = _states(bundle, 8)
    est = make_estimator("dae_rollout", bundle, horizon=horizon, noise_std=0.05, seed=3)
    rng = np.random.default_rng(3)
    errs, x = [], s
    for t in range(horizon + 1):
        if t:
            x = ref_next(bundle, x, ref_act(bundle, x))
        noise = 0.05 * rng.standard_normal(s.shape, dtype=np.float32)
        errs.append(ref_dae(bundle, x, noise))
    np.testing.assert_allclose(est.score(s), np.mean(errs, axis=0), rtol=1e-4, atol=1e-5)


# --- the shared paths are bit-identical, not just close --------------------------------------


@pytest.mark.parametrize("n", [1, 8])
def test_act_and_score_equals_act_plus_score(bundle, n):
    s = _states(bundle, n)
    act = bundle.act(s)
    for name, params in [
        ("dae", {}),
        ("dae_rollout", {"horizon": 5}),
        ("dae_rollout", {"horizon": 0}),
        ("mc_dropout", {"seed": 2}),
        ("ensemble", {}),
    ]:
        a, u = make_estimator(name, bundle, **params).act_and_score(s)
        np.testing.assert_array_equal(a, act, err_msg=name)
        np.testing.assert_array_equal(u, make_estimator(name, bundle, **params).score(s))


def test_monitor_acts_like_the_bundle(bundle):
    est = make_estimator("dae_rollout", bundle, horizon=5)
    mon = Monitor.from_parts(bundle, est, multiple_threshold(bundle, est, 6.0))
    s = _states(bundle, 8)
    mon.reset(8)
    a, u, _ = mon.step_batch(s)
    np.testing.assert_array_equal(a, bundle.act(s))
    np.testing.assert_array_equal(u, est.score(s))
    for i in range(3):
        a1, u1, _ = mon.step(s[i])
        np.testing.assert_array_equal(a1, bundle.act(s[i : i + 1])[0])
        assert u1 == est.score(s[i : i + 1])[0]


def test_buffers_are_not_shared_between_results(bundle):
    """Fast paths reuse buffers internally; what they return must not change later."""
    s, t = _states(bundle, 4), _states(bundle, 4)[::-1].copy()
    for name in ("dae", "dae_rollout", "ensemble"):
        est = make_estimator(name, bundle)
        a1, u1 = est.act_and_score(s)
        keep = a1.copy(), u1.copy()
        est.act_and_score(t)
        bundle.act(t)
        np.testing.assert_array_equal(a1, keep[0])
        np.testing.assert_array_equal(u1, keep[1])
