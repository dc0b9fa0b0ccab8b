"""Config, normalisers, training, determinism, the model bundle and the dynamics model."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from aril.data.demos import DemoDataset, Trajectory, collect
from aril.gate.fitting import fit, train_baselines
from aril.gate.uncertainty import make_estimator
from aril.learn.bundle import BundleError, ModelBundle, Normalizer
from aril.learn.config import TrainConfig, parse_override
from aril.learn.train import dynamics_error, torch_threads
from aril.tasks import get_task
from aril.tasks.fetch.instances import TaskInstance

TINY = {"policy_steps": 60, "dae_steps": 60, "dynamics_steps": 60}
"""Budgets for tests that only need trained-shaped bundles, not good ones."""


@pytest.fixture(scope="module")
def demos() -> DemoDataset:
    return collect("pick_and_place", 60, seed=0)


@pytest.fixture(scope="module")
def heldout() -> DemoDataset:
    return collect("pick_and_place", 20, seed=0, stream="heldout")


@pytest.fixture(scope="module")
def bundle(demos) -> ModelBundle:
    return fit(demos)  # the default config: the one every experiment uses


@pytest.fixture(scope="module")
def tiny(demos) -> ModelBundle:
    return fit(
        DemoDataset(demos.task, demos.trajectories[:10]),
        TrainConfig.for_task("pick_and_place", **TINY),
    )


# --- config ----------------------------------------------------------------------------------


def test_config_table2_sizes():
    one, two = TrainConfig.for_task("pick_and_place"), TrainConfig.for_task("stack2")
    for c in (one, two):
        assert c.policy_hidden == (128, 128)
        assert c.dynamics_hidden == (128, 128, 128, 128)
        assert c.dynamics_lr == 3e-4
        assert c.dae_noise_std == 0.1
        assert (c.mc_dropout_p, c.mc_dropout_passes, c.ensemble_size) == (0.2, 5, 5)
        assert not c.train_mc_dropout and not c.train_ensemble
    assert one.dae_hidden == (8, 8)
    assert two.dae_hidden == (32, 32)
    with pytest.raises(ValueError, match="cartpole"):
        TrainConfig.for_task("cartpole")


def test_config_json_round_trip():
    c = TrainConfig.for_task("stack2", seed=3, dae_hidden=[16, 16], train_ensemble=True)
    assert c.dae_hidden == (16, 16)
    text = json.dumps(c.to_dict())
    assert TrainConfig.from_dict(json.loads(text)) == c


@pytest.mark.parametrize(
    ("changes", "named"),
    [
        ({"policy_steps": 0}, "policy_steps"),
        ({"policy_lr": -1.0}, "-1.0"),
        ({"dae_hidden": [8, 0]}, "dae_hidden"),
        ({"dae_hidden": 8}, "dae_hidden"),
        ({"mc_dropout_p": 1.0}, "mc_dropout_p"),
        ({"activation": "swish"}, "swish"),
        ({"seed": -2}, "-2"),
        ({"train_ensemble": "yes"}, "train_ensemble"),
        ({"ensemble_size": 1}, "ensemble_size"),
        ({"no_such_field": 1}, "no_such_field"),
    ],
)
def test_config_validation_names_the_bad_value(changes, named):
    with pytest.raises(ValueError, match=named):
        TrainConfig().replace(**changes)


def test_parse_override():
    assert parse_override("policy_steps=500") == ("policy_steps", 500)
    assert parse_override("dae_hidden=[16,16]") == ("dae_hidden", [16, 16])
    assert parse_override("activation=tanh") == ("activation", "tanh")
    with pytest.raises(ValueError, match="key=value"):
        parse_override("policy_steps")


# --- normaliser ------------------------------------------------------------------------------


def test_normalizer_floors_constant_features():
    rng = np.random.default_rng(0)
    x = np.column_stack(
        [rng.normal(5.0, 2.0, 500), np.full(500, 0.3), 0.3 + 1e-6 * rng.standard_normal(500)]
    )
    n = Normalizer.fit(x, std_floor=0.01)
    assert n.std[0] == pytest.approx(2.0, rel=0.1)
    assert n.std[1] == n.std[2] == 0.01
    z = n.normalize(x + 0.001)  # a millimetre of drift on a constant feature stays small
    assert np.all(np.abs(z[:, 1:]) < 0.2)
    np.testing.assert_allclose(n.denormalize(n.normalize(x)), x)
    m = Normalizer.from_dict(json.loads(json.dumps(n.to_dict())))
    np.testing.assert_array_equal(m.mean, n.mean)
    np.testing.assert_array_equal(m.std, n.std)
    with pytest.raises(ValueError):
        Normalizer.fit(np.zeros((0, 3)), 0.01)


def test_bundle_normalisers_cover_the_state(bundle, demos):
    spec = bundle.spec
    assert bundle.state_normalizer.dim == spec.state_dim
    assert np.all(bundle.state_normalizer.std >= bundle.config.state_std_floor)
    assert bundle.delta_normalizer.dim == spec.state_dim - 3


def test_dynamics_targets_stay_inside_trajectories(demos):
    # Two trajectories, the second shifted far away: a delta across the boundary would be
    # huge. fit must use next_states as given, which never cross it.
    a, b = demos.trajectories[:2]
    shift = np.zeros(a.states.shape[1])
    shift[3:5] = 5.0
    b2 = Trajectory(b.states + shift, b.actions, b.next_states + shift, b.instance, True)
    ds = DemoDataset("pick_and_place", [a, b2])
    m = fit(ds, TrainConfig.for_task("pick_and_place", **TINY))
    arr = ds.arrays()
    want = (arr["next_states"] - arr["states"])[:, :28]
    np.testing.assert_allclose(m.delta_normalizer.mean, want.mean(axis=0))
    assert m.delta_normalizer.std[3] < 0.1  # cube x moves centimetres per step, not 5 m


# --- training --------------------------------------------------------------------------------


def test_training_is_deterministic(demos):
    ds = DemoDataset(demos.task, demos.trajectories[:15])
    cfg = TrainConfig.for_task("pick_and_place", **TINY)
    m1, m2 = fit(ds, cfg), fit(ds, cfg)
    m3 = fit(ds, cfg.replace(seed=1))
    for name, net in m1.nets().items():
        sd2 = m2.nets()[name].state_dict()
        for k, v in net.state_dict().items():
            assert torch.equal(v, sd2[k]), f"{name}.{k} differs between identical runs"
    assert not torch.equal(m1.policy.body[0].weight, m3.policy.body[0].weight)
    # An optional baseline has its own seed stream: training it changes nothing else.
    m4 = fit(ds, cfg.replace(train_ensemble=True))
    assert torch.equal(m1.policy.body[0].weight, m4.policy.body[0].weight)
    assert torch.equal(m1.dae.body[0].weight, m4.dae.body[0].weight)
    # ...and training it later gives the same weights as training it in fit.
    m5 = train_baselines(m1, ["ensemble"])
    for k, v in m4.ensemble.state_dict().items():
        assert torch.equal(v, m5.ensemble.state_dict()[k])


PINNED_WEIGHTS_SHA256 = "50b629f8528b16716e15f7f13ddacfcd6b16b7b38d34b5486c5561021e66b806"
"""SHA-256 of every weight of :func:`_pinned_fit`'s bundle under the deterministic kernel
mode (``ARIL_DETERMINISTIC=1``, :mod:`aril.kernels`), torch 2.13.0+cpu. Made on an AMD EPYC;
issue 22 reports the same hash from another AMD EPYC machine under the mode's MKL and ATen
settings. A refactoring of the training code must leave it unchanged; a deliberate change to
training (or a torch upgrade) re-pins it, saying so in the commit. Before the mode existed the
pin was the Intel Xeon default-kernel hash ``fe94f4be...``, which no other CPU reproduces."""

PINNED_WEIGHTS = Path(__file__).parent / "data" / "pinned_fit_weights.npz"
"""The weights of that fit under the mode, for the default-kernel check with a tolerance."""

WEIGHTS_RTOL = 1e-4
"""Relative tolerance of the default-kernel weights against the mode's: kernels of other
widths sum in other orders, which moves the last bits of each step's update (about 1e-6 of a
weight after 25 steps, measured on an AMD EPYC); 1e-4 leaves room for other CPUs while a
real change to training (a different step, rate or batch) moves weights by far more."""


def _pinned_fit():
    """A tiny fit on synthetic stack2 data (no simulator, so that only training decides the
    weights) that goes through every training loop: policy with input noise and lr decay,
    dynamics without decay, DAE, both baselines; batches smaller than the data, so that the
    minibatch stream wraps into new epochs."""
    rng = np.random.default_rng(0)
    inst = TaskInstance("stack2", cube_xy=np.zeros((2, 2)), goal=np.zeros(3))
    trajs = []
    for _ in range(2):
        s = rng.normal(size=(21, get_task("stack2").state_dim))
        trajs.append(Trajectory(s[:-1], rng.uniform(-1, 1, (20, 4)), s[1:], inst, success=True))
    cfg = TrainConfig.for_task(
        "stack2",
        policy_hidden=(16, 16),
        dynamics_hidden=(16, 16),
        dae_hidden=(8, 8),
        policy_steps=25,
        dynamics_steps=15,
        dae_steps=20,
        policy_batch=16,
        dynamics_batch=16,
        dae_batch=16,
        train_mc_dropout=True,
        train_ensemble=True,
    )
    return fit(DemoDataset("stack2", trajs), cfg)


def pinned_fit_weights() -> dict[str, np.ndarray]:
    """Every weight of :func:`_pinned_fit`'s bundle, by ``network.parameter``."""
    return {
        f"{name}.{k}": v.detach().numpy().copy()
        for name, net in sorted(_pinned_fit().nets().items())
        for k, v in net.state_dict().items()
    }


