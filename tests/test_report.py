"""Report: Table 1 cells and p-values against hand counts, figures, partial and empty dirs."""

from __future__ import annotations

import json
import math
import statistics
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from aril.experiments.metrics import PairedComparison, failure_prediction
from aril.report import _SECTION_FAILED, build_report, verdict, write_report
from aril.runner.job import Job
from aril.runner.records import record_path
from aril.runner.run import run_jobs

sys.path.insert(0, str(Path(__file__).resolve().parent))

import runner_jobs

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
DATA = Path(__file__).resolve().parent / "data"

# Hand-made per-seed test success.
T1_PP = {  # pick_and_place, N=60, seeds 0-4
    "pl": [0.5, 0.6, 0.7, 0.4, 0.5],
    "al_dae": [0.6, 0.5, 0.8, 0.4, 0.7],  # vs PL: win, loss, win, tie, win -> 3-1 (1)
    "al_rollout5": [0.7, 0.7, 0.8, 0.5, 0.6],  # all 5 wins -> 5-0 (0)
}
T1_STACK = {  # stack2, seeds 0-2; PL at both budgets of the paper's Table 3
    ("pl", 300): [0.2, 0.3, 0.1],
    ("pl", 200): [0.1, 0.2, 0.3],
    ("al_dae", 300): [0.3, 0.2, 0.1],  # vs PL N=300: win, loss, tie -> 1-1 (1)
    ("al_rollout5", 200): [0.2, 0.3, 0.2],  # vs PL N=200: win, win, loss -> 2-1 (0)
}  # (paired with the wrong PL, N=300, the 5-step cell would read 1-0 (2))
MANUAL = {
    "pl": [0.5, 0.5, 0.6, 0.7],
    "manual_al": [0.6, 0.5, 0.7, 0.8],  # 3-0 (1) against PL
    "manual_al_rollout5": [0.4, 0.6, 0.5],  # 1-2 (0), seeds 0-2 only
}
# The estimator settings a manual-AL job carries, as aril.experiments.grids writes them.
MANUAL_PARAMS = {
    "pl": {},
    "manual_al": {"horizon": 0},
    "manual_al_rollout5": {"horizon": 5},
}
GAMMA = {0.0: [0.4, 0.5, 0.45], 0.5: [0.5, 0.55, 0.5], 1.0: [0.6, 0.65, 0.55]}


def _p(w: int, losses: int) -> float:
    """Two-sided sign test by hand: 2 P(X <= min | n, 1/2)."""
    n = w + losses
    return min(1.0, 2 * sum(math.comb(n, i) for i in range(min(w, losses) + 1)) / 2**n)


def _table1_metrics(success: float, n: int, method: str, seed: int) -> dict:
    active = 0 if method == "pl" else n // 2
    takeovers = [0] * (seed % 3) + [7] * (active - seed % 3) if active else []
    return {
        "test_success": success,
        "test_successes": [True] * int(success * 10) + [False] * (10 - int(success * 10)),
        "n_demos": n,
        "active_demos": active,
        "expert_steps": 1000 + 10 * seed + (0 if method == "pl" else -200),
        "instances_tried": n + seed,
        "no_alarm_instances": seed,
        "cap_hits": 0,
        "failed_expert_demos": 1,
        "takeover_steps": takeovers,
        "fallback_demos": min(seed % 2, seed % 3) if active else 0,
        "thresholds": [0.1, 0.2],
    }


def _fp_metrics(method: str, seed: int) -> dict:
    rng = np.random.default_rng(100 * seed + len(method))
    n = 40
    failed = rng.random(n) < 0.4
    scores = rng.normal(size=n) + 1.2 * failed
    alarm = [int(rng.integers(0, 30)) if s > 0.6 else None for s in scores]
    rule = failure_prediction(alarm, failed, scores)
    auroc = rule.pop("auroc")
    rules = {
        "multiple": {"k": 8.0, "threshold": 0.6, **rule},
        "quantile": {"alpha": 0.99, "realised_alpha": 0.98, "threshold": 0.7, **rule},
        "quantile_episode": {"alpha": 0.05, "realised_alpha": 0.05, "threshold": 0.8, **rule},
    }
    horizon = int(method[5:]) if method.startswith("dae_T") else None
    traces = [
        {
            "uncertainty": list(np.abs(rng.normal(size=50)).cumsum() / 20),
            "threshold": 0.6,
            "alarm_step": 10 if i % 2 else None,
            "success": bool(i % 2),
        }
        for i in range(4)
    ]
    return {
        "estimator": method,
        "horizon": horizon,
        "n_episodes": n,
        "failure_rate": float(failed.mean()),
        "auroc": auroc,
        "rules": rules,
        "traces": traces,
    }


