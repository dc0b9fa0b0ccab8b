"""``aril expert-check`` and ``aril collect`` from the command line."""

import json

import pytest

from aril.cli import main
from aril.data.demos import DemoDataset


def test_expert_check_json_parses(capsys):
    assert main(["expert-check", "--task", "pick_and_place", "--episodes", "3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["task"] == "pick_and_place" and out["episodes"] == 3
    assert 0.0 <= out["success_rate"] <= 1.0 and out["mean_steps"] > 0


def test_expert_check_takeover_json(capsys):
    argv = ["expert-check", "--task", "stack2", "--episodes", "2", "--takeover", "--json"]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["takeover"] is True


def test_collect_writes_a_dataset(tmp_path, capsys):
    out = tmp_path / "demos.npz"
    assert main(["collect", "--task", "stack2", "--episodes", "2", "--out", str(out)]) == 0
    ds = DemoDataset.load(out, task="stack2")
    assert len(ds) == 2 and all(t.success for t in ds.trajectories)


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["expert-check", "--task", "pickup", "--episodes", "2"], "pickup"),
        (["expert-check", "--task", "stack2", "--episodes", "-3"], "-3"),
        (["collect", "--task", "stack2", "--episodes", "0", "--out", "x.npz"], "0"),
    ],
)
def test_bad_arguments_name_the_bad_value(argv, needle, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert needle in err
