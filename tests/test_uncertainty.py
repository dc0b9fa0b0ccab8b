"""Estimators, out-of-distribution detection, and thresholds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aril.data.demos import DemoDataset, collect, demonstrate
from aril.envs import make_env, sample_instance
from aril.gate.fitting import fit, train_baselines
from aril.gate.uncertainty import (
    ESTIMATORS,
    Threshold,
    make_estimator,
    multiple_threshold,
    quantile_threshold,
    score_all,
    train_score_stats,
)
from aril.learn.bundle import ModelBundle
from aril.learn.config import TrainConfig
from aril.tasks import make_expert
from aril.tasks.fetch.instances import TaskInstance
from aril.tasks.fetch.layout import GRIPPER_START_XYZ

TASK = "pick_and_place"
TRAIN_RANGE = 0.15
"""Cube starts and goals of training instances lie within +-0.15 m (x, y) of the gripper start
(:func:`aril.envs.sample_instance`)."""


def auroc(negatives: np.ndarray, positives: np.ndarray) -> float:
    """P(score of a positive > score of a negative), ties counting half (Mann-Whitney)."""
    neg, pos = np.sort(np.asarray(negatives)), np.asarray(positives)
    below = np.searchsorted(neg, pos, side="left")
    at_or_below = np.searchsorted(neg, pos, side="right")
    return float(np.mean((below + at_or_below) / 2.0) / len(neg))


def test_auroc_helper():
    assert auroc(np.array([0.0, 1.0]), np.array([2.0, 3.0])) == 1.0
    assert auroc(np.array([2.0, 3.0]), np.array([0.0, 1.0])) == 0.0
    assert auroc(np.array([1.0]), np.array([1.0])) == 0.5


def shifted_instances(kind: str, n: int, seed: int) -> list[TaskInstance]:
    """Instances with the goal (``goal``) or the cube (``cube``) 0.22-0.30 m from the gripper
    start along y: 7-15 cm outside the training range, still on the table."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        base = sample_instance(TASK, int(rng.integers(2**30)) * 2)
        cube, goal = base.cube_xy.copy(), base.goal.copy()
        offset = rng.choice([-1.0, 1.0]) * rng.uniform(0.22, 0.30)
        if kind == "goal":
            goal[1] = GRIPPER_START_XYZ[1] + offset
        else:
            cube[0, 1] = GRIPPER_START_XYZ[1] + offset
        out.append(TaskInstance(TASK, cube, goal, base.gripper_actions))
    return out


def expert_states(instances: list[TaskInstance]) -> np.ndarray:
    env, expert = make_env(TASK), make_expert(TASK)
    states = []
    for inst in instances:
        env.reset(options={"instance": inst})
        tr = demonstrate(env, expert)
        if tr is not None:
            states.append(tr.states)
    return np.concatenate(states)


@pytest.fixture(scope="module")
def demos() -> DemoDataset:
    return collect(TASK, 60, seed=0)


@pytest.fixture(scope="module")
def bundle(demos) -> ModelBundle:
    # The default config (Table 2 sizes) with both baselines, on 60 demos (Table 3's N).
    return train_baselines(fit(demos))


@pytest.fixture(scope="module")
def ood(bundle) -> dict[str, np.ndarray]:
    goal = expert_states(shifted_instances("goal", 20, seed=1))
    cube = expert_states(shifted_instances("cube", 20, seed=2))
    # Keep the cube-shifted states while the cube is still outside the training range; once
    # the expert has carried it to an in-range goal the state is a familiar one.
    cube = cube[np.abs(cube[:, 4] - GRIPPER_START_XYZ[1]) > TRAIN_RANGE + 0.05]
    assert np.all(np.abs(goal[:, 29] - GRIPPER_START_XYZ[1]) > TRAIN_RANGE + 0.05)
    return {"goal": goal, "cube": cube}


# --- the interface ---------------------------------------------------------------------------


def test_registry_errors(bundle, demos):
    with pytest.raises(ValueError, match="valid estimators: dae, dae_rollout, mc_dropout"):
        make_estimator("entropy", bundle)
    with pytest.raises(ValueError, match="takes no parameter horizon"):
        make_estimator("dae", bundle, horizon=3)
    with pytest.raises(ValueError, match="horizon must be an integer >= 0, got -1"):
        make_estimator("dae_rollout", bundle, horizon=-1)
    bare = fit(
        DemoDataset(TASK, demos.trajectories[:5]),
        TrainConfig.for_task(TASK, policy_steps=5, dae_steps=5, dynamics_steps=5),
    )
    for name in ("mc_dropout", "ensemble"):
        with pytest.raises(ValueError, match=f"no {name} network.*train_{name}"):
            make_estimator(name, bare)


