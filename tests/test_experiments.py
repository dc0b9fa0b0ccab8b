"""Experiment jobs, their determinism, and an end-to-end ``aril reproduce`` smoke run."""

import json
from pathlib import Path

import pytest

import kernel_mode
from aril.cli import main
from aril.experiments.grids import EXPERIMENTS, all_jobs, jobs_for, run_job
from aril.experiments.presets import PAPER, QUICK, SMOKE, get_preset
from aril.learn.config import TrainConfig
from aril.runner.job import Job
from aril.runner.records import load_records

DATA = Path(__file__).parent / "data"


def test_paper_preset_sizes_follow_the_paper():
    pp, st = PAPER.sizes("pick_and_place"), PAPER.sizes("stack2")
    assert (pp.table1["al_dae"].n_demos, pp.table1["al_dae"].k) == (60, 1.5)
    assert pp.table1["al_rollout5"].k == 6.0
    assert (st.table1["al_dae"].n_demos, st.table1["al_dae"].mu) == (300, 25)
    assert (st.table1["al_rollout5"].n_demos, st.table1["al_rollout5"].mu) == (200, 5)
    assert (pp.table1_seeds, st.table1_seeds) == (25, 12)
    assert (pp.gamma_seeds, pp.manual_seeds) == (13, 50)
    assert (pp.fp_multiple, st.fp_multiple) == (8.0, 2.2)


def test_job_grids_are_unchanged_by_the_task_plugins():
    """Every job of every preset keeps the id and params hash it had before tasks became
    plug-ins (the list was taken from the code before that change), so that committed
    records stay valid. One change since is deliberate: warm-started retrains moved the
    results of the loops that retrain, so those jobs (and only those) now state the default
    ``warm_start_fraction``, which changes their hash; without it, each hashes as before.
    Another: the quick preset runs fewer gamma, failure-prediction and manual-AL seeds (to
    keep ``make reproduce`` inside 12 minutes), so its list lost those seeds' entries; every
    job left keeps its id and hash. A third: the quick preset's Table 1 also runs one
    Meta-World task (``mw_pick_place``), whose jobs were added to the list; again every job of
    the Fetch tasks keeps its id and hash."""
    expected = json.loads((DATA / "job_grids.json").read_text())
    before = ("table1", "gamma_sweep", "failure_prediction", "manual_al")  # the media came later
    warm = TrainConfig().warm_start_fraction
    assert warm > 0
    for preset in ("paper", "quick", "smoke"):
        jobs = all_jobs(preset, before)
        stated = [j for j in jobs if "warm_start_fraction" in j.params]
        # Exactly the jobs whose loop retrains: every AL job (gamma 0 included: its loop
        # is AL's, with no round), never PL or failure prediction.
        assert {j.method for j in stated} == {
            j.method for j in jobs if j.method != "pl" and j.experiment != "failure_prediction"
        }
        assert all(j.params["warm_start_fraction"] == warm for j in stated)
        got = sorted(
            f"{j.job_id}|{Job(j.experiment, j.task, j.method, j.seed, _cold(j.params)).params_hash}"
            for j in jobs
        )
        assert got == expected[preset], preset


def _cold(params: dict) -> dict:
    return {k: v for k, v in params.items() if k != "warm_start_fraction"}


MAX_FLIPS = 10
"""Per-instance test outcomes of the quick seed-0 PL job that may differ from the Intel pin
under this CPU's default kernels. Kernels of another width round the last bits of training
differently; closed-loop episodes amplify that into a few different outcomes (6 of 100 on an
AMD EPYC, 2 of 100 under the deterministic mode there), while the success rate stays put."""

SUCCESS_BAND = 0.05
"""How far the success rate of those 100 outcomes may move from the pin's."""


def _quick_seed0(method: str) -> Job:
    return next(
        j
        for j in jobs_for("table1", QUICK, ("pick_and_place",))
        if j.seed == 0 and j.method == method
    )


