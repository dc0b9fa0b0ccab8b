"""Issue 33's learning curves (aril.experiments.curves): the inclusion rule, the grid, and the
labelled steps each method needs to reach PL's success at 2N."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from aril.experiments import curves
from aril.experiments.grids import jobs_for, run_job
from aril.experiments.inclusion import inclusion
from aril.experiments.presets import PAPER, QUICK, SMOKE
from aril.report import curves as report_curves
from aril.runner.records import load_records, record_path, valid_record_for
from aril.runner.run import run_jobs
from aril.tasks import load_plugin, registry_scope


def test_the_inclusion_rule():
    assert inclusion("rs_lift") == (True, "N = 20, chosen on validation")
    assert inclusion("rs_can")[0] and inclusion("mw_reach")[0]
    ok, why = inclusion("mw_door_open")
    assert not ok and why.startswith("N = 2 < 20")
    ok, why = inclusion("pick_and_place")
    assert not ok and "choice task" in why
    assert set(curves.default_tasks()) >= {"mw_reach", "rs_lift", "rs_stack", "rs_can"}
    assert not {"pick_and_place", "stack2", "mw_push"} & set(curves.default_tasks())


def test_budgets_and_the_grid():
    assert curves.budgets(20) == (10, 20, 40) and curves.budgets(5) == (3, 5, 10)
    jobs = jobs_for("curves", PAPER, ("rs_stack",))
    seeds, m = curves.sizes(PAPER, "rs_stack")
    assert (seeds, m) == (8, 50)
    # Stack is costly: PL, the default and its control only.
    assert curves.methods(PAPER, "rs_stack") == ("pl", curves.DEFAULT_METHOD, "hazard")
    assert curves.methods(PAPER, "rs_lift") == curves.METHODS
    assert len(jobs) == seeds * 3 * 3
    assert {j.params["m_test"] for j in jobs} == {50}
    assert {j.params["n_demos"] for j in jobs} == {40, 80, 160}
    by_key = {j.key: j for j in jobs}
    for j in jobs:
        assert j.method == curves.method_name(j.params["method"], j.params["n_demos"])
        if j.params["method"] == "hazard":
            (need,) = j.needs
            src = by_key[need]
            assert src.params["method"] == curves.CONTROL_SOURCE == curves.GATES[0]
            assert (src.seed, src.params["n_demos"]) == (j.seed, j.params["n_demos"])
            assert j.params["matched_to"] == curves.CONTROL_SOURCE
        elif j.params["method"] != "pl":
            assert j.params["gamma"] == 0.5 and j.params["mu"] == 5
    # The default gate's hold-out comes with it, as in the gates experiment.
    default = next(j for j in jobs if j.params["method"] == curves.GATES[0])
    assert default.params["gate"]["rule"] == "thrifty"


def test_each_control_needs_the_record_of_the_gate_it_is_matched_to():
    jobs = jobs_for("curves", PAPER, ("rs_lift",))
    assert len(jobs) == 8 * 3 * len(curves.METHODS)
    by_key = {j.key: j for j in jobs}
    controls = [j for j in jobs if j.params["method"] in curves.CONTROLS]
    assert {j.params["method"] for j in controls} == {"hazard", "hazard_dae"}
    for j in controls:
        (need,) = j.needs
        src = by_key[need]
        assert src.params["method"] == j.params["matched_to"] == curves.CONTROLS[j.params["method"]]
        assert (src.seed, src.params["n_demos"]) == (j.seed, j.params["n_demos"])
        # The control runs the default setting with its own gate: the same params as the
        # default's control but for its name and source.
        twin = next(
            c
            for c in controls
            if c.params["method"] == "hazard"
            and (c.seed, c.params["n_demos"]) == (j.seed, j.params["n_demos"])
        )
        drop = ("method", "matched_to")
        assert {k: v for k, v in j.params.items() if k not in drop} == {
            k: v for k, v in twin.params.items() if k not in drop
        }
    # The controls added later leave the keys (and so the records) of the first jobs alone:
    # the default's control at N = 10, seed 0, is the committed record's.
    first = next(j for j in controls if j.method == "hazard-n10" and j.seed == 0)
    assert first.key.endswith("@bc362e6773")


def test_can_adds_a_budget_below_n_half_and_keeps_every_committed_record():
    # Added after the 576-job run: on Can the gates passed PL's 2N success at N/2.
    assert curves.task_budgets(PAPER, "rs_can", 80) == (20, 40, 80, 160)
    assert curves.task_budgets(QUICK, "rs_can", 80) == (40, 80, 160)
    assert curves.task_budgets(PAPER, "rs_lift", 20) == (10, 20, 40)
    jobs = jobs_for("curves", PAPER, ("rs_can",))
    assert len(jobs) == 8 * 4 * len(curves.COSTLY_METHODS)
    assert {j.params["n_demos"] for j in jobs} == {20, 40, 80, 160}
    # Every job of the three budgets is one the committed run made: a re-run skips it, as
    # its valid record is where the runner looks.
    root = Path(__file__).resolve().parents[1] / "docs" / "results" / "curves"
    for j in jobs:
        if j.params["n_demos"] != 20:
            assert valid_record_for(record_path(root, j), j) is not None, j.key


def test_the_quick_preset_runs_one_task_and_four_methods():
    jobs = jobs_for("curves", QUICK)
    assert {j.task for j in jobs} == set(curves.QUICK_TASKS) == {"rs_lift"}
    assert {j.params["method"] for j in jobs} == set(curves.QUICK_METHODS)
    assert len(jobs) == 3 * len(curves.QUICK_METHODS) and {j.seed for j in jobs} == {0}


def test_the_report_knows_every_method():
    assert report_curves.METHODS == curves.METHODS


def test_steps_to_interpolates_on_the_curve():
    assert report_curves.steps_to([100, 200, 400], [0.2, 0.6, 0.8], 0.7) == pytest.approx(300.0)
    assert report_curves.steps_to([100, 200, 400], [0.8, 0.6, 0.9], 0.7) == 100.0
    assert math.isnan(report_curves.steps_to([100, 200, 400], [0.1, 0.2, 0.3], 0.7))


def _rec(task, method, seed, n, steps, success):
    return {
        "job": {"experiment": "curves", "task": task, "method": f"{method}-n{n}", "seed": seed},
        "config": {"params": {"method": method, "n_demos": n}},
        "metrics": {"labelled_steps": steps, "test_success": success},
    }


def test_savings_reads_the_steps_to_pl_at_2n_with_a_seed_bootstrap():
    recs = []
    rng = np.random.default_rng(0)
    for seed in range(8):
        noise = rng.normal(0, 0.02, size=3)
        for k, (n, s_pl, s_al) in enumerate(((10, 0.3, 0.5), (20, 0.5, 0.7), (40, 0.7, 0.8))):
            recs.append(_rec("t", "pl", seed, n, 50 * n, s_pl + noise[k]))
            recs.append(_rec("t", "thrifty_dae", seed, n, 50 * n, s_al + noise[k]))
    recs.append(_rec("t", "thrifty_dae", 9, 10, 500, 0.9))  # a seed PL lacks: left out
    rows = {r.method: r for r in report_curves.savings(recs)}
    pl, al = rows["pl"], rows["thrifty_dae"]
    assert pl.seeds == al.seeds == 8 and pl.budgets == (10, 20, 40)
    assert pl.target == pytest.approx(
        np.mean([r["metrics"]["test_success"] for r in recs if r["job"]["method"] == "pl-n40"])
    )
    # PL reaches its own 2N success at 2N; AL, which is at 0.7 with N, at about N.
    assert pl.to_target == pytest.approx(2000.0, rel=0.02) and pl.ratio == 1.0
    assert al.to_target == pytest.approx(1000.0, rel=0.1)
    assert al.ratio == pytest.approx(0.5, rel=0.1)
    lo, hi = al.ratio_ci
    assert lo <= al.ratio <= hi and hi - lo < 0.4 and al.unreached == 0.0


def test_a_budget_below_n_half_moves_the_crossing_below_n_half():
    # The gate is past PL's 2N success (0.7) at N/2 = 10; with only N/2, N and 2N its steps
    # read N/2's (500, an upper bound). A budget of 5 below it (0.5 at 250 steps) puts the
    # crossing at 375. N stays 20: half the last budget, not the middle one.
    recs = []
    for seed in range(4):
        for n, s_pl, s_al in ((5, 0.1, 0.5), (10, 0.3, 0.9), (20, 0.5, 0.9), (40, 0.7, 0.95)):
            recs.append(_rec("t", "pl", seed, n, 50 * n, s_pl))
            recs.append(_rec("t", "thrifty_rnd", seed, n, 50 * n, s_al))
    three = {
        r.method: r
        for r in report_curves.savings([r for r in recs if "-n5" not in r["job"]["method"]])
    }
    four = {r.method: r for r in report_curves.savings(recs)}
    assert three["thrifty_rnd"].to_target == 500.0
    assert four["thrifty_rnd"].to_target == pytest.approx(375.0)
    assert four["thrifty_rnd"].budgets == (5, 10, 20, 40) and four["thrifty_rnd"].n == 20
    assert report_curves._success(four["thrifty_rnd"]) == "n5 0.500; 0.900 / 0.900 / 0.950"
    assert report_curves._success(three["pl"]) == "0.300 / 0.500 / 0.700"


def test_curves_jobs_run_through_the_runner_at_smoke_size(tmp_path):
    jobs = jobs_for("curves", SMOKE, ("pick_and_place",))
    assert len(jobs) == 3 * len(curves.METHODS)
    n = min(j.params["n_demos"] for j in jobs)
    source = curves.CONTROL_SOURCE
    mine = [
        j
        for j in jobs
        if j.params["n_demos"] == n and j.params["method"] in ("pl", source, "hazard")
    ]
    run_jobs(mine, run_job, tmp_path, workers=1, progress=False)
    recs = {r["config"]["params"]["method"]: r for r in load_records(tmp_path, "curves")}
    assert set(recs) == {"pl", source, "hazard"}
    assert all(r["metrics"]["n_demos"] == n for r in recs.values())
    # The control read its source's attempts at the same budget and seed.
    assert recs["hazard"]["metrics"]["matched_source"] == recs[source]["job_id"]


def test_the_report_shows_the_curves_table_and_one_panel_per_task():
    from aril.report import build_report

    recs = []
    for task in ("rs_lift", "mw_door_open"):
        for seed in range(3):
            for n, s_pl, s_al in ((10, 0.3, 0.5), (20, 0.5, 0.7), (40, 0.7, 0.8)):
                for method, s in (("pl", s_pl), ("thrifty_dae", s_al)):
                    r = _rec(task, method, seed, n, 50 * n, s + 0.01 * seed)
                    r["job_id"] = f"curves/{task}/{method}-n{n}/seed-{seed}"
                    recs.append(r)
    md, figures = build_report(recs)
    assert "## Demonstrations saved: learning curves" in md
    assert "curves.png" in figures and figures["curves.png"][:4] == b"\x89PNG"
    # Beside the panels, the gate x task heatmap of the gain over PL at N.
    assert figures["curves_heatmap.png"][:4] == b"\x89PNG" and "figures/curves_heatmap.png" in md
    rows = [line for line in md.splitlines() if line.startswith("| rs_lift | thrifty_dae")]
    assert len(rows) == 1 and "0.50 [" in rows[0]  # half of PL's labelled steps
    assert "| mw_door_open (not in the benchmark) | pl" in md
    # Paired at each budget: the gate wins on all 3 seeds against PL (sign p = 0.25: no
    # bold), and there is no control to pair with.
    assert (
        "| rs_lift | 20 | thrifty_dae | 3-0 (0) +0.200 [+0.200, +0.200], p=0.25, Holm p=0.25"
        " | - | - |" in md
    )


def test_paired_rows_correct_over_the_gates_of_a_budget():
    recs = []
    for seed in range(8):
        recs.append(_rec("t", "pl", seed, 20, 1000, 0.5))
        recs.append(_rec("t", "hazard", seed, 20, 1000, 0.55))
        for m in ("thrifty_dae", "thrifty_ponr"):
            recs.append(_rec("t", m, seed, 20, 1000, 0.6 + 0.002 * seed))
    rows = {r[2]: r for r in report_curves.paired_rows(recs)}
    # 8-0: p = 0.0078. Against PL the family is three gates (the control among them), so
    # Holm triples it; against the control it is two. The differences are 0.1 + 0.002 s
    # over PL (mean 0.107, sd 0.0049, t_0.975,7 = 2.365: half-width 0.0041).
    assert rows["thrifty_dae"][3] == "**8-0 (0)** +0.107 [+0.103, +0.111], p=0.00781, Holm p=0.0234"
    assert (
        rows["thrifty_ponr"][4] == "**8-0 (0)** +0.057 [+0.053, +0.061], p=0.00781, Holm p=0.0156"
    )
    assert rows["hazard"][3].startswith("**8-0 (0)** +0.050") and rows["hazard"][4] == "-"


def test_the_summary_counts_included_tasks_at_n_and_states_the_goal():
    default = report_curves.DEFAULT
    recs = []
    for seed in range(8):
        for n, s_pl in ((10, 0.3), (20, 0.5), (40, 0.7)):
            jitter = 0.001 * seed
            # rs_lift: the default is at PL's 2N success with N/2's steps, and beats the
            # control at N on every seed; mw_reach: it is PL, seed for seed.
            recs.append(_rec("rs_lift", "pl", seed, n, 50 * n, s_pl + jitter))
            recs.append(_rec("rs_lift", default, seed, n, 50 * n, 0.75 + jitter))
            recs.append(_rec("rs_lift", "hazard", seed, n, 50 * n, s_pl + 0.05 + jitter))
            recs.append(_rec("mw_reach", "pl", seed, n, 50 * n, s_pl + jitter))
            recs.append(_rec("mw_reach", default, seed, n, 50 * n, s_pl + jitter))
            # Not in the benchmark: never counted, however well the gate does there.
            recs.append(_rec("mw_door_open", "pl", seed, n, 50 * n, s_pl))
            recs.append(_rec("mw_door_open", default, seed, n, 50 * n, 0.9))
    rows = {r.gate: r for r in report_curves.summary(recs)}
    assert list(rows) == [default, "hazard"]
    # On mw_reach the default is PL seed for seed, and the report says so.
    assert report_curves.identical(recs) == {"mw_reach": [("pl", default)]}
    # The control has its own row against PL, and none against itself.
    assert rows["hazard"].tasks == ("rs_lift",) and rows["hazard"].beats_hazard == ()
    row = rows[default]
    assert row.gate == default and row.tasks == ("mw_reach", "rs_lift")
    assert row.saves == ("rs_lift",) and (row.fewer, row.more) == (1, 0)
    assert row.beats_pl == ("rs_lift",) and row.beats_hazard == ("rs_lift",)
    assert row.task_p == 1.0 and row.seeds == 8
    verdict = report_curves.goal([row])
    assert verdict is not None and verdict.startswith("**Goal not met.**")
    assert "on 1 of 2 included tasks (needed: 2)" in verdict and "on 1 of 2 (needed: 1)" in verdict
    # With the default saving on both, the goal is met.
    met = dataclasses.replace(row, saves=("mw_reach", "rs_lift"))
    assert report_curves.goal([met]).startswith("**Goal met.**")
    assert report_curves.goal([dataclasses.replace(row, gate="other")]) is None
    # An included task without curves: no verdict yet.
    wait = report_curves.goal([met], expected=("mw_reach", "rs_lift", "rs_can"))
    assert wait is not None and "none yet on rs_can" in wait and "Goal" not in wait
    # Fewer than 8 seeds on a task: no verdict either way.
    few = report_curves.goal([dataclasses.replace(met, seeds=3)])
    assert few is not None and "needs 8 seeds" in few and "Goal" not in few


def test_the_control_matched_to_thrifty_dae_is_paired_with_it_alone():
    recs = []
    for seed in range(8):
        for n in (10, 20, 40):
            up = 0.01 * n
            recs.append(_rec("rs_lift", "pl", seed, n, 50 * n, 0.3 + up))
            recs.append(_rec("rs_lift", "hazard", seed, n, 50 * n, 0.35 + up))
            recs.append(_rec("rs_lift", "hazard_dae", seed, n, 50 * n, 0.38 + up))
            for m in ("thrifty_rnd", "thrifty_dae"):
                recs.append(_rec("rs_lift", m, seed, n, 50 * n, 0.4 + up + 0.002 * seed))
    pairs = [c for c in report_curves.paired(recs) if c.n == 20]
    against = {(c.gate, c.base) for c in pairs}
    # Against PL and the default's control: the first run's families, without hazard_dae.
    assert ("hazard_dae", "pl") not in against and ("hazard_dae", "hazard") not in against
    assert {g for g, b in against if b == "pl"} == {"thrifty_rnd", "thrifty_dae", "hazard"}
    # Against hazard_dae: thrifty_dae alone, a family of one (Holm leaves p as it is).
    (own,) = [c for c in pairs if c.base == "hazard_dae"]
    assert own.gate == "thrifty_dae" and own.holm_p == own.p == pytest.approx(2 / 2**8)
    assert own.beats and own.diff.mean == pytest.approx(0.027, abs=1e-9)
    rows = {r[2]: r for r in report_curves.paired_rows(recs) if r[1] == "20"}
    assert rows["thrifty_rnd"][5] == "-" and rows["thrifty_dae"][5].startswith("**8-0 (0)**")
    across = {r.gate: r for r in report_curves.summary(recs)}
    # The one-gate control has no row of its own across tasks; each gate shows its own control.
    assert set(across) == {"thrifty_rnd", "thrifty_dae", "hazard"}
    assert across["thrifty_dae"].beats_own == ("rs_lift",)
    assert across["thrifty_rnd"].beats_own == across["thrifty_rnd"].beats_hazard
    assert across["hazard"].beats_own is None


def test_the_committed_curves_give_the_numbers_the_readme_quotes():
    """The README and docs/gates.md quote these ratios and the goal's verdict from the 600
    committed records (``docs/results/curves``). The bootstrap's seed is fixed; its means
    may move in the last bits between CPUs' kernels, so ratios are checked to 0.005."""
    repo = Path(__file__).resolve().parents[1]
    recs = load_records(repo / "docs" / "results" / "curves", "curves")
    assert len(recs) == 600
    ratios = {(s.task, s.method): s.ratio for s in report_curves.savings(recs)}
    quoted = {
        "thrifty_rnd": {
            "mw_reach": 0.79,
            "gym_reacher": 0.54,
            "rs_lift": 0.62,
            "rs_stack": 0.62,
            "rs_can": 0.19,
        },
        "thrifty_dae": {"mw_reach": 0.44, "gym_reacher": 0.68, "rs_lift": 0.46},
        "hazard": {
            "mw_reach": 0.77,
            "gym_reacher": 0.69,
            "rs_lift": 0.79,
            "rs_stack": 0.46,
            "rs_can": 0.18,
        },
        "hazard_dae": {"mw_reach": 0.60, "gym_reacher": 0.63, "rs_lift": 0.69},
    }
    for method, by_task in quoted.items():
        for task, ratio in by_task.items():
            assert ratios[(task, method)] == pytest.approx(ratio, abs=0.005), (task, method)
    # The summary counts the included tasks, and gym_reacher is the Reacher plug-in's.
    with registry_scope():
        load_plugin(repo / "examples" / "reacher_task.py")
        rows = report_curves.summary(recs)
        verdict = report_curves.goal(rows, expected=curves.default_tasks())
    default = next(r for r in rows if r.gate == report_curves.DEFAULT)
    assert len(default.saves) == 4 and default.beats_pl == ("rs_can",)
    assert default.beats_hazard == () and default.beats_own == ()
    dae = next(r for r in rows if r.gate == "thrifty_dae")
    assert dae.beats_own == () and len(dae.saves) == 3
    assert verdict is not None and verdict.startswith("**Goal not met.**")
