"""``aril train`` and ``aril evaluate``."""

from __future__ import annotations

import json

import pytest

from aril.cli import main
from aril.data.demos import collect
from aril.learn.bundle import ModelBundle

QUICK = ["--set", "policy_steps=200", "--set", "dae_steps=200", "--set", "dynamics_steps=100"]


@pytest.fixture(scope="module")
def demos_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("demos") / "pp.npz"
    collect("pick_and_place", 12, seed=0).save(path)
    return path


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory, demos_file):
    out = tmp_path_factory.mktemp("model") / "bundle"
    assert (
        main(["train", "--demos", str(demos_file), "--out", str(out), "--no-progress", *QUICK]) == 0
    )
    return out


def _error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_train_writes_a_bundle(model_dir):
    b = ModelBundle.load(model_dir, task="pick_and_place")
    assert b.config.policy_steps == 200 and b.config.dae_hidden == (8, 8)
    assert b.info["trajectories"] == 12


def test_train_config_file_set_and_seed(tmp_path, demos_file, capsys):
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({"policy_steps": 50, "dae_hidden": [4, 4], "seed": 1}))
    out = tmp_path / "b"
    assert (
        main(
            [
                "train",
                "--demos",
                str(demos_file),
                "--out",
                str(out),
                "--config",
                str(cfg),
                "--set",
                "dae_steps=30",
                "--set",
                "dynamics_steps=30",
                "--seed",
                "7",
                "--no-progress",
                "--json",
            ]
        )
        == 0
    )
    rec = json.loads(capsys.readouterr().out)
    assert rec["config"]["seed"] == 7  # --seed beats the file
    assert rec["config"]["dae_hidden"] == [4, 4] and rec["config"]["dae_steps"] == 30
    assert rec["transitions"] > 100 and "dae" in rec["score_stats"]
    assert ModelBundle.load(out).config.seed == 7
    # The k-step open-loop dynamics error on held-out demonstrations, against "no change".
    err = rec["dynamics_error"]
    assert list(err) == ["1", "2", "5", "10"]
    for e in err.values():
        assert e["starts"] > 0 and e["model_mse"] > 0 and e["no_change_mse"] > 0
    assert ModelBundle.load(out).info["dynamics_error"] == err


@pytest.mark.parametrize(
    ("extra", "named"),
    [
        (["--set", "policy_stepz=5"], "policy_stepz"),
        (["--set", "policy_steps=-5"], "policy_steps must be a positive integer, got -5"),
        (["--config", "/nonexistent/cfg.json"], "/nonexistent/cfg.json"),
    ],
)
def test_train_bad_input_is_one_line(tmp_path, demos_file, capsys, extra, named):
    code = main(
        ["train", "--demos", str(demos_file), "--out", str(tmp_path / "x"), "--no-progress", *extra]
    )
    assert code == 2
    line = _error_line(capsys)
    assert line.startswith("aril train: error:") and named in line
    assert not (tmp_path / "x").exists()


def test_train_missing_demos(tmp_path, capsys):
    assert main(["train", "--demos", str(tmp_path / "no.npz"), "--out", str(tmp_path / "o")]) == 2
    assert "no.npz" in _error_line(capsys)


def test_evaluate_json(model_dir, capsys):
    assert (
        main(
            [
                "evaluate",
                "--model",
                str(model_dir),
                "--task",
                "pick_and_place",
                "--episodes",
                "4",
                "--seed",
                "0",
                "--estimator",
                "dae_rollout",
                "--horizon",
                "3",
                "--multiple",
                "6",
                "--json",
            ]
        )
        == 0
    )
    rec = json.loads(capsys.readouterr().out)
    assert rec["episodes"] == 4 and len(rec["success"]) == 4
    assert 0.0 <= rec["success_rate"] <= 1.0
    assert rec["estimator"] == "dae_rollout(horizon=3)"
    u = rec["uncertainty"]
    assert len(u["peak"]) == len(u["first_alarm"]) == 4 and u["train_mean"] > 0
    assert rec["threshold"]["value"] == pytest.approx(6 * u["train_mean"])
    assert "traces" not in u


def test_evaluate_trains_a_missing_baseline_on_demand(model_dir, capsys):
    assert (
        main(
            [
                "evaluate",
                "--model",
                str(model_dir),
                "--task",
                "pick_and_place",
                "--episodes",
                "2",
                "--estimator",
                "mc_dropout",
                "--passes",
                "4",
                "--json",
            ]
        )
        == 0
    )
    captured = capsys.readouterr()
    assert "training it now" in captured.err
    assert json.loads(captured.out)["estimator"] == "mc_dropout(passes=4)"
    assert ModelBundle.load(model_dir).mc_dropout is None  # the saved bundle is untouched


def test_evaluate_plain_text_and_quantile(model_dir, capsys):
    assert (
        main(
            [
                "evaluate",
                "--model",
                str(model_dir),
                "--task",
                "pick_and_place",
                "--episodes",
                "2",
                "--estimator",
                "dae",
                "--quantile",
                "0.2",
                "--calib-demos",
                "5",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "success" in out and "threshold" in out and "(quantile)" in out


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["--task", "stack2"], "for task 'pick_and_place', expected 'stack2'"),
        (["--estimator", "vibes"], "valid estimators: dae, dae_rollout"),
        (["--estimator", "dae", "--horizon", "3"], "apply to dae_rollout"),
        (["--horizon", "3"], "--horizon needs --estimator"),
    ],
)
def test_evaluate_bad_input_is_one_line(model_dir, capsys, argv, named):
    base = ["evaluate", "--model", str(model_dir), "--episodes", "2"]
    if "--task" not in argv:
        base += ["--task", "pick_and_place"]
    assert main(base + argv) == 2
    line = _error_line(capsys)
    assert line.startswith("aril evaluate: error:") and named in line


def test_evaluate_missing_model(tmp_path, capsys):
    assert (
        main(
            [
                "evaluate",
                "--model",
                str(tmp_path / "none"),
                "--task",
                "pick_and_place",
                "--episodes",
                "2",
            ]
        )
        == 2
    )
    assert "no such model bundle directory" in _error_line(capsys)


def test_evaluate_negative_numbers_are_rejected(model_dir, capsys):
    with pytest.raises(SystemExit) as e:
        main(
            ["evaluate", "--model", str(model_dir), "--task", "pick_and_place", "--episodes", "-3"]
        )
    assert e.value.code == 2
    assert "-3" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "seed"),
    [
        (["--gate", "mc_dropout:passes=4/multiple:k=2", "--seed", "7"], 7),
        (["--estimator", "mc_dropout", "--passes", "4", "--multiple", "2", "--seed", "7"], 7),
        (["--gate", "mc_dropout:passes=4,seed=3/multiple:k=2", "--seed", "7"], 3),
    ],
)
def test_mc_dropout_masks_follow_the_seed_flag_either_way(argv, seed):
    import argparse

    from aril.cli.gates import add_gate_arguments, gate_from_args

    p = argparse.ArgumentParser()
    add_gate_arguments(p, "none")
    p.add_argument("--seed", type=int, default=0)
    name, params, gate = gate_from_args(p.parse_args(argv), None)
    assert name == "mc_dropout" and params == {"passes": 4, "seed": seed}
    assert gate is not None and gate.params == params