def test_a_quick_preset_table1_seed_matches_its_pin_within_tolerance():
    """The PL job of quick-preset Table 1, seed 0, against what it gave on the Intel machine
    of the architecture change (tests/data). Two kinds of check:

    - bit-exact, for what depends on no floating-point kernel: the job's params and its
      expert demonstrations (instance seeds, expert, physics: instances tried, expert and
      labelled steps);
    - with a tolerance, for what training decides: the threshold to a relative 1e-6, the
      test outcomes up to MAX_FLIPS flips with the rate within SUCCESS_BAND.

    The bit-exact pin of the whole record is the deterministic-mode test below."""
    pinned = json.loads((DATA / "pinned_quick_table1_seed0.json").read_text())["pl"]
    job = _quick_seed0("pl")
    assert job.params == pinned["params"]
    rec = run_job(job)
    for key in ("instances_tried", "expert_steps", "labelled_steps"):
        assert rec["metrics"][key] == pinned["metrics"][key], key
    got, want = rec["metrics"]["thresholds"], pinned["metrics"]["thresholds"]
    assert len(got) == len(want)
    assert all(abs(g - w) <= 1e-6 * abs(w) for g, w in zip(got, want, strict=True))
    a, b = rec["metrics"]["test_successes"], pinned["test_successes"]
    assert len(a) == len(b)
    assert sum(x != y for x, y in zip(a, b, strict=True)) <= MAX_FLIPS
    assert abs(sum(a) - sum(b)) <= SUCCESS_BAND * len(b)


@pytest.mark.slow
def test_a_quick_preset_table1_seed_is_bit_identical_in_deterministic_mode():
    """Bit-exact, under ``ARIL_DETERMINISTIC=1``: the quick PL job's whole metrics and
    per-instance outcomes as ``scripts/pin_deterministic.py`` recorded them (on an AMD EPYC)."""
    pinned = kernel_mode.pins()["pl"]
    job = _quick_seed0("pl")
    assert job.params == pinned["params"]
    rec = kernel_mode.run_job_deterministic(job)
    kernel_mode.assert_matches_pin(rec["metrics"], pinned, "pl")


@pytest.mark.slow
@pytest.mark.parametrize("method", ["al_rollout5", "al_dae"])
def test_the_quick_table1_al_jobs_are_bit_identical_in_deterministic_mode(method):
    """Bit-exact, under the mode (an AL loop's data depend on every alarm decision, so no
    tolerance fits it). Two pins per AL job. ``<method>_warm``: the job of today's grid, with
    warm retrains. ``<method>``: the same job with cold retrains (its params without
    ``warm_start_fraction``). The Intel default-kernel pins of both, made when the
    architecture changed, stay in tests/data/pinned_quick_table1_seed0.json for the record."""
    pins = kernel_mode.pins()
    job = _quick_seed0(method)
    cold = Job(job.experiment, job.task, job.method, job.seed, _cold(job.params))
    for key, j in ((f"{method}_warm", job), (method, cold)):
        pinned = pins[key]
        assert j.params == pinned["params"], key
        rec = kernel_mode.run_job_deterministic(j)
        kernel_mode.assert_matches_pin(rec["metrics"], pinned, key)


def test_job_grids():
    jobs = jobs_for("table1", PAPER)
    pp = [j for j in jobs if j.task == "pick_and_place"]
    assert len(pp) == 25 * 3
    st = [j for j in jobs if j.task == "stack2"]
    # Two PL budgets on 2 cubes (300 for no rollouts, 200 for 5 steps).
    assert len(st) == 12 * 4
    assert sorted({j.params["n_demos"] for j in st if j.method == "pl"}) == [200, 300]
    gamma = jobs_for("gamma_sweep", PAPER)
    own = [j for j in gamma if j.experiment == "gamma_sweep"]
    assert len(own) == 13 * 5 * 2  # no rollouts and 5 steps
    # Gammas 0 and 0.5 of both settings are twins of Table 1's PL, al_dae and al_rollout5
    # (aril.runner.twins), which come with them.
    assert len([j for j in own if j.needs]) == 13 * 2 * 2
    assert len(gamma) - len(own) == 13 * 3
    manual = [j for j in jobs_for("manual_al", PAPER) if j.experiment == "manual_al"]
    # Initial-state and 5-step-rollout scoring, and one PL (both spend N = 60); the PL of
    # Table 1's 25 seeds is Table 1's.
    assert len(manual) == 50 * 3
    assert {j.seed for j in manual if j.needs} == set(range(25))
    assert {j.method for j in manual} == {"manual_al", "manual_al_rollout5", "pl"}
    r5 = next(j for j in manual if j.method == "manual_al_rollout5")
    assert (r5.params["horizon"], r5.params["k"], r5.params["n_demos"]) == (5, 6.0, 60)
    assert len({j.job_id + j.params_hash for j in jobs}) == len(jobs)
    with pytest.raises(ValueError, match="bogus"):
        jobs_for("bogus", QUICK)
    with pytest.raises(ValueError, match="huge"):
        get_preset("huge")


