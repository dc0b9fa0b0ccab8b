"""A gate is a value: its registries, its construction on a bundle, the one alarm rule, and
the instance-stream table."""

import math

import numpy as np
import pytest

from aril.data.demos import STREAMS, collect, instance_seeds, register_stream
from aril.experiments.grids import _first_above
from aril.gate.fitting import fit
from aril.gate.monitor import Monitor
from aril.gate.uncertainty import (
    THRESHOLD_RULES,
    Calibration,
    Threshold,
    alarms,
    build_gate,
    is_alarm,
    make_estimator,
    make_threshold,
    multiple_threshold,
)
from aril.learn.config import TrainConfig
from aril.settings import ALSetting, Gate, dae_gate, parse_gate

TASK = "pick_and_place"


@pytest.fixture(scope="module")
def bundle():
    cfg = TrainConfig.for_task(TASK, seed=0, policy_steps=60, dynamics_steps=40, dae_steps=60)
    return fit(collect(TASK, 4, seed=0), cfg)


def test_gate_round_trips_and_parses():
    g = Gate("dae_rollout", {"horizon": 5}, "multiple", {"k": 6.0})
    assert Gate.from_dict(g.to_dict()) == g
    assert parse_gate("dae_rollout:horizon=5/multiple:k=6") == g
    # k=6 and k=6.0 are the same gate, and hash alike.
    assert g == dae_gate(6.0, 5) and hash(parse_gate("dae_rollout:horizon=5/multiple:k=6")) == hash(
        g
    )
    assert g.key == "dae_rollout(horizon=5)/multiple(k=6.0)"
    assert parse_gate("ensemble/quantile:alpha=0.01").rule_params == {"alpha": 0.01}


@pytest.mark.parametrize(
    "spec, needle",
    [("dae", "no threshold rule"), ("dae:horizon/multiple:k=1", "key=value"), ("", "gate spec")],
)
def test_malformed_gate_specs(spec, needle):
    with pytest.raises(ValueError, match=needle):
        parse_gate(spec)


def test_gate_values_are_checked():
    with pytest.raises(ValueError, match="non-empty name"):
        Gate("", {}, "multiple", {"k": 1.0})
    with pytest.raises(ValueError, match="finite numbers"):
        Gate("dae", {}, "multiple", {"k": math.nan})
    with pytest.raises(ValueError, match=r"k must be > 0.*-1"):
        ALSetting(4, 0.5, 2, Gate("dae", {}, "multiple", {"k": -1.0}))


def test_build_gate_is_the_estimator_and_the_rule(bundle):
    est, thr = build_gate(dae_gate(6.0, 5), bundle)
    ref = multiple_threshold(bundle, make_estimator("dae_rollout", bundle, horizon=5), 6.0)
    assert thr == ref and est.key == "dae_rollout(horizon=5)"


def test_rule_registry_errors(bundle):
    est = make_estimator("dae", bundle)
    with pytest.raises(ValueError, match=r"unknown threshold rule .median.*multiple, quantile"):
        make_threshold("median", bundle, est)
    with pytest.raises(ValueError, match="takes no parameter alpha; it takes k"):
        make_threshold("multiple", bundle, est, alpha=0.1)
    with pytest.raises(ValueError, match="needs calibration states"):
        build_gate(Gate("dae", {}, "quantile", {"alpha": 0.05}), bundle)
    assert set(THRESHOLD_RULES) >= {"multiple", "quantile", "quantile_episode"}


def test_calibrated_gate(bundle):
    calib = Calibration.from_dataset(collect(TASK, 3, seed=0, stream="calibration"))
    _, thr = build_gate(Gate("dae", {}, "quantile_episode", {"alpha": 0.3}), bundle, calib)
    assert thr.rule == "quantile_episode" and thr.params["n"] == 3


def test_monitor_of_a_gate_is_the_monitor_of_its_parts(bundle):
    gate = dae_gate(1.5)
    a = Monitor(bundle, gate)
    b = Monitor.from_parts(bundle, *build_gate(gate, bundle))
    env_states = collect(TASK, 1, seed=3).trajectories[0].states
    for s in env_states:
        assert a.step(s)[1:] == b.step(s)[1:]
    assert a.gate == gate
    with pytest.raises(TypeError, match="from_parts"):
        Monitor(bundle, make_estimator("dae", bundle))


def test_a_non_finite_score_alarms_everywhere():
    u = np.array([0.5, np.nan, np.inf, 2.0])
    np.testing.assert_array_equal(alarms(u, 1.0), [False, True, True, True])
    np.testing.assert_array_equal(Threshold(1.0, "multiple", "x").alarms(u), alarms(u, 1.0))
    assert is_alarm(float("nan"), 1.0) and not is_alarm(1.0, 1.0)
    assert _first_above(np.array([0.1, np.nan, 5.0]), 1.0) == 1


LEGACY = ["passive", "active", "manual", "calibration", "collect", "expert_check", "test"]


@pytest.mark.parametrize("name", LEGACY)
def test_existing_streams_keep_their_seeds(name):
    # The formula every stream used before the table: the name's first 4 bytes as the key.
    key = int.from_bytes(name.encode(), "little") % (2**32)
    raw = np.random.SeedSequence([key, 7]).generate_state(5, dtype=np.uint64)
    want = [int(b) * 2 + (name == "test") for b in (raw >> np.uint64(2)).astype(np.int64)]
    assert instance_seeds(7, 5, name) == want


def test_stream_keys_never_collide():
    with pytest.raises(ValueError, match="'calibrate' would replay stream 'calibration'"):
        register_stream("calibrate", legacy=True)
    with pytest.raises(ValueError, match="already registered"):
        register_stream("passive")
    assert len({s.key for s in STREAMS.values()}) == len(STREAMS)
    new = register_stream("passive-x")
    try:
        assert instance_seeds(0, 20, "passive-x") != instance_seeds(0, 20, "passive")
    finally:
        del STREAMS[new.name]
    with pytest.raises(ValueError, match="unknown instance stream 'passive-y'"):
        instance_seeds(0, 3, "passive-y")