def weights_sha256(weights: dict[str, np.ndarray] | None = None) -> str:
    """SHA-256 over names, shapes and bytes of :func:`pinned_fit_weights`, in order."""
    h = hashlib.sha256()
    for key, v in (pinned_fit_weights() if weights is None else weights).items():
        h.update(f"{key}{tuple(v.shape)}".encode())
        h.update(v.tobytes())
    return h.hexdigest()


def test_training_weights_match_the_pinned_weights_within_tolerance():
    """With this process's own kernels (whatever the CPU picked), the weights agree with the
    mode's to WEIGHTS_RTOL: a tolerance, since the default kernels differ by CPU."""
    with np.load(PINNED_WEIGHTS) as f:
        pinned = {k: f[k] for k in f.files}
    assert weights_sha256(pinned) == PINNED_WEIGHTS_SHA256  # the stored file is the mode's
    got = pinned_fit_weights()
    assert list(got) == list(pinned)
    for key, v in got.items():
        scale = max(float(np.abs(pinned[key]).max()), 1e-12)
        err = float(np.abs(v.astype(np.float64) - pinned[key]).max()) / scale
        assert err <= WEIGHTS_RTOL, f"{key}: relative difference {err:.2e} > {WEIGHTS_RTOL}"


def test_fit_restores_torch_threads(demos):
    before = torch.get_num_threads()
    with torch_threads(2):
        fit(
            DemoDataset(demos.task, demos.trajectories[:5]),
            TrainConfig.for_task("pick_and_place", **TINY),
        )
        assert torch.get_num_threads() == 2
    assert torch.get_num_threads() == before