LOOP_ONLY = {"risk", "ponr", "novelty_or"}
"""Estimators whose classifiers a learning loop trains (aril.gate.outcome):
tests/test_outcome.py runs the check below on them, on a bundle with their hold-out."""


@pytest.mark.parametrize("name", sorted(set(ESTIMATORS) - LOOP_ONLY))
def test_scores_are_batched_and_consistent(bundle, demos, name):
    s = demos.arrays()["states"][:40]
    est = make_estimator(name, bundle)
    u = est.score(s)
    assert u.shape == (40,) and u.dtype == np.float64
    assert np.all(np.isfinite(u)) and np.all(u >= 0)
    # Batching does not change a state's score (mc_dropout draws masks per call, so compare
    # it under equal seeds only).
    fresh = make_estimator(name, bundle)
    one = np.array([fresh.score(s[i : i + 1])[0] for i in range(3)])
    if name != "mc_dropout":
        np.testing.assert_allclose(one, u[:3], rtol=1e-4)
    with pytest.raises(ValueError, match=r"\(B, 31\)"):
        est.score(s[:, :30])


def test_rollout_horizon_zero_is_dae(bundle, demos):
    s = demos.arrays()["states"]
    dae = make_estimator("dae", bundle).score(s)
    np.testing.assert_array_equal(make_estimator("dae_rollout", bundle, horizon=0).score(s), dae)
    np.testing.assert_array_equal(
        make_estimator("dae_rollout", bundle, horizon=0, include_current=False).score(s), dae
    )
    assert not np.array_equal(make_estimator("dae_rollout", bundle, horizon=1).score(s), dae)


def test_rollout_uses_the_bundles_own_policy(bundle, demos):
    """Algorithm 2 by hand, with the bundle's act / predict_next / dae, step by step."""
    s = demos.arrays()["states"][::7]
    dae = make_estimator("dae", bundle)
    x, total = s.copy(), dae.score(s)
    imagined = np.zeros(len(s))
    for _ in range(3):
        x = bundle.predict_next(x, bundle.act(x))
        e = dae.score(x)
        total, imagined = total + e, imagined + e
    np.testing.assert_allclose(
        make_estimator("dae_rollout", bundle, horizon=3).score(s), total / 4, rtol=2e-3
    )
    np.testing.assert_allclose(
        make_estimator("dae_rollout", bundle, horizon=3, include_current=False).score(s),
        imagined / 3,
        rtol=2e-3,
    )
    # Another policy gives other imagined states: the rollout follows the policy in the bundle.
    other = fit(
        DemoDataset(TASK, bundle_demos_subset(demos)),
        bundle.config.replace(seed=5, policy_steps=50),
    )
    swapped = ModelBundle(
        TASK,
        bundle.config,
        bundle.state_normalizer,
        bundle.delta_normalizer,
        other.policy,
        bundle.dynamics,
        bundle.dae,
        bundle.train_states,
        bundle.train_actions,
    )
    assert not np.allclose(
        make_estimator("dae_rollout", swapped, horizon=3).score(s), total / 4, rtol=1e-2
    )


def bundle_demos_subset(demos: DemoDataset):
    return demos.trajectories[:20]


def test_mc_dropout_is_seeded(bundle, demos):
    s = demos.arrays()["states"][:30]
    a = make_estimator("mc_dropout", bundle, seed=3).score(s)
    b = make_estimator("mc_dropout", bundle, seed=3).score(s)
    c = make_estimator("mc_dropout", bundle, seed=4).score(s)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    k20 = make_estimator("mc_dropout", bundle, passes=20)
    assert k20.key == "mc_dropout(passes=20)"


# --- out-of-distribution detection -----------------------------------------------------------


def _aurocs(bundle, ood, name, **params):
    est = make_estimator(name, bundle, **params)
    train = score_all(est, bundle.train_states)
    return {k: auroc(train, score_all(est, v)) for k, v in ood.items()}