def _jobs() -> list[Job]:
    jobs = []

    def add(exp, task, method, seed, metrics, **params):
        jobs.append(
            Job(exp, task, method, seed, {"preset": "synthetic", **params, "metrics": metrics})
        )

    for m, vals in T1_PP.items():
        for s, v in enumerate(vals):
            add("table1", "pick_and_place", m, s, _table1_metrics(v, 60, m, s), n_demos=60)
    for (m, n), vals in T1_STACK.items():
        for s, v in enumerate(vals):
            add("table1", "stack2", m, s, _table1_metrics(v, n, m, s), n_demos=n)
    for g, vals in GAMMA.items():
        for s, v in enumerate(vals):
            add("gamma_sweep", "pick_and_place", f"gamma{g:g}", s, {"gamma": g, "test_success": v})
    for m in ("dae_T0", "dae_T5", "mc_dropout", "ensemble"):
        for s in range(3):
            add("failure_prediction", "pick_and_place", m, s, _fp_metrics(m, s))
    for m, vals in MANUAL.items():
        for s, v in enumerate(vals):
            add(
                "manual_al",
                "pick_and_place",
                m,
                s,
                {
                    "test_success": v,
                    "expert_steps": 900,
                    "proposals": 80,
                    "rejected": 50,
                    "cap_hits": 1,
                },
                **MANUAL_PARAMS[m],
            )
    return jobs


@pytest.fixture(scope="module")
def full_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("results")
    jobs = _jobs()
    run_jobs(jobs, runner_jobs.echo, out, workers=1, progress=False)
    path = write_report(out)
    return out, path.read_text(), jobs


def _section(md: str, heading: str) -> str:
    """The text from ``heading`` to the next heading of the same or a higher level."""
    level = heading.split()[0]
    start = md.index(heading)
    rest = md[start + len(heading) :]
    ends = [i for i in (rest.find(f"\n{'#' * n} ") for n in range(1, len(level) + 1)) if i >= 0]
    return heading + (rest[: min(ends)] if ends else rest)


def _row(md: str, first_cell: str) -> list[str]:
    rows = [ln for ln in md.splitlines() if ln.startswith(f"| {first_cell} |")]
    assert len(rows) == 1, f"expected one row {first_cell!r}, got {rows}"
    return [c.strip() for c in rows[0].strip("|").split("|")]


def test_table1_cells_match_hand_counts(full_report):
    _, md, _ = full_report
    assert _SECTION_FAILED not in md
    pp = _row(md, "Fetch 1-Cube pick and place")
    #      task, ours, paper, p ours, p paper, ours, paper, p ours, p paper
    assert pp[1:] == [
        "3-1 (1)",
        "22-3",
        f"{_p(3, 1):.3g}",
        f"{_p(22, 3):.3g}",
        "5-0 (0)",
        "21-4",
        f"{_p(5, 0):.3g}",
        f"{_p(21, 4):.3g}",
    ]
    assert f"{_p(22, 3):.3g}" == "0.000157"
    st = _row(md, "Fetch 2-Cubes Stack")
    assert st[1:] == [
        "1-1 (1)",
        "10-2",
        f"{_p(1, 1):.3g}",
        f"{_p(10, 2):.3g}",
        "2-1 (0)",
        "10-2",
        f"{_p(2, 1):.3g}",
        f"{_p(10, 2):.3g}",
    ]
    # The honest verdict, the seeds and the budgets are spelled out.
    assert (
        "pick_and_place, Aut. AL-PL - No rollouts: AL ahead on 3 of 5 seeds, PL ahead on "
        f"1, 1 tied; sign test p={_p(3, 1):.3g}: no significant difference"
    ) in md
    assert "Paired seeds: 0-4 (5 seeds); N: AL 60, PL 60." in md
    assert "stack2, Aut. AL-PL - 5 steps" in md and "N: AL 200, PL 200." in md