def test_fit_skips_failed_demonstrations(demos):
    good = demos.trajectories[:4]
    bad = Trajectory(
        good[0].states, -good[0].actions, good[0].next_states, good[0].instance, success=False
    )
    m = fit(
        DemoDataset("pick_and_place", [*good, bad]), TrainConfig.for_task("pick_and_place", **TINY)
    )
    assert m.info["trajectories"] == 4
    assert m.train_states.shape[0] == sum(len(t) for t in good)


def test_fit_needs_data():
    with pytest.raises(ValueError, match="at least 2 transitions"):
        fit(DemoDataset("pick_and_place", []))


def test_bundle_outputs(bundle, demos):
    s = demos.arrays()["states"][:50]
    a = bundle.act(s)
    assert a.shape == (50, 4) and a.dtype == np.float64
    assert np.all(np.abs(a) <= 1.0)
    nxt = bundle.predict_next(s, a)
    np.testing.assert_array_equal(nxt[:, 28:], s[:, 28:])  # the goal is carried unchanged
    assert not np.allclose(nxt[:, :28], s[:, :28])
    with pytest.raises(ValueError, match=r"\(B, 31\)"):
        bundle.act(np.zeros((3, 49)))
    assert bundle.info["transitions"] == demos.n_transitions
    assert {"dae", "dae_rollout(horizon=5)"} <= set(bundle.score_stats)


