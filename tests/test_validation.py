"""``aril validate-choices``: the validation stream and the design-choice checks."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from aril.cli import main
from aril.data.demos import STREAMS, collect, instance_seeds
from aril.experiments.validation import CHECKS, _verdict, get_check, summary_markdown
from aril.gate.fitting import fit
from aril.learn.config import TrainConfig
from aril.loop.evaluate import evaluate_policy
from aril.tasks.fetch.experts import PICK_GAIN, pick_and_place_expert

TASK = "pick_and_place"


def test_validation_seeds_are_disjoint_from_every_other_stream():
    val = {s for seed in range(5) for s in instance_seeds(seed, 2000, "validation")}
    assert len(val) == 5 * 2000
    # Training, calibration and test instances of many experiment seeds.
    for name in STREAMS:
        if name == "validation":
            continue
        other = {s for seed in range(30) for s in instance_seeds(seed, 500, name)}
        assert not val & other, name
    assert all(s % 2 == 0 for s in val)  # never a (odd) test seed


@pytest.fixture(scope="module")
def tiny_bundle():
    cfg = TrainConfig.for_task(TASK, policy_steps=5, dae_steps=5)
    return fit(collect(TASK, 3, seed=0, stream="passive"), cfg, with_dynamics=False)


def test_evaluate_policy_default_stream_is_the_test_set(tiny_bundle):
    default = evaluate_policy(tiny_bundle, TASK, 2)
    assert default.instance_seeds == instance_seeds(0, 2, "test")
    val = evaluate_policy(tiny_bundle, TASK, 2, stream="validation")
    assert val.instance_seeds == instance_seeds(0, 2, "validation")
    assert not set(val.instance_seeds) & set(default.instance_seeds)
    with pytest.raises(ValueError, match="unknown instance stream 'nope'"):
        evaluate_policy(tiny_bundle, TASK, 2, stream="nope")


def test_expert_gain_keyword():
    s = np.zeros(31)
    s[3:6] = [0.3, 0.0, 0.0]  # cube 30 cm away: a saturated move at any gain
    s[0:3] = [0.299, 0.0, 0.2]  # 1 mm off in x: the gain shows
    s[28:31] = [0.5, 0.5, 0.5]
    assert np.array_equal(pick_and_place_expert(s), pick_and_place_expert(s, gain=PICK_GAIN))
    assert not np.array_equal(pick_and_place_expert(s), pick_and_place_expert(s, gain=40.0))


def test_verdicts():
    # higher is better
    assert _verdict([0.8, 0.7, 0.9], [0.6, 0.5, 0.7], +1)[0] == "holds"
    assert _verdict([0.5, 0.5, 0.5], [0.8, 0.81, 0.79], +1)[0] == "fails"
    assert _verdict([0.5, 0.9, 0.5], [0.8, 0.4, 0.8], +1)[0] == "unclear"
    # lower is better: an alternative with a lower error is the better one
    v, stats = _verdict([2.0, 2.1, 2.2], [1.0, 1.05, 1.1], -1)
    assert v == "fails"
    assert stats["default_losses"] == 3 and stats["alt_minus_default"] == pytest.approx(-1.05)
    lo, hi = stats["ci95"]
    assert lo < -1.05 < hi < 0


def test_check_names_and_bad_input(capsys):
    assert len({c.name for c in CHECKS}) == len(CHECKS)
    for c in CHECKS:
        assert c.default in {k.name for k in c.candidates}, c.name
    with pytest.raises(ValueError, match="unknown check 'decay'; valid checks: policy_lr_decay"):
        get_check("decay")
    assert main(["validate-choices", "--out", "/nonexistent/x", "--check", "decay"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown check 'decay'" in err[0]


def _summary_means(text: str) -> dict[tuple[str, str, str, str], float]:
    out = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) == 8 and re.fullmatch(r"-?\d+\.\d{3}", cells[5]):
            out[(cells[0], cells[2], cells[3], cells[4])] = float(cells[5])
    return out


@pytest.mark.slow
def test_quick_run_writes_records_that_the_summary_agrees_with(tmp_path, capsys):
    names = ["policy_lr_decay", "dae_budget", "dynamics_lr_decay"]
    argv = ["validate-choices", "--quick", "--out", str(tmp_path), "--no-progress"]
    assert main(argv + [x for n in names for x in ("--check", n)]) == 0
    printed = capsys.readouterr().out
    summary = (tmp_path / "summary.md").read_text()
    means = _summary_means(summary)
    seen = 0
    for n in names:
        rec = json.loads((tmp_path / f"{n}.json").read_text())
        assert rec["stream"] == "validation" and rec["quick"] is True
        assert f"{n}: {rec['verdict']}" in printed
        assert f"| {n} |" in summary and rec["verdict"] in summary
        for size, cands in rec["results"].items():
            for cand, metrics in cands.items():
                for metric in rec["metrics"]:
                    vals = metrics[metric]["per_seed"]
                    assert len(vals) == len(rec["seeds"])
                    assert metrics[metric]["mean"] == pytest.approx(np.mean(vals))
                    assert means[(n, size, cand, metric)] == pytest.approx(
                        metrics[metric]["mean"], abs=5e-4
                    )
                    seen += 1
    assert seen == len(means)  # the summary has no row the records lack
    # The summary is a pure function of the records.
    recs = [json.loads((tmp_path / f"{n}.json").read_text()) for n in names]
    assert summary_markdown(recs) == summary


COMMITTED = Path(__file__).resolve().parents[1] / "docs" / "results" / "validation"


def test_committed_records_cover_every_check_and_match_their_summary():
    recs = []
    for c in CHECKS:
        rec = json.loads((COMMITTED / f"{c.name}.json").read_text())
        assert rec["check"] == c.name and rec["stream"] == "validation"
        assert rec["quick"] is False and rec["default"] == c.default
        assert [int(n) for n in rec["results"]] == list(c.n_demos)
        recs.append(rec)
    # summary.md is exactly what the records give (no hand edits, no stale rows).
    assert summary_markdown(recs) == (COMMITTED / "summary.md").read_text()
