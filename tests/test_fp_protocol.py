"""The failure-prediction protocol: success-calibrated rules, length-fair metrics, the point
of no return, and the RND estimator."""

import math

import numpy as np
import pytest
import torch

from aril.data.demos import collect
from aril.envs import sample_instance
from aril.experiments.fp_protocol import (
    Takeover,
    bisect_no_return,
    first_alarm,
    monotone_violations,
    prefix_aurocs,
    prefix_scores,
    protocol_metrics,
    tpr_at_fpr,
)
from aril.experiments.grids import jobs_for
from aril.experiments.metrics import auroc
from aril.experiments.presets import SMOKE
from aril.gate.fitting import fit
from aril.gate.monitor import Monitor
from aril.gate.thresholds import (
    Calibration,
    Threshold,
    conformal_upper,
    make_threshold,
    running_max_matrix,
    success_band_threshold,
    success_max_threshold,
)
from aril.gate.uncertainty import make_estimator
from aril.learn.bundle import ModelBundle
from aril.learn.config import TrainConfig
from aril.report import build_report
from aril.settings import params_key
from aril.tasks import get_task


class FirstColumn:
    """A stand-in estimator: the score of a state is its first feature."""

    name = "first_column"

    def __init__(self) -> None:
        self.params: dict = {}

    @property
    def key(self) -> str:
        return params_key(self.name, self.params)

    def score(self, states: np.ndarray) -> np.ndarray:
        return np.asarray(states, dtype=np.float64)[:, 0].copy()