def test_policy_imitates_the_expert(bundle, heldout):
    arr = heldout.arrays()
    err = np.mean((bundle.act(arr["states"]) - arr["actions"]) ** 2)
    base = np.mean((arr["actions"] - arr["actions"].mean(axis=0)) ** 2)
    assert err < 0.2 * base, (err, base)


# --- dynamics --------------------------------------------------------------------------------


def test_dynamics_beats_no_change(bundle, heldout):
    err = dynamics_error(bundle, heldout)
    print(
        "k-step dynamics error (normalised MSE, model / no change):",
        {k: (round(v["model_mse"], 4), round(v["no_change_mse"], 4)) for k, v in err.items()},
    )
    assert set(err) == {1, 2, 5, 10}
    assert err[1]["starts"] == heldout.n_transitions
    for k in (1, 2, 5, 10):
        assert err[k]["model_mse"] < 0.3 * err[k]["no_change_mse"], (k, err[k])
    # One-step error must be far smaller than the one-step change itself.
    assert err[1]["ratio"] < 0.2


# --- bundle persistence ----------------------------------------------------------------------


def test_bundle_round_trip(tmp_path, bundle, heldout):
    s = heldout.arrays()["states"]
    path = bundle.save(tmp_path / "m")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m"]  # no temporary left behind
    back = ModelBundle.load(path, task="pick_and_place")
    np.testing.assert_array_equal(back.act(s), bundle.act(s))
    np.testing.assert_array_equal(
        back.predict_next(s, bundle.act(s)), bundle.predict_next(s, bundle.act(s))
    )
    for name in ("dae", "dae_rollout"):
        np.testing.assert_array_equal(
            make_estimator(name, back).score(s), make_estimator(name, bundle).score(s)
        )
    assert back.config == bundle.config
    assert back.score_stats == bundle.score_stats
    np.testing.assert_array_equal(back.train_states, bundle.train_states)
    # Saving over an existing bundle replaces it.
    bundle.save(path)
    assert ModelBundle.load(path).task == "pick_and_place"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m"]


def test_bundle_directory_gets_ordinary_permissions(tmp_path, tiny, umask_022):
    path = tiny.save(tmp_path / "b")
    assert path.stat().st_mode & 0o777 == 0o755


def test_bundle_with_baselines_round_trip(tmp_path, tiny):
    full = train_baselines(tiny)
    s = full.train_states[:20]
    back = ModelBundle.load(full.save(tmp_path / "b"))
    for name in ("ensemble", "mc_dropout"):
        np.testing.assert_array_equal(
            make_estimator(name, back).score(s), make_estimator(name, full).score(s)
        )


def _edit_manifest(path: Path, edit) -> None:
    m = json.loads((path / "manifest.json").read_text())
    edit(m)
    (path / "manifest.json").write_text(json.dumps(m))