def test_dae_detects_shifted_goals(bundle, ood):
    res = _aurocs(bundle, ood, "dae")
    print(
        f"dae AUROC vs training states: goal-shifted {res['goal']:.3f}, "
        f"cube-shifted {res['cube']:.3f}"
    )
    assert res["goal"] >= 0.9
    # Cube positions outside the range are detected far less well: along the data's own
    # directions the small DAE extrapolates instead of failing to reconstruct.
    assert res["cube"] > 0.6


@pytest.mark.parametrize(
    ("name", "params", "goal_min", "cube_min"),
    [
        ("dae_rollout", {"horizon": 5}, 0.9, 0.6),
        ("ensemble", {}, 0.8, 0.7),
        ("mc_dropout", {}, 0.55, 0.55),
    ],
)
def test_other_estimators_detect_shifted_states(bundle, ood, name, params, goal_min, cube_min):
    res = _aurocs(bundle, ood, name, **params)
    print(
        f"{name} AUROC vs training states: goal-shifted {res['goal']:.3f}, "
        f"cube-shifted {res['cube']:.3f}"
    )
    # Bounds are what these estimators reach here with margin, not the 0.9 for dae.
    assert res["goal"] >= goal_min
    assert res["cube"] >= cube_min


def test_heldout_expert_states_look_familiar(bundle):
    heldout = collect(TASK, 20, seed=0, stream="heldout").arrays()["states"]
    est = make_estimator("dae", bundle)
    a = auroc(score_all(est, bundle.train_states), score_all(est, heldout))
    print(f"dae AUROC training vs held-out expert states: {a:.3f}")
    assert a < 0.7  # the DAE did not memorise its training states


# --- thresholds ------------------------------------------------------------------------------


class _Fixed:
    """An estimator whose score is the first feature (to test the calibration arithmetic)."""

    name, params, key = "fixed", {}, "fixed"

    def score(self, states):
        return np.asarray(states, dtype=np.float64)[:, 0]


def test_quantile_rank_is_the_conformal_order_statistic():
    scores = np.arange(1.0, 20.0)[:, None]  # n = 19
    t = quantile_threshold(_Fixed(), scores, alpha=0.1)
    assert t.params["rank"] == math.ceil(20 * 0.9) == 18
    assert t.value == 18.0
    assert t.params["realised_rate"] == pytest.approx(1 / 19)
    never = quantile_threshold(_Fixed(), scores[:5], alpha=0.1)  # rank 6 > n = 5
    assert never.value == math.inf and not never.alarms(np.array([1e9])).any()
    with pytest.raises(ValueError, match="alpha must be in"):
        quantile_threshold(_Fixed(), scores, alpha=1.5)


def test_episode_quantile_is_taken_over_episode_peaks():
    # Four episodes of three states; their peaks are 3, 6, 9 and 12.
    scores = np.arange(1.0, 13.0)[:, None]
    episodes = np.repeat([7, 1, 4, 9], 3)  # any labels, in any order
    t = quantile_threshold(_Fixed(), scores, alpha=0.2, episodes=episodes)
    assert t.rule == "quantile_episode"
    assert t.params["n"] == 4 and t.params["rank"] == math.ceil(5 * 0.8) == 4
    assert t.value == 12.0 and t.params["realised_rate"] == 0.0
    # The same scores as states: a lower threshold, which alarms inside every episode but one.
    per_state = quantile_threshold(_Fixed(), scores, alpha=0.2)
    assert per_state.value == 11.0 < t.value
    with pytest.raises(ValueError, match="one index per state"):
        quantile_threshold(_Fixed(), scores, alpha=0.2, episodes=episodes[:-1])


def test_threshold_object():
    t = Threshold(2.0, "multiple", "dae", {"k": 1.5})
    np.testing.assert_array_equal(
        t.alarms(np.array([1.0, 2.0, 3.0, np.nan])), [False, False, True, True]
    )
    assert Threshold.from_dict(t.to_dict()) == t
    inf = Threshold(math.inf, "quantile", "dae")
    assert Threshold.from_dict(inf.to_dict()) == inf
    with pytest.raises(ValueError, match="rule"):
        Threshold(1.0, "magic", "dae")