def test_same_seed_gives_the_same_record():
    job = next(j for j in jobs_for("table1", SMOKE) if j.method == "al_dae")
    a, b = run_job(job), run_job(job)
    assert a["metrics"] == b["metrics"]


def test_failure_prediction_job_scores_every_estimator():
    job = next(j for j in jobs_for("failure_prediction", SMOKE) if j.task == "pick_and_place")
    m = run_job(job)["metrics"]
    assert set(m["estimators"]) == {"dae_T0", "dae_T2", "mc_dropout", "ensemble"}
    for est in m["estimators"].values():
        for rule in ("multiple", "quantile"):
            r = est["rules"][rule]
            assert r["tp"] + r["fp"] + r["tn"] + r["fn"] == m["n_episodes"]
            assert r["threshold"] > 0


def test_reproduce_smoke_end_to_end(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["reproduce", "--preset", "smoke", "--out", str(out), "--workers", "2", "--no-progress"]
    assert main(argv) == 0
    records = load_records(out)
    expected = len(all_jobs(SMOKE))
    # The gates' PL, dae and dae_rollout are Table 1's jobs, run once for both.
    assert expected < sum(len(jobs_for(e, SMOKE)) for e in EXPERIMENTS)
    assert len(records) == expected
    assert {(r["job_id"], r["params_hash"]) for r in records} == {
        (j.job_id, j.params_hash) for j in all_jobs(SMOKE)
    }
    assert {r["job"]["experiment"] for r in records} == set(EXPERIMENTS)
    report = (out / "report.md").read_text()
    assert "Table 1" in report and "22-3" in report  # the paper's numbers beside ours
    assert list((out / "figures").glob("*.png"))
    # Re-running skips every finished job.
    assert main(argv) == 0
    assert len(load_records(out)) == expected
    json.dumps(records)  # records are plain JSON


@pytest.mark.parametrize(
    ("command", "experiment"), [("gamma-sweep", "gamma_sweep"), ("manual-al", "manual_al")]
)
def test_single_experiment_commands_run(tmp_path, command, experiment):
    # The 1-cube experiments take no --task; each command runs its own grid and only that,
    # with the Table 1 jobs its twins read (aril.runner.twins).
    out = tmp_path / command
    argv = [command, "--preset", "smoke", "--out", str(out), "--workers", "1", "--no-progress"]
    assert main(argv) == 0
    records = load_records(out)
    grid = jobs_for(experiment, SMOKE)
    assert len(records) == len(grid)
    needed = {k for j in grid for k in j.needs}
    assert needed
    keys = {r["job_id"] + "@" + r["params_hash"] for r in records}
    t1 = {k for k in keys if k.startswith("table1/")}
    assert t1 == needed
    assert {r["job"]["experiment"] for r in records} == {experiment, "table1"}


def test_dry_run_runs_nothing(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["table1", "--preset", "smoke", "--out", str(out), "--workers", "2", "--dry-run"]
    assert main(argv) == 0
    assert not out.exists()
    n = len(jobs_for("table1", SMOKE))
    assert f"table1: 0 of {n} jobs have records" in capsys.readouterr().out