def _episodes(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """``n`` exchangeable episodes of random length, scores drifting up within each."""
    out = []
    for _ in range(n):
        length = int(rng.integers(5, 30))
        u = rng.lognormal(0.0, 1.0, size=length) + 0.05 * np.arange(length)
        out.append(u[:, None])
    return out


def _calibration(episodes: list[np.ndarray]) -> Calibration:
    return Calibration.from_episodes(episodes)


def test_success_max_keeps_its_false_alarm_rate_on_exchangeable_episodes():
    # The conformal guarantee: over many calibration draws, the mean rate at which fresh
    # successes alarm anywhere is at most alpha (and, for continuous scores, at least
    # alpha - 1/(n+1): the threshold is not needlessly high).
    rng = np.random.default_rng(0)
    est = FirstColumn()
    for alpha in (0.05, 0.1):
        rates = []
        for _ in range(300):
            thr = success_max_threshold(est, _calibration(_episodes(rng, 40)), alpha)
            fresh = _episodes(rng, 100)
            rates.append(np.mean([first_alarm(thr, e[:, 0]) is not None for e in fresh]))
        mean = float(np.mean(rates))
        sd = float(np.std(rates)) / math.sqrt(len(rates))
        assert mean <= alpha + 3 * sd, (alpha, mean)
        assert mean >= alpha - 1 / 41 - 3 * sd, (alpha, mean)


def test_success_band_is_a_per_step_conformal_quantile_of_the_running_max():
    rng = np.random.default_rng(1)
    est = FirstColumn()
    alpha = 0.1
    exceed = np.zeros(30)
    trials = 300
    for _ in range(trials):
        cal = _episodes(rng, 40)
        band = success_band_threshold(est, _calibration(cal), alpha)
        const = success_max_threshold(est, _calibration(cal), alpha)
        b = np.asarray(band.band)
        assert np.all(np.diff(b) >= 0)  # it never falls
        assert b[-1] == band.value == const.value  # and ends at the constant rule
        fresh = _episodes(rng, 50)
        m = running_max_matrix([e[:, 0] for e in fresh])
        vals = band.values_at(np.arange(m.shape[1]))
        exceed[: m.shape[1]] += np.mean(m > vals[None, :], axis=0)
    # Per step, a fresh success's running max is above the band at most alpha of the time.
    per_step = exceed / trials
    assert per_step.max() <= alpha + 0.02, per_step.round(3)
    assert per_step.max() >= alpha - 0.05  # and it is a quantile, not a loose bound


def test_band_alarms_follow_the_step_index():
    thr = Threshold(5.0, "success_band", "x", {}, (1.0, 2.0, 3.0))
    u = np.array([1.0, 2.5, 2.5, 4.0, 6.0])
    # Step 1: 2.5 > 2; the rest follow the band, then its final value 5 from step 3 on.
    assert thr.episode_alarms(u).tolist() == [False, True, False, False, True]
    assert first_alarm(thr, u) == 1
    assert thr.values_at(np.array([0, 2, 3, 99])).tolist() == [1.0, 3.0, 5.0, 5.0]
    with pytest.raises(ValueError, match="step index"):
        thr.alarms(u)
    back = Threshold.from_dict(thr.to_dict())
    assert back == thr and back.varies
    inf = Threshold(math.inf, "success_band", "x", {}, (math.inf,))
    assert Threshold.from_dict(inf.to_dict()) == inf


def test_time_only_with_success_max_is_a_quantile_of_the_successes_lengths():
    lengths = [10, 12, 14, 16, 18, 20, 22, 24, 26, 28] * 2
    eps = [np.zeros((n, 31)) for n in lengths]
    bundle = type("B", (), {"check_states": staticmethod(lambda s: np.asarray(s))})()
    est = make_estimator("time_only", bundle)
    thr = make_threshold("success_max", bundle, est, Calibration.from_episodes(eps), alpha=0.1)
    # Peaks are the last step indices; rank ceil(21 * 0.9) = 19 of 20 sorted.
    want, rank = conformal_upper(np.array(lengths) - 1.0, 0.1)
    assert (thr.value, thr.params["rank"]) == (want, 19) and rank == 19
    assert thr.value == 27.0


def test_prefix_auroc_cannot_see_length():
    # A score that is the step index alone: the full-episode peak separates long failures
    # from short successes perfectly, an equal-length prefix not at all.
    rng = np.random.default_rng(2)
    lengths = [20 + int(rng.integers(0, 10)) for _ in range(20)] + [50] * 20
    scores = [np.arange(n, dtype=float) for n in lengths]
    failed = np.array([False] * 20 + [True] * 20)
    au, short = prefix_aurocs(scores, failed, (5, 10, 15, 20))
    assert au == {"5": 0.5, "10": 0.5, "15": 0.5, "20": 0.5}
    assert short == {"5": 0, "10": 0, "15": 0, "20": 0}
    peaks = np.array([u.max() for u in scores])
    assert auroc(peaks, failed) == 1.0
    # An episode shorter than t keeps its full max (and is counted).
    assert prefix_scores([np.array([3.0, 1.0])], 5).tolist() == [3.0]
    assert prefix_aurocs([np.arange(3.0), np.arange(9.0)], np.array([False, True]), (5,))[1] == {
        "5": 1
    }


def test_tpr_at_fpr():
    peaks = np.array([1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20.0])
    failed = np.zeros(20, dtype=bool)
    fail_peaks = np.array([19.5, 25.0, 18.5, 30.0])
    p = np.concatenate([peaks, fail_peaks])
    f = np.concatenate([failed, np.ones(4, dtype=bool)])
    # 5% of 20 successes: one may be above, so the threshold is 19; 3 of 4 failures pass it.
    assert tpr_at_fpr(p, f, 0.05) == 0.75
    assert tpr_at_fpr(p, f, 0.0) == 0.5  # above 20
    assert tpr_at_fpr(peaks, failed) is None


def test_protocol_metrics_count_late_alarms_apart():
    failed = np.array([True, True, True, True, False, False])
    alarms = [3, 20, None, 10, 2, None]
    no_return = [10, 15, 30, 10, None, None]
    m = protocol_metrics(alarms, failed, no_return)
    assert (m["tp"], m["fn"], m["fp"], m["tn"]) == (3, 1, 1, 1)
    assert m["tpr"] == 0.75 and m["tnr"] == 0.5 and m["balanced_accuracy"] == 0.625
    assert m["f1"] == 6 / 8 and m["false_alarm_rate"] == 0.5
    # Step 3 is 7 steps before its point of no return; 20 >= 15 and 10 >= 10 are late.
    assert (m["timely_alarms"], m["late_alarms"], m["mean_lead_time"]) == (1, 2, 7.0)
    assert m["caught_in_time"] == 0.25
    assert m["mean_steps_to_alarm"] == 11.0
    with pytest.raises(ValueError, match="one alarm step"):
        protocol_metrics([None], failed, no_return)


def test_bisection_finds_a_planted_point_of_no_return():
    for n in (1, 7, 50, 100):
        for p in range(n + 1):
            calls = []

            def solvable(t: int, p=p, calls=calls) -> bool:
                calls.append(t)
                return t < p

            got, probes = bisect_no_return(solvable, n)
            assert got == p
            assert probes == len(calls) <= math.ceil(math.log2(max(n, 1))) + 1
            assert monotone_violations(lambda t, p=p: t < p, n, got) == 0
    # A non-monotone episode (recoverable again at step 8) is caught by the check.
    assert monotone_violations(lambda t: t < 5 or t == 8, 10, 5) == 1
    with pytest.raises(ValueError, match="n_steps"):
        bisect_no_return(lambda t: True, -1)


def test_the_point_of_no_return_of_a_real_episode():
    # A policy that never moves fails; the expert can take over until it has too few steps
    # left. Replay is exact (no state differs from the recorded one).
    task = "pick_and_place"
    to = Takeover(task)
    try:
        n = get_task(task).max_steps
        env = to.env
        env.reset(options={"instance": sample_instance(task, 11)})
        states, actions = [], np.zeros((n, 4))
        for a in actions:
            states.append(env.flat_state())
            env.advance(a)
        to.load(11, actions, np.array(states))
        p, probes = bisect_no_return(to.solvable, n)
        assert to.mismatches == 0
        assert 10 < p < n and probes <= 7
        assert to.solvable(p - 1) and not to.solvable(p)
        assert to.solvable(p, budget=n)  # with a full budget it still could: a point of time
    finally:
        to.close()


def test_success_rules_need_the_policy_successes():
    est = FirstColumn()
    expert = Calibration(np.zeros((3, 1)), np.array([0, 0, 1]))
    with pytest.raises(ValueError, match="'expert'"):
        success_max_threshold(est, expert, 0.1)
    with pytest.raises(ValueError, match="needs calibration"):
        make_threshold("success_band", None, est, None, alpha=0.1)
    good = Calibration.from_episodes([np.ones((4, 1))])
    with pytest.raises(ValueError, match="alpha must be in"):
        success_band_threshold(est, good, 1.5)
    with pytest.raises(ValueError, match="'robot'"):
        Calibration(np.zeros((1, 1)), np.zeros(1), "robot")
    with pytest.raises(ValueError, match="at least one non-empty"):
        Calibration.from_episodes([])
    with pytest.raises(ValueError, match="t >= 1"):
        prefix_scores([np.ones(3)], 0)
    with pytest.raises(ValueError, match="fpr"):
        tpr_at_fpr(np.ones(2), np.array([True, False]), 1.5)
    # Too few successes for alpha: never alarms.
    assert success_max_threshold(est, good, 0.05).value == math.inf


@pytest.fixture(scope="module")
def tiny():
    """Four demonstrations and a briefly trained bundle with RND."""
    task = "pick_and_place"
    cfg = TrainConfig.for_task(
        task, policy_steps=20, dae_steps=20, dynamics_steps=20, train_rnd=True, rnd_steps=300
    )
    demos = collect(task, 4, seed=0)
    return demos, cfg, fit(demos, cfg)


def test_the_monitor_reads_a_band_at_each_step(tiny):
    # The online monitor and the offline scoring give the same alarms under a per-step
    # threshold, for an estimator that does not itself take step indices.
    demos, _, bundle = tiny
    states = demos.trajectories[0].states
    est = make_estimator("dae", bundle)
    u = est.score(states)
    band = tuple(np.where(np.arange(len(u)) % 2 == 0, np.inf, np.median(u)))
    thr = Threshold(float(np.max(u)) + 1.0, "success_band", est.key, {}, band)
    offline = thr.episode_alarms(u)
    assert offline.any() and not offline.all()
    mon = Monitor.from_parts(bundle, make_estimator("dae", bundle), thr)
    mon.reset()
    online = [mon.step(s)[2] for s in states]
    assert online == offline.tolist()
    assert "at step" in mon.trace.reasons[0][1]


def test_a_saved_bundle_keeps_its_rnd(tiny, tmp_path):
    # The random target is saved with the predictor: a fresh random target would not match.
    _, _, bundle = tiny
    back = ModelBundle.load(bundle.save(tmp_path / "m"))
    s = bundle.train_states[:50]
    assert np.array_equal(
        make_estimator("rnd", back).score(s), make_estimator("rnd", bundle).score(s)
    )
    assert (tmp_path / "m" / "rnd.pt").is_file()


def test_rnd_scores_off_distribution_states_higher(tiny):
    demos, cfg, bundle = tiny
    est = make_estimator("rnd", bundle)
    s = bundle.train_states
    rng = np.random.default_rng(0)
    far = s + rng.normal(0.0, 0.05, size=s.shape)  # 5 cm / 5 rad-ish: far off the data
    assert np.mean(est.score(far)) > 10 * np.mean(est.score(s))
    assert "rnd" in bundle.score_stats
    # RND draws from its own seed stream: every other network is the same without it, so
    # the protocol's policy and test episodes are section 4.2's.
    plain = fit(demos, cfg.replace(train_rnd=False))
    for name in ("policy", "dae", "dynamics"):
        a, b = getattr(plain, name).state_dict(), getattr(bundle, name).state_dict()
        assert all(torch.equal(a[k], b[k]) for k in a), name
    # Without the network the estimator says how to get it.
    with pytest.raises(ValueError, match="train_rnd"):
        make_estimator("rnd", plain)


def test_the_protocol_jobs_are_paired_with_section_4_2():
    new = jobs_for("failure_protocol", SMOKE)
    old = jobs_for("failure_prediction", SMOKE)
    assert [(j.task, j.seed) for j in new] == [(j.task, j.seed) for j in old]
    for a, b in zip(new, old, strict=True):
        for key in ("n_demos", "m_test", "train"):
            assert a.params[key] == b.params[key]
        assert a.params["alphas"] == [0.05, 0.1]
        assert a.params["rules"] == ["success_max", "success_band"]


def _protocol_record(seed: int, tpr: float) -> dict:
    """A hand-made ``failure_protocol`` record of two estimators."""
    failed = np.array([True] * 4 + [False] * 16)
    alarms = [3, 5, 9, None] + [None] * 15 + [20]
    no_return = [30, 30, 8, 30] + [None] * 16
    rule = protocol_metrics(alarms, failed, no_return)
    rule["tpr"] = tpr  # so that the two seeds differ

    def est(name: str) -> dict:
        return {
            "estimator": name,
            "params": {},
            "prefix_auroc": {"5": 0.6, "10": 0.7, "15": 0.8, "20": 0.9},
            "prefix_shorter": {"5": 0, "10": 0, "15": 3, "20": 9},
            "auroc_peak": 0.95,
            "tpr_at_fpr": 0.75,
            "rules": {"success_max@0.05": rule, "success_band@0.1": {"none": "no rollout"}},
        }

    return {
        "job": {
            "experiment": "failure_protocol",
            "task": "pick_and_place",
            "method": "all",
            "seed": seed,
            "params": {},
        },
        "job_id": f"failure_protocol/pick_and_place/all/seed-{seed:03d}",
        "metrics": {
            "n_episodes": 20,
            "estimators": {"dae_T0": est("dae"), "time_only": est("time_only")},
            "no_return": {
                "failed": 4,
                "mean_step": 24.5,
                "recoverable_with_full_budget": 0.5,
                "monotone_checked_episodes": 2,
                "monotone_violations": 0,
                "replay_mismatches": 0,
            },
        },
    }


def test_the_report_shows_the_protocol_beside_section_4_2():
    md, _ = build_report([_protocol_record(0, 0.75), _protocol_record(1, 0.5)])
    assert "### `pick_and_place`" in md
    assert "No `failure_prediction` records for this task." in md
    assert "**Success-calibrated protocol**" in md
    row = next(line for line in md.splitlines() if line.startswith("| dae_T0 | success_max"))
    # TPR over the two seeds: 0.75 and 0.50; one late alarm of three per seed.
    assert "| 0.62 [" in row and "(alpha=0.05)" in row
    assert "| time_only | 0-1 (2 seeds) | 0.60 [" in md
    assert "probing every step of 4 failed episode(s) found 0 step(s)" in md
    assert "`dae_T0` against `time_only`" in md