def test_table1_detail(full_report):
    _, full, _ = full_report
    md = _section(full, "### Fetch 1-Cube pick and place")
    pl = _row(md, "pl")
    v = T1_PP["pl"]
    half = 2.776445 * statistics.stdev(v) / math.sqrt(len(v))  # t_{0.975, 4}
    m = statistics.fmean(v)
    assert pl[:4] == ["pl", "60", "0-4 (5 seeds)", f"{m:.3f} [{m - half:.3f}, {m + half:.3f}]"]
    al = _row(md, "al_dae")
    assert al[4:6] == ["3-1 (1)", f"{_p(3, 1):.3g}"]
    # Seed s has s % 3 of its 30 active demos at step 0, f of them cap fallbacks; the
    # takeover columns count only the 30 - f alarm-triggered ones.
    fb = [min(s % 2, s % 3) for s in range(5)]
    frac0 = statistics.fmean((s % 3 - f) / (30 - f) for s, f in zip(range(5), fb, strict=True))
    mean_step = statistics.fmean(
        7 * (30 - s % 3) / (30 - f) for s, f in zip(range(5), fb, strict=True)
    )
    assert al[-3:] == [f"{statistics.fmean(fb):.1f}", f"{frac0:.2f}", f"{mean_step:.1f}"]
    # stack2 has PL at two budgets: both are listed with their N.
    st = _section(full, "### Fetch 2-Cubes Stack")
    assert _row(st, "pl (N=200)")[1] == "200" and _row(st, "pl (N=300)")[1] == "300"
    assert _row(st, "al_rollout5")[4] == "2-1 (0)"


def test_other_sections(full_report):
    _, full, _ = full_report
    md = _section(full, "## Figure 2 (left)")
    assert _row(md, "0.5")[1] == "0-2 (3 seeds)"
    assert "is non-decreasing in gamma" in md and "no numeric values" in md
    md = _section(full, "## Section 4.2")
    assert "Missing estimators: dae_T1, dae_T2, dae_T10." in md
    dae = _row(md, "dae_T0 | multiple (k=8)")
    assert dae[-1] == "0.80 (horizon not stated)"
    f1 = statistics.fmean(_fp_metrics("dae_T0", s)["rules"]["multiple"]["f1"] for s in range(3))
    assert dae[5].startswith(f"{f1:.2f} [")
    assert _row(md, "dae_T0 | quantile (alpha=0.99)")[-1] == "-"
    # The paired DAE-vs-baseline lines, under the paper's rule and the calibrated one.
    for rule, base in (("multiple", "mc_dropout"), ("quantile_episode", "ensemble")):
        f1 = [[_fp_metrics(m, s)["rules"][rule]["f1"] for s in range(3)] for m in ("dae_T0", base)]
        wins = sum(a > b for a, b in zip(*f1, strict=True))
        line = next(
            ln
            for ln in md.splitlines()
            if ln.startswith(f"- F1 of `dae_T0` against `{base}` (`{rule}`")
        )
        assert f"DAE ahead on {wins} of 3 seeds" in line, line
    md = _section(full, "## Manual active learning")
    manual = _row(md, "ours: initial state")
    assert manual[1:] == ["3-0 (1)", "0-3 (4 seeds)", f"{_p(3, 0):.3g}"]
    rollout = _row(md, "ours: 5-step rollout")
    assert rollout[1:] == ["1-2 (0)", "0-2 (3 seeds)", f"{_p(1, 2):.3g}"]
    assert "- Manual AL (5-step rollout) against PL: manual AL ahead on 1 of 3 seeds" in md
    assert _row(md, "manual_al")[3].startswith(f"{statistics.fmean(MANUAL['manual_al']):.3f} [")
    assert _row(md, "manual_al_rollout5")[2] == "0-2 (3 seeds)"
    assert "33 of 50" in md
    assert "- Preset(s) in the jobs' params: synthetic (" in full