def test_bundle_load_errors(tmp_path, tiny):
    with pytest.raises(FileNotFoundError, match="no such model bundle"):
        ModelBundle.load(tmp_path / "nothing")
    p = tiny.save(tmp_path / "m")
    with pytest.raises(
        BundleError, match="model bundle is for task 'pick_and_place', expected 'stack2'"
    ):
        ModelBundle.load(p, task="stack2")

    def fresh(name: str) -> Path:
        return tiny.save(tmp_path / name)

    q = fresh("missing")
    (q / "dynamics.pt").unlink()
    with pytest.raises(BundleError, match=r"missing weight file dynamics\.pt"):
        ModelBundle.load(q)

    q = fresh("shapes")
    _edit_manifest(q, lambda m: m["config"].update(dae_hidden=[16, 16]))
    with pytest.raises(BundleError, match=r"dae.pt: body.0.weight has shape \[8, 31\]"):
        ModelBundle.load(q)

    q = fresh("corrupt")
    (q / "manifest.json").write_text("{not json")
    with pytest.raises(BundleError, match=r"corrupt manifest\.json"):
        ModelBundle.load(q)

    q = fresh("badweights")
    (q / "policy.pt").write_bytes(b"garbage")
    with pytest.raises(BundleError, match=r"cannot read policy\.pt"):
        ModelBundle.load(q)

    q = fresh("task")
    _edit_manifest(q, lambda m: m.update(task="stack2"))
    with pytest.raises(BundleError, match="state layout does not match task 'stack2'"):
        ModelBundle.load(q)

    for err in (BundleError,):
        try:
            ModelBundle.load(q)
        except err as e:
            assert "\n" not in str(e) and str(q) in str(e)


def test_bundle_save_refuses_a_foreign_directory(tmp_path, tiny):
    d = tmp_path / "precious"
    d.mkdir()
    (d / "notes.txt").write_text("keep me")
    with pytest.raises(FileExistsError, match="not a model bundle"):
        tiny.save(d)
    assert (d / "notes.txt").read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["precious"]


@pytest.mark.slow
def test_sixty_demo_policy_solves_fresh_instances(demos):
    from aril.loop.evaluate import evaluate_policy

    # 60 pick_and_place demos (Table 3's N), the default config, 50 held-out test instances.
    res = evaluate_policy(fit(demos), "pick_and_place", 50)
    print(f"60-demo policy: success {res.success_rate:.2f} on 50 held-out instances")
    assert res.success_rate > 0.3


def test_fit_without_dynamics_changes_no_other_weight(tmp_path):
    demos = collect("pick_and_place", 4, seed=5)
    cfg = TrainConfig.for_task("pick_and_place", **TINY)
    full = fit(demos, cfg)
    lean = fit(demos, cfg, with_dynamics=False)
    assert lean.dynamics is None and full.dynamics is not None
    for name in ("policy", "dae"):
        a, b = getattr(full, name).state_dict(), getattr(lean, name).state_dict()
        for k in a:
            assert torch.equal(a[k], b[k]), (name, k)
    assert lean.score_stats["dae"] == full.score_stats["dae"]
    # Without a dynamics model, asking for imagined rollouts is a clear error, not a guess.
    with pytest.raises(ValueError, match="no dynamics model"):
        make_estimator("dae_rollout", lean, horizon=5)
    with pytest.raises(ValueError, match="no dynamics model"):
        lean.predict_next(demos.trajectories[0].states[:1], np.zeros((1, 4)))
    # T = 0 needs no dynamics: it is the current-state score.
    s = demos.trajectories[0].states
    t0 = make_estimator("dae_rollout", lean, horizon=0)
    np.testing.assert_array_equal(t0.score(s), make_estimator("dae", lean).score(s))
    back = ModelBundle.load(lean.save(tmp_path / "lean"))
    assert back.dynamics is None
    np.testing.assert_array_equal(back.act(s), lean.act(s))
