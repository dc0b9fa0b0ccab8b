"""``aril render``: videos of monitored rollouts and the failure strip, decoded and checked."""

from __future__ import annotations

import imageio.v2 as iio2
import imageio.v3 as iio
import numpy as np
import pytest

from aril.cli import main
from aril.data.demos import collect
from aril.experiments.presets import SMOKE
from aril.gate.fitting import fit
from aril.gate.monitor import Monitor
from aril.gate.uncertainty import make_estimator
from aril.learn.config import TrainConfig
from aril.render import make_monitor, render_rollouts, write_failure_strip
from aril.render.strip import spread_steps
from aril.settings import Gate
from aril.tasks import get_task

SMALL = {"width": 160, "height": 120}
FRAME = (160, 160)  # a 160x120 camera frame over a 40-pixel trace panel: (height, width)
# Every score is above 1e-6 x the train mean.
FORCE_ALARM = {"gate": Gate("dae_rollout", {"horizon": 5}, "multiple", {"k": 1e-6})}

ALARM_RGB = np.array([214, 39, 40])
EXPERT_RGB = np.array([230, 126, 0])
POLICY_RGB = np.array([31, 119, 180])


@pytest.fixture(scope="module")
def bundle():
    demos = collect("pick_and_place", 4, seed=0)
    return fit(demos, TrainConfig.for_task("pick_and_place", **SMOKE.train_overrides))


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory, bundle):
    return bundle.save(tmp_path_factory.mktemp("model") / "bundle")


def _no_threshold(bundle) -> Monitor:
    """The default estimator with no threshold: a trace that never alarms on its score."""
    return Monitor.from_parts(bundle, make_estimator("dae_rollout", bundle, horizon=5), None)


def _swatch(frame: np.ndarray) -> np.ndarray:
    """Mean colour of the caption band's solid left swatch."""
    return frame[1:5, 0:2].reshape(-1, 3).mean(axis=0)


def _near(rgb: np.ndarray, want: np.ndarray, tol: float = 40.0) -> bool:
    return bool(np.abs(rgb - want).max() < tol)


def test_mp4_holds_every_state_and_hold(tmp_path, bundle):
    out = tmp_path / "r.mp4"
    s = render_rollouts(bundle, out, episodes=2, monitor=_no_threshold(bundle), **SMALL)
    assert s["format"] == "mp4" and s["size"] == [160, 160]
    for ep in s["episodes"]:  # no threshold: the policy runs every episode to its end
        assert ep["alarm_step"] is None and ep["expert_steps"] == 0
        assert ep["frames"] == ep["policy_steps"] + 1
    want = sum(e["policy_steps"] + e["expert_steps"] + 1 + e["hold_frames"] for e in s["episodes"])
    assert s["frames"] + s["hold_frames"] == want
    reader = iio2.get_reader(out, format="FFMPEG")
    frames = list(reader.iter_data())  # list(reader) would take its length, inf, as a hint
    reader.close()
    assert len(frames) == want
    assert frames[0].shape == (*FRAME, 3)
    assert s["frames_per_s"] > 0 and s["seconds"]["render"] > 0
    assert [p.name for p in tmp_path.iterdir()] == ["r.mp4"]  # no temporary file left


def test_gif_alarm_shows_the_expert_taking_over(tmp_path, bundle):
    out = tmp_path / "r.gif"
    s = render_rollouts(bundle, out, episodes=1, fps=10, **FORCE_ALARM, **SMALL)
    (ep,) = s["episodes"]
    assert ep["alarm_step"] == 0 and "above threshold" in ep["alarm_reason"]
    assert ep["policy_steps"] == 0 and ep["expert_steps"] > 0
    assert ep["solved"] and ep["solved_by"] == "expert"
    assert ep["policy_alone_solved"] is not None
    frames = iio.imread(out, index=None)
    # A GIF holds one frame per state; the alarm and the outcome are held by duration.
    assert frames.shape[0] == ep["expert_steps"] + 1 == s["frames"]
    assert frames.shape[1:3] == FRAME
    durations = [iio.immeta(out, index=i)["duration"] for i in range(frames.shape[0])]
    assert sum(durations) == pytest.approx(1000 * (s["frames"] + s["hold_frames"]) / 10)
    assert durations[0] == pytest.approx(100 * (1 + 10))  # the alarm frame, held 1 s
    rgb = frames[..., :3].astype(float)
    assert _near(_swatch(rgb[0]), ALARM_RGB)
    assert all(_near(_swatch(f), EXPERT_RGB) for f in rgb[1:])
    # The trace panel marks the alarm in red from the first frame on.
    panel = rgb[0, 120:]
    assert (np.abs(panel - ALARM_RGB).max(axis=-1) < 40).sum() > 10


def test_policy_frames_are_captioned_policy(tmp_path, bundle):
    out = tmp_path / "p.gif"
    s = render_rollouts(
        bundle, out, episodes=1, monitor=_no_threshold(bundle), end_hold_s=0, **SMALL
    )
    frames = iio.imread(out, index=None)[..., :3].astype(float)
    assert frames.shape[0] == s["episodes"][0]["policy_steps"] + 1
    assert all(_near(_swatch(f), POLICY_RGB) for f in frames)


def test_failed_write_leaves_the_old_file(tmp_path, bundle, monkeypatch):
    out = tmp_path / "r.mp4"
    out.write_bytes(b"old")

    def boom(*args, **kwargs):
        raise RuntimeError("encoder broke")

    monkeypatch.setattr("aril.render.video.VideoSink.add", boom)
    with pytest.raises(RuntimeError, match="encoder broke"):
        render_rollouts(bundle, out, episodes=1, **FORCE_ALARM, **SMALL)
    assert out.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["r.mp4"]