def test_multiple_threshold_uses_the_same_estimators_train_mean(bundle, demos):
    for name, params in (
        ("dae", {}),
        ("dae_rollout", {"horizon": 5}),
        ("dae_rollout", {"horizon": 2}),
    ):
        est = make_estimator(name, bundle, **params)
        t = multiple_threshold(bundle, est, 1.5)
        mean = float(score_all(est, bundle.train_states).mean())
        assert t.value == pytest.approx(1.5 * mean, rel=1e-9)
        assert t.estimator == est.key
    assert "dae_rollout(horizon=2)" in bundle.score_stats  # computed on demand, cached
    # Statistics belong to a bundle: a retrain on other data has its own.
    other = fit(DemoDataset(TASK, demos.trajectories[:30]))
    assert (
        train_score_stats(other, make_estimator("dae", other))["mean"]
        != bundle.score_stats["dae"]["mean"]
    )
    with pytest.raises(ValueError, match="k must be a positive number"):
        multiple_threshold(bundle, make_estimator("dae", bundle), 0)


@pytest.mark.parametrize("name", ["dae", "dae_rollout"])
def test_quantile_threshold_hits_alpha_on_fresh_expert_states(bundle, name):
    alpha = 0.1
    est = make_estimator(name, bundle)
    calib = collect(TASK, 30, seed=0, stream="calibration")
    t = quantile_threshold(est, calib.arrays()["states"], alpha)
    assert t.params["realised_rate"] <= alpha
    fresh = collect(TASK, 40, seed=0, stream="fresh")
    rate, se_fresh = _clustered_rate(t, est, fresh)
    _, se_calib = _clustered_rate(t, est, calib)
    # The threshold is itself an estimate from 30 trajectories, so both sets' sampling errors
    # count: states of one trajectory are correlated, hence per-trajectory (cluster) errors.
    se = math.hypot(se_fresh, se_calib)
    print(
        f"{name}: quantile threshold alpha={alpha}: calibration rate "
        f"{t.params['realised_rate']:.3f}, fresh rate {rate:.3f} (combined s.e. {se:.3f})"
    )
    assert alpha - 1 / (t.params["n"] + 1) - 3 * se <= rate <= alpha + 3 * se


def _clustered_rate(t: Threshold, est, ds: DemoDataset) -> tuple[float, float]:
    """Alarm rate over all states of ``ds`` and its per-trajectory cluster standard error."""
    alarms = np.array([t.alarms(est.score(tr.states)).sum() for tr in ds.trajectories])
    n = np.array([len(tr) for tr in ds.trajectories])
    rate = alarms.sum() / n.sum()
    return float(rate), float(np.sqrt(np.sum((alarms - rate * n) ** 2)) / n.sum())


# --- time_only and the rules that set a threshold outright -----------------------------------


def test_time_only_scores_the_step_index_and_at_step_alarms_there(bundle, demos):
    from aril.gate.monitor import Monitor
    from aril.gate.uncertainty import is_temporal, make_threshold, score_episode
    from aril.settings import parse_gate

    est = make_estimator("time_only", bundle)
    states = demos.trajectories[0].states
    assert is_temporal(est) and not is_temporal(make_estimator("dae", bundle))
    np.testing.assert_array_equal(score_episode(est, states), np.arange(len(states)))
    np.testing.assert_array_equal(est.score(states[:3]), np.zeros(3))  # no steps: step 0
    with pytest.raises(ValueError, match="got 3 states but 2 step indices"):
        est.score(states[:3], np.arange(2))
    for t in (0, 4):
        mon = Monitor(bundle, parse_gate(f"time_only/at_step:t={t}"))
        mon.reset(2)
        for i in range(7):
            # Row 1 starts two steps later: its own step count decides its alarm.
            rows = [0] if i < 2 else [0, 1]
            mon.step_batch(states[i : i + len(rows)], rows=rows)
        assert mon.traces[0].first_alarm == t
        assert mon.traces[1].first_alarm == t
        assert mon.traces[1].uncertainty[:3] == [0.0, 1.0, 2.0]
    with pytest.raises(ValueError, match=r"needs a step-index estimator.*got 'dae'"):
        make_threshold("at_step", bundle, make_estimator("dae", bundle), t=3)
    with pytest.raises(ValueError, match="at_step needs a step t >= 0, got -1"):
        make_threshold("at_step", bundle, est, t=-1)
    thr = make_threshold("fixed", bundle, make_estimator("dae", bundle), value=2.5)
    assert thr.value == 2.5 and thr.alarms(np.array([2.5, 2.6])).tolist() == [False, True]