def test_figures_are_valid_pngs(full_report):
    out, md, _ = full_report
    import matplotlib.image

    names = [
        "table1_pick_and_place.png",
        "table1_stack2.png",
        "gamma_sweep_pick_and_place.png",
        "failure_horizon_pick_and_place.png",
        "failure_traces_pick_and_place.png",
        "manual_al_pick_and_place.png",
    ]
    for name in names:
        path = out / "figures" / name
        data = path.read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 5000, name
        img = matplotlib.image.imread(path)
        assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
        assert img[..., :3].std() > 0.01  # not a blank canvas
        assert f"(figures/{name})" in md


def test_report_matches_expected_fixture():
    """A fixed set of records gives, byte for byte, the committed report.

    ``data/report_records.jsonl`` holds paper records from
    ``docs/results/paper/records.tar.gz`` (Table 1: seeds 0-4 on 1 cube, 0-2 on 2 cubes with
    PL at both budgets; gamma sweep: seeds 0-2 of every method; failure prediction: seeds 0-1
    of both tasks; manual AL: seeds 0-4), trimmed of what the report never reads (per-episode
    outcomes, the training config) and with trace values rounded to 4 digits, plus hand-made
    edge cases: a plug-in task whose name sorts before the paper's, gamma-sweep records of an
    older schema (no ``config``, settings in the job's params), a superseded run, a record
    without its metric, an unknown experiment and a record without a seed.
    ``data/report_expected.md`` was written by the single-module report, before it became a
    package; rewrite it only for a deliberate change of the report's text (so far two: the
    header's row for the ``media`` experiment, missing from these records, and its row of
    code commits, unknown in records written before they stated one).
    """
    lines = (DATA / "report_records.jsonl").read_text().splitlines()
    md, figures = build_report(
        [json.loads(line) for line in lines], source="tests/data/report_records.jsonl"
    )
    assert md == (DATA / "report_expected.md").read_text()
    assert sorted(figures) == [
        f"{stem}_{task}.png"
        for stem, task in [
            ("failure_horizon", "pick_and_place"),
            ("failure_horizon", "stack2"),
            ("failure_traces", "pick_and_place"),
            ("failure_traces", "stack2"),
            ("gamma_sweep", "aaa_plugin"),
            ("gamma_sweep", "pick_and_place"),
            ("manual_al", "pick_and_place"),
            ("table1", "aaa_plugin"),
            ("table1", "pick_and_place"),
            ("table1", "stack2"),
        ]
    ]


def test_partial_and_corrupt_dir(tmp_path):
    jobs = [
        j
        for j in _jobs()
        if j.experiment == "table1"
        and j.task == "pick_and_place"
        and j.method != "al_rollout5"
        and j.seed < 3
    ]
    run_jobs(jobs, runner_jobs.echo, tmp_path, workers=1, progress=False)
    record_path(tmp_path, jobs[0]).write_text("{not json")
    md = write_report(tmp_path).read_text()
    assert _SECTION_FAILED not in md
    assert "| gamma_sweep | 0 | - | - | **missing: no records** |" in md
    assert "No `failure_prediction` records." in md
    assert "Missing methods: al_rollout5." in md
    assert "`pl` has no record for seeds 0 (1 seed)." in md
    assert "skipping corrupt record" in md
    assert _row(md, "Fetch 1-Cube pick and place")[5] == "no paired seeds"
    # Seeds 1 and 2 only (seed 0 of pl is corrupt): 0.5 vs 0.6 a loss, 0.8 vs 0.7 a win.
    assert _row(md, "Fetch 1-Cube pick and place")[1] == "1-1 (0)"


def test_record_missing_metrics_is_left_out_not_fatal(tmp_path):
    run_jobs(
        [
            Job("table1", "pick_and_place", "pl", 0, {"metrics": {"n_demos": 60}}),
            Job("failure_prediction", "stack2", "dae_T0", 0, {"metrics": {"rules": 3}}),
        ],
        runner_jobs.echo,
        tmp_path,
        workers=1,
        progress=False,
    )
    md = write_report(tmp_path).read_text()
    assert _SECTION_FAILED not in md
    assert "table1/pick_and_place/pl/seed-000 left out of Table 1" in md
    assert "failure_prediction/stack2/dae_T0/seed-000 left out of failure prediction" in md