def test_failure_strip_png(tmp_path, bundle):
    out = tmp_path / "strip.png"
    info = write_failure_strip(
        bundle, out, n_frames=4, columns=2, search=5, min_alarm_step=0, **FORCE_ALARM, **SMALL
    )
    img = iio.imread(out)
    assert img.shape[1] == 2 * 160 + 4 and [img.shape[1], img.shape[0]] == info["size"]
    assert info["alarm_step"] == 0 and info["steps"] >= 1
    shown = info["steps_shown"]
    assert len(shown) == 4 and shown[0] == 0 and shown[-1] == info["steps"]


def test_spread_steps_keeps_the_required_ones():
    assert spread_steps(50, (0, 22, 50), 6) == [0, 11, 22, 29, 36, 50]
    assert spread_steps(2, (0, 1, 2), 6) == [0, 1, 2]


def test_default_gate_is_the_papers(bundle):
    gate = get_task("pick_and_place").default_gate()
    assert gate == Gate("dae_rollout", {"horizon": 5}, "multiple", {"k": 6.0})
    assert get_task("stack2").default_gate().rule_params == {"k": 1.1}
    m = make_monitor(bundle)  # no gate: the task's
    assert m.gate == gate and m.estimator.key == "dae_rollout(horizon=5)"
    assert m.threshold.rule == "multiple" and m.threshold.params["k"] == 6.0
    with pytest.raises(ValueError, match="not both"):
        make_monitor(bundle, gate, monitor=m)
    with pytest.raises(ValueError, match="needs calibration states"):
        make_monitor(bundle, Gate("dae", {}, "quantile", {"alpha": 0.05}))


def test_cli_render_json(tmp_path, model_dir, capsys):
    import json

    out = tmp_path / "v.gif"
    argv = ["render", "--model", str(model_dir), "--task", "pick_and_place", "--episodes", "1"]
    argv += ["--out", str(out), "--width", "160", "--height", "120"]
    argv += ["--estimator", "dae_rollout", "--horizon", "5", "--multiple", "1e-6"]
    assert main([*argv, "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["strip"] is None
    video = rec["video"]
    assert video["gate"]["threshold"]["params"]["k"] == 1e-6
    assert iio.imread(out, index=None).shape[0] == video["frames"]


def test_cli_always_alarming_gate_hands_over_at_step_0(tmp_path, model_dir, capsys):
    out = tmp_path / "a.gif"
    argv = ["render", "--model", str(model_dir), "--task", "pick_and_place", "--episodes", "1"]
    argv += ["--out", str(out), "--width", "160", "--height", "120"]
    assert main([*argv, "--gate", "dae:/multiple:k=0.0001"]) == 0
    summary = capsys.readouterr().out
    assert "the policy solved 0; the monitor alarmed in 1" in summary
    assert "the expert then solved 1" in summary
    frames = iio.imread(out, index=None)[..., :3].astype(float)
    assert _near(_swatch(frames[0]), ALARM_RGB)  # the first state shown is the alarm
    assert all(_near(_swatch(f), EXPERT_RGB) for f in frames[1:])


def _error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.mark.parametrize(
    ("extra", "named"),
    [
        (["--out", "v.avi"], "'.avi'"),
        (["--task", "stack2", "--out", "v.mp4"], "expected 'stack2'"),
        ([], "nothing to write"),
        (["--strip", "s.jpg"], "s.jpg"),
        (["--estimator", "dae", "--horizon", "3", "--out", "v.mp4"], "apply to dae_rollout"),
        (["--multiple", "3", "--out", "v.mp4"], "--multiple needs --estimator"),
        (["--gate", "dae/multiple:k=6", "--estimator", "dae", "--out", "v.mp4"], "replaces"),
        (["--gate", "dae/bogus", "--out", "v.mp4"], "unknown threshold rule 'bogus'"),
    ],
)
def test_cli_bad_input_is_one_line(tmp_path, model_dir, capsys, monkeypatch, extra, named):
    monkeypatch.chdir(tmp_path)
    argv = ["render", "--model", str(model_dir), "--episodes", "1"]
    if "--task" not in extra:
        argv += ["--task", "pick_and_place"]
    assert main(argv + extra) == 2
    line = _error_line(capsys)
    assert line.startswith("aril render: error:") and named in line
    assert list(tmp_path.iterdir()) == []


def test_cli_unwritable_path(tmp_path, model_dir, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    out = blocker / "v.mp4"
    argv = ["render", "--model", str(model_dir), "--task", "pick_and_place", "--out", str(out)]
    assert main(argv) == 2
    assert "cannot write there" in _error_line(capsys)
    assert [p.name for p in tmp_path.iterdir()] == ["file"]


def test_cli_no_caught_failure_is_one_line(tmp_path, model_dir, capsys):
    # Every score alarms, so the first alarm is always at step 0, which does not count.
    argv = ["render", "--model", str(model_dir), "--task", "pick_and_place"]
    argv += ["--strip", str(tmp_path / "s.png"), "--gate", "dae_rollout:horizon=5/multiple:k=1e-6"]
    argv += ["--strip-search", "2"]
    assert main(argv) == 2
    assert "no caught failure" in _error_line(capsys)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--task", "pickup"], "pickup"),
        (["--episodes", "-1"], "-1"),
        (["--width", "161"], "161"),
        (["--gate", "dae"], "no threshold rule"),
    ],
)
def test_cli_bad_numbers_and_names(model_dir, capsys, extra, needle):
    argv = ["render", "--model", str(model_dir), "--out", "v.mp4"]
    if "--task" not in extra:
        argv += ["--task", "pick_and_place"]
    with pytest.raises(SystemExit) as e:
        main(argv + extra)
    assert e.value.code == 2
    assert needle in capsys.readouterr().err.strip().splitlines()[-1]