def test_empty_and_missing_dir(tmp_path):
    path = write_report(tmp_path, tmp_path / "elsewhere")
    md = path.read_text()
    assert path == tmp_path / "elsewhere" / "report.md"
    assert "**No records found**" in md and "0 valid record(s)" in md
    with pytest.raises(FileNotFoundError):
        write_report(tmp_path / "nope")


def test_cli_report(tmp_path, capsys):
    from aril.cli import main

    run_jobs(
        [j for j in _jobs() if j.experiment == "manual_al"],
        runner_jobs.echo,
        tmp_path,
        workers=1,
        progress=False,
    )
    assert main(["report", str(tmp_path), "--out", str(tmp_path / "rep")]) == 0
    assert "wrote" in capsys.readouterr().out
    md = (tmp_path / "rep" / "report.md").read_text()
    assert (
        "3-0 (1)" in md
        and (tmp_path / "rep" / "figures" / "manual_al_pick_and_place.png").stat().st_size > 0
    )
    assert main(["report", str(tmp_path / "missing")]) == 2


def test_verdict_is_plain():
    assert verdict("AL", "PL", PairedComparison(22, 3, 0)).endswith("AL significantly better")
    v = verdict("AL", "PL", PairedComparison(9, 16, 0))
    assert v.startswith("AL ahead on 9 of 25 seeds, PL ahead on 16")
    assert v.endswith(f"p={_p(9, 16):.3g}: no significant difference")
    assert "PL significantly better" in verdict("AL", "PL", PairedComparison(2, 12, 1))
    assert "cannot reach" in verdict("AL", "PL", PairedComparison(3, 0, 2))


def test_records_are_json(full_report):
    out, _, jobs = full_report
    for j in jobs[:3]:
        assert json.loads(record_path(out, j).read_text())["job"]["method"] == j.method


def test_variants_are_told_apart_by_settings_not_names():
    from aril.report.manual import scoring_label
    from aril.report.paper import task_title

    def rec(job_params: dict, config_params: dict | None = None) -> dict:
        r = {"job": {"method": "manual_al_v2", "params": job_params}}
        return r if config_params is None else {**r, "config": {"params": config_params}}

    # The horizon the job ran with names the scoring, whatever the method is called; the
    # config's copy of the settings comes first, the job's params serve older records.
    assert scoring_label("manual_al_v2", [rec({"horizon": 1}, {"horizon": 3})]) == "3-step rollout"
    assert scoring_label("manual_al_v2", [rec({"horizon": 0})]) == "initial state"
    # No horizon, or records that disagree: the method's own name.
    assert scoring_label("manual_al_rollout5", [rec({})]) == "manual_al_rollout5"
    both = [rec({"horizon": 0}), rec({"horizon": 5})]
    assert scoring_label("manual_al_v2", both) == "manual_al_v2"
    assert task_title("stack2") == "Fetch 2-Cubes Stack"
    assert task_title("my_plugin_task") == "my_plugin_task"


def test_records_state_their_commit_and_the_report_lists_and_flags_them():
    from aril.provenance import code_provenance, describe

    code = code_provenance()
    head = subprocess.run(
        ["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=DATA, check=False
    )
    if head.returncode == 0:  # a git checkout: the commit is the checkout's
        assert code["commit"] == head.stdout.strip() and isinstance(code["dirty"], bool)
    lines = (DATA / "report_records.jsonl").read_text().splitlines()
    recs = [json.loads(line) for line in lines[:6]]
    recs[0]["code"] = {"commit": "a" * 40, "dirty": False}
    recs[1]["code"] = {"commit": "b" * 40, "dirty": True}
    md, _ = build_report(recs, source="test")
    row = next(x for x in md.splitlines() if x.startswith("- Code commit(s):"))
    assert "aaaaaaa (1)" in row and "bbbbbbb (dirty tree) (1)" in row
    assert "commit unknown (4)" in row
    assert "**1 record(s) made from a tree with uncommitted changes**" in row
    assert describe(None) == describe({"commit": None}) == "commit unknown"
