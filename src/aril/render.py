"""Videos and picture strips of monitored rollouts (``aril render``).

:func:`render_rollouts` runs a bundle's policy under :class:`aril.monitor.Monitor` on test
instances, renders every state off-screen (MuJoCo through EGL) and writes one video, MP4 or
GIF. Under each camera frame runs the uncertainty trace so far, with the threshold line; at
an alarm a red marker and a vertical line mark the takeover, and the scripted expert
(:func:`aril.experts.make_expert`) finishes the episode, as it would in active learning
(with its full step budget counted from the takeover, as :func:`aril.data.demonstrate`
gives it). A caption band on top of each frame says who acts (``policy``, ``ALARM``,
``expert``); the last frame of an episode says how it ended. After an alarm the episode is
also run on from a snapshot of the alarm state with the policy alone, without the expert
and without drawing it, so that the video can say whether the alarm caught a failure.

:func:`failure_strip` (:func:`write_failure_strip` for a PNG) draws a few frames of a
*caught failure*: a test episode which the policy, run alone to the end (alarms do not stop
it, as in :func:`aril.evaluate.evaluate_policy`), does not solve, and in which the monitor
alarmed. That is a true positive of the paper's failure prediction (section 4.2): the
failure the monitor would have handed over before.

Cost. The trace panel is drawn with matplotlib (Agg) twice per episode, without and with the
whole trace, on one reused figure; each frame then reveals the full version up to the
current step's pixel column (a numpy slice copy), and the alarm marker and a cursor are
painted with numpy. Caption text is drawn with Pillow on the band alone. Camera rendering
dominates the cost of a frame (see the ``seconds`` of the summary).

Gate. The estimator and threshold are given as names and parameters (:func:`resolve_gate`),
and :func:`_monitor_for` alone turns them into a monitor.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from aril.data import instance_seeds, umask_mode
from aril.envs.instances import sample_instance
from aril.evaluate import TEST_STREAM
from aril.monitor import Monitor

if TYPE_CHECKING:
    from aril.bundle import ModelBundle
    from aril.envs.task_env import TaskEnv
    from aril.uncertainty import Threshold

VIDEO_FORMATS = {".mp4": "mp4", ".gif": "gif"}
"""Video file formats by file extension."""

CAMERA = {"distance": 1.5, "azimuth": 145.0, "elevation": -22.0, "lookat": (1.3, 0.75, 0.6)}
"""The free camera: closer than gymnasium-robotics' default (2.5 m away), which leaves the
cube a few pixels wide; this one frames the table top, the gripper and the goal region."""

DEFAULT_ESTIMATOR = "dae_rollout"
"""The gate's default estimator: Algorithm 2, the DAE over an imagined rollout..."""
DEFAULT_HORIZON = 5
"""...of 5 steps (Table 3)."""

FPS = 10.0
"""Default frames per second: 2.5 times slower than real time (a control step is 0.04 s),
slow enough to follow the trace."""

ALARM_HOLD_S = 1.0
"""Seconds the alarm frame is held."""
END_HOLD_S = 1.5
"""Seconds the last frame of an episode (with its outcome) is held."""

PANEL_FRACTION = 1 / 3
"""Height of the trace panel as a fraction of the camera frame's height."""

# Colours (RGB) of the caption bands and of the trace.
_POLICY_RGB = (31, 119, 180)
_ALARM_RGB = (214, 39, 40)
_EXPERT_RGB = (230, 126, 0)
_SOLVED_RGB = (34, 139, 34)
_FAILED_RGB = (178, 24, 24)
_AFTER_RGB = (120, 120, 120)


def _hex(rgb: tuple[int, int, int]) -> str:
    return "#{:02x}{:02x}{:02x}".format(*rgb)


# --- the gate ----------------------------------------------------------------------------------


def default_multiple(task: str, estimator: str) -> float:
    """The paper's threshold multiple k for ``estimator`` on ``task`` (Table 3).

    ``dae_rollout``: 6 (1 cube) or 1.1 (2 cubes), Table 3's 5-step setting; ``dae``: 1.5 or
    1.1. The paper gives none for the baselines.

    Raises:
        ValueError: for ``mc_dropout`` and ``ensemble``.
    """
    from aril.tasks import get_task

    method = {"dae_rollout": "al_rollout5", "dae": "al_dae"}.get(estimator)
    if method is None:
        raise ValueError(
            f"the paper gives no threshold multiple for {estimator!r}; give a threshold "
            "(--multiple K or --quantile ALPHA)"
        )
    return get_task(task).sizes("paper").table1[method].k


def resolve_gate(
    task: str,
    estimator: str | None = None,
    params: dict[str, Any] | None = None,
    rule: str | None = "multiple",
    rule_params: dict[str, Any] | None = None,
) -> tuple[str, dict[str, Any], str | None, dict[str, Any]]:
    """Fill in the defaults of a gate: ``(estimator, params, rule, rule_params)``.

    Defaults: ``dae_rollout`` with ``horizon=5``; rule ``multiple`` with the paper's k
    (:func:`default_multiple`). ``rule`` is ``multiple`` (``{"k": K}``), ``quantile``
    (``{"alpha": A, "calib_demos": N}``, N default 30: held-out expert demonstrations, as
    ``aril evaluate --quantile``) or ``None`` (no threshold: the trace never alarms).
    """
    name = DEFAULT_ESTIMATOR if estimator is None else estimator
    p = dict(params or {})
    if name == "dae_rollout":
        p.setdefault("horizon", DEFAULT_HORIZON)
    rp = dict(rule_params or {})
    if rule == "multiple":
        if rp.get("k") is None:
            rp["k"] = default_multiple(task, name)
    elif rule == "quantile":
        if "alpha" not in rp:
            raise ValueError("the quantile rule needs alpha")
        rp.setdefault("calib_demos", 30)
    elif rule is not None:
        raise ValueError(f"unknown threshold rule {rule!r}; valid rules: multiple, quantile")
    return name, p, rule, rp


def _monitor_for(
    bundle: ModelBundle,
    estimator: str,
    params: dict[str, Any],
    rule: str | None,
    rule_params: dict[str, Any],
    seed: int = 0,
) -> Monitor:
    """Build the monitor of a resolved gate (:func:`resolve_gate`).

    This is the only place in this module that builds estimators and thresholds, so that
    it can be pointed at a core gate value when there is one. A baseline network the bundle
    lacks is trained first (as ``aril evaluate`` does); the quantile rule calibrates on
    ``calib_demos`` expert demonstrations of the ``calibrate`` stream at ``seed``.
    """
    from aril.bundle import BASELINES
    from aril.train import train_baselines
    from aril.uncertainty import make_estimator, multiple_threshold, quantile_threshold

    if estimator in BASELINES and getattr(bundle, estimator) is None:
        bundle = train_baselines(bundle, [estimator])
    est = make_estimator(estimator, bundle, **params)
    threshold: Threshold | None = None
    if rule == "multiple":
        threshold = multiple_threshold(bundle, est, rule_params["k"])
    elif rule == "quantile":
        from aril.data import collect

        calib = collect(bundle.task, int(rule_params["calib_demos"]), seed, stream="calibration")
        threshold = quantile_threshold(est, calib.arrays()["states"], rule_params["alpha"])
    return Monitor.from_parts(bundle, est, threshold)


def _gate_label(monitor: Monitor) -> str:
    """A short description of the gate, for the trace panel."""
    est = monitor.estimator
    if est is None:
        return "no estimator"
    text = est.name + (f" T={est.params['horizon']}" if "horizon" in est.params else "")
    thr = monitor.threshold
    if thr is None:
        return f"{text}, no threshold"
    if thr.rule == "multiple":
        return f"{text}, threshold {thr.params['k']:g}× train mean"
    return f"{text}, threshold: {thr.rule} α={thr.params['alpha']:g}"


# --- rollouts ----------------------------------------------------------------------------------


@dataclass
class _Episode:
    """One rendered episode: a camera frame, a score and an actor per state shown."""

    instance_seed: int
    frames: list[np.ndarray] = field(default_factory=list)
    scores: list[float] = field(default_factory=list)
    """Uncertainty of each state (the monitor's before an alarm, the estimator's on the
    expert's states after it; NaN for the final state, which nobody acts in)."""
    actors: list[str] = field(default_factory=list)
    """``policy``, ``alarm`` (the state the monitor alarmed in; the expert acts in it),
    ``expert`` or ``end`` (the final state)."""
    alarm: int | None = None
    reason: str | None = None
    solved: bool = False
    policy_alone_solved: bool | None = None

    @property
    def steps(self) -> int:
        return len(self.actors) - 1

    @property
    def policy_steps(self) -> int:
        return self.steps if self.alarm is None else self.alarm

    def outcome(self) -> tuple[list[str], tuple[int, int, int]]:
        """The closing caption: lines of text and a colour."""
        n = self.steps
        if n == 0 and self.solved:
            return ["already solved in its first state"], _SOLVED_RGB
        if self.alarm is None:
            if self.solved:
                return [f"SOLVED by the policy at step {n}"], _SOLVED_RGB
            return [
                f"FAILED: out of time at step {n}",
                "and the monitor never alarmed (a missed failure)",
            ], _FAILED_RGB
        k = n - self.alarm
        if self.policy_alone_solved is None:
            after = ""
        elif self.policy_alone_solved:
            after = "the policy alone would also have solved it (a false alarm)"
        else:
            after = "the policy alone would have failed (a caught failure)"
        if self.solved:
            return [f"SOLVED by the expert in {k} steps after the alarm", after], _SOLVED_RGB
        return [f"FAILED: the expert ran out of its {k} steps", after], _FAILED_RGB


def _make_render_env(task: str, width: int, height: int) -> TaskEnv:
    """A task env that renders RGB frames off-screen from :data:`CAMERA`."""
    from aril.envs import make_env

    # MuJoCo picks its GL platform when the first renderer is built; without a display only
    # EGL works, so default to it (an explicit MUJOCO_GL wins).
    os.environ.setdefault("MUJOCO_GL", "egl")
    env = make_env(task, render_mode="rgb_array", width=width, height=height)
    cam = dict(CAMERA)
    cam["lookat"] = np.array(cam["lookat"], dtype=np.float64)
    # Read by the renderer when it builds its viewer, on the first render.
    env.env.unwrapped.mujoco_renderer.default_cam_config = cam
    return env


class _Clock:
    """Accumulated wall time per named part of the work."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    @contextmanager
    def __call__(self, part: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[part] = self.seconds.get(part, 0.0) + time.perf_counter() - t0


def _run_episode(
    env: TaskEnv, monitor: Monitor, expert: Any, inst_seed: int, clock: _Clock
) -> _Episode:
    """Run one monitored episode with an expert takeover at the first alarm, rendering it."""
    task = env.task
    ep = _Episode(inst_seed)

    def show(actor: str, score: float) -> None:
        with clock("render"):
            ep.frames.append(env.render())
        ep.actors.append(actor)
        ep.scores.append(score)

    env.reset(options={"instance": sample_instance(task.name, inst_seed)})
    monitor.reset()
    s = env.flat_state()
    snap = None
    solved = env.solved(s)
    while not solved:
        with clock("simulate"):
            action, u, alarm = monitor.step(s)
        if alarm:
            ep.alarm = env.steps
            reasons = monitor.trace.reasons
            ep.reason = reasons[-1][1] if reasons else None
            snap = env.snapshot()
            show("alarm", u)
            break
        show("policy", u)
        with clock("simulate"):
            s, solved, out_of_time = env.advance(action)
        if out_of_time:
            break
    if ep.alarm is not None:
        est = monitor.estimator
        budget = task.max_steps  # counted from the takeover, as aril.data.demonstrate does
        for k in range(budget):
            with clock("simulate"):
                a = np.asarray(expert(s), dtype=np.float64)
                s, solved, _ = env.advance(a)
            if solved or k == budget - 1:
                break
            with clock("simulate"):
                u = _score(est, s)
            show("expert", u)
    show("end", math.nan)
    ep.solved = bool(solved)
    if snap is not None:
        with clock("simulate"):
            ep.policy_alone_solved = _policy_alone(env, monitor.bundle, snap)
    return ep


def _score(est: Any, state: np.ndarray) -> float:
    """The estimator's score of one expert state, for the trace only (NaN if it fails)."""
    if est is None:
        return math.nan
    try:
        return float(est.score(state[None])[0])
    except Exception:  # the drawing must not stop for a score nobody acts on
        return math.nan


def _policy_alone(env: TaskEnv, bundle: ModelBundle, snap: Any) -> bool:
    """Whether the policy, run on from ``snap`` without the expert, solves the episode."""
    env.restore(snap)
    s = env.flat_state()
    while True:
        try:
            s, solved, out_of_time = env.advance(bundle.act(s[None])[0])
        except ValueError:  # a non-finite state or action: the policy cannot go on
            return False
        if solved or out_of_time:
            return bool(solved)


# --- drawing -----------------------------------------------------------------------------------


@lru_cache(maxsize=8)
def _font(size: int, bold: bool = False) -> Any:
    """DejaVu Sans at ``size`` pixels: it ships with matplotlib, so it is always there."""
    from matplotlib import font_manager
    from PIL import ImageFont

    prop = font_manager.FontProperties(family="DejaVu Sans", weight="bold" if bold else "normal")
    return ImageFont.truetype(font_manager.findfont(prop), size)


def _band(
    img: np.ndarray,
    lines: Sequence[str],
    rgb: tuple[int, int, int],
    where: str = "top",
    right: str = "",
    alpha: float = 0.8,
    size: int | None = None,
) -> None:
    """Paint a caption band with ``lines`` of text over the top or bottom of ``img``.

    A solid swatch of ``rgb`` at the band's left edge says who acts at a glance (and gives
    tests a pixel to check); the rest of the band is ``rgb`` blended over the picture.
    ``size``: font size in pixels (default: scaled to the width of ``img``).
    """
    from PIL import Image, ImageDraw

    h, w = img.shape[:2]
    size = _font_size(w) if size is None else size
    line_h = round(size * 1.35)
    bh = min(h, _band_height(size, len(lines)))
    rows = slice(0, bh) if where == "top" else slice(h - bh, h)
    region = img[rows].astype(np.float32)
    region = region * (1.0 - alpha) + np.asarray(rgb, dtype=np.float32) * alpha
    pil = Image.fromarray(region.astype(np.uint8))
    draw = ImageDraw.Draw(pil)
    sw = max(4, size // 2)
    draw.rectangle((0, 0, sw - 1, bh - 1), fill=rgb)
    pad = round(size * 0.25)
    for i, text in enumerate(lines):
        font = _font(size, bold=i == 0)
        draw.text((sw + pad + 2, pad + i * line_h), text, fill=(255, 255, 255), font=font)
    if right:
        font = _font(max(8, size - 2))
        tw = draw.textlength(right, font=font)
        draw.text((w - tw - pad - 2, pad + 1), right, fill=(235, 235, 235), font=font)
    img[rows] = np.asarray(pil)


class _TracePanel:
    """The uncertainty trace under a frame, on one matplotlib figure reused per episode.

    :meth:`prepare` draws the panel twice: the background (axes, threshold line, gate
    label) and the same with the episode's whole trace. :meth:`frame` then shows the trace
    up to a step by copying the full drawing's columns up to that step's pixel column, and
    paints the alarm marker and a cursor with numpy: no matplotlib work per frame.
    """

    def __init__(self, width: int, height: int) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.width, self.height = width, height
        dpi = 100
        self.fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(self.fig)
        self.pt = max(5.0, width / 70)  # font size (points) for labels, scaled to the panel
        px = self.pt * dpi / 72
        left, right = 4.2 * px, 1.0 * px
        bottom, top = 1.9 * px, 1.7 * px
        self.ax = self.fig.add_axes(
            (left / width, bottom / height, 1 - (left + right) / width, 1 - (top + bottom) / height)
        )
        self.radius = max(2, round(height / 30))

    def _draw(self) -> np.ndarray:
        self.canvas.draw()
        img = np.asarray(self.canvas.buffer_rgba())[..., :3].copy()
        if img.shape[:2] != (self.height, self.width):
            raise RuntimeError(f"trace panel drew {img.shape[:2]}, not {self.height, self.width}")
        return img

    def prepare(
        self,
        scores: Sequence[float],
        split: int | None,
        threshold: float | None,
        x_max: int,
        label: str,
        after: str = "expert",
    ) -> None:
        """Draw the background and the full trace of one episode.

        Args:
            scores: one score per state (NaN: not scored, a gap).
            split: the step of the alarm (the trace after it is drawn in the ``after``
                style: the expert's states, or the policy's past the alarm), or ``None``.
            threshold: the alarm threshold (``None`` or ``inf``: no line).
            x_max: the last step on the x axis.
            label: the gate, written in the panel's corner.
            after: ``"expert"`` or ``"policy alone"``: who acts after ``split``.
        """
        from matplotlib.ticker import FuncFormatter, LogLocator

        ax = self.ax
        ax.cla()
        u = np.asarray(scores, dtype=np.float64)
        steps = np.arange(u.size)
        good = u[np.isfinite(u) & (u > 0)]
        thr = threshold if threshold is not None and math.isfinite(threshold) else None
        ref = np.concatenate([good, [thr] if thr is not None and thr > 0 else []])
        lo, hi = (ref.min() / 1.6, ref.max() * 1.6) if ref.size else (1e-3, 1.0)
        ax.set_yscale("log")
        ax.set_ylim(lo, hi)
        ax.set_xlim(0, max(x_max, 1))
        # Ticks at 1, 2 and 5 per decade, written plainly: a panel spans one or two decades,
        # where the default decade ticks alone leave one label or none.
        ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.3g}"))
        ax.tick_params(labelsize=self.pt, length=2, pad=1)
        ax.minorticks_off()
        ax.grid(True, axis="y", color="0.9", linewidth=0.5)
        ax.text(
            0.0,
            1.01,
            f"uncertainty: {label}",
            transform=ax.transAxes,
            fontsize=self.pt,
            va="bottom",
            ha="left",
            color="0.25",
        )
        if thr is not None:
            ax.axhline(thr, color=_hex(_ALARM_RGB), linestyle="--", linewidth=1.0)
            ax.text(
                0.995,
                thr,
                "threshold",
                transform=ax.get_yaxis_transform(),
                fontsize=self.pt,
                va="bottom",
                ha="right",
                color=_hex(_ALARM_RGB),
            )
        self.bg = self._draw()
        clip = np.clip(u, lo, None)  # a zero score sits on the floor of the log axis
        end = u.size if split is None else split + 1
        ax.plot(steps[:end], clip[:end], color=_hex(_POLICY_RGB), linewidth=1.4)
        if split is not None:
            shade = _EXPERT_RGB if after == "expert" else _AFTER_RGB
            ax.axvspan(split, max(x_max, 1), color=_hex(shade), alpha=0.12, linewidth=0)
            ax.axvline(split, color=_hex(_ALARM_RGB), linewidth=1.0)
            style = "-" if after == "expert" else "--"
            color = _AFTER_RGB if after == "expert" else _POLICY_RGB
            ax.plot(steps[split:], clip[split:], color=_hex(color), linewidth=1.2, linestyle=style)
            ax.text(
                split + 0.4,
                0.06,
                after,
                transform=ax.get_xaxis_transform(),
                fontsize=self.pt,
                va="bottom",
                ha="left",
                color=_hex(shade),
            )
        self.full = self._draw()
        # Pixel positions of the steps (matplotlib's display y grows upwards).
        xy = ax.transData.transform(np.column_stack([steps, np.full(u.size, lo)]))
        self.cols = np.clip(np.round(xy[:, 0]).astype(int), 0, self.width - 1)
        bbox = ax.get_window_extent()
        self.rows = (int(self.height - bbox.y1), int(self.height - bbox.y0))
        self.marker: tuple[int, int] | None = None
        if split is not None:
            ua = u[split] if math.isfinite(u[split]) else hi  # a failed score: mark at the top
            y = ax.transData.transform((split, max(ua, lo)))[1]
            self.marker = (round(float(self.height - y)), int(self.cols[split]))
        self.split = split

    def frame(self, t: int) -> np.ndarray:
        """The panel at step ``t``: the trace of steps ``0 .. t``."""
        img = self.bg.copy()
        c = int(self.cols[min(t, self.cols.size - 1)])
        img[:, : c + 2] = self.full[:, : c + 2]  # +2: the antialiased end of the last segment
        r0, r1 = self.rows
        img[r0:r1, c] = (img[r0:r1, c].astype(np.uint16) * 2 + 150) // 3  # a light cursor
        if self.marker is not None and self.split is not None and t >= self.split:
            _disk(img, self.marker, self.radius, _ALARM_RGB)
        return img


def _disk(img: np.ndarray, centre: tuple[int, int], r: int, rgb: tuple[int, int, int]) -> None:
    """Paint a filled disk (the alarm marker) into ``img``, clipped to its bounds."""
    cy, cx = centre
    h, w = img.shape[:2]
    y0, y1, x0, x1 = max(cy - r, 0), min(cy + r + 1, h), max(cx - r, 0), min(cx + r + 1, w)
    if y0 >= y1 or x0 >= x1:
        return
    yy, xx = np.ogrid[y0:y1, x0:x1]
    mask = (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r
    img[y0:y1, x0:x1][mask] = rgb


def _caption(actor: str, t: int, alarm: int | None) -> tuple[list[str], tuple[int, int, int]]:
    """The top caption of the frame of step ``t``."""
    if actor == "alarm":
        return [f"ALARM at step {t}: expert takes over"], _ALARM_RGB
    if actor == "expert" or (actor == "end" and alarm is not None):
        return [f"expert  (step {t}; ALARM at step {alarm})"], _EXPERT_RGB
    return [f"policy  (step {t})"], _POLICY_RGB


def _compose(
    camera: np.ndarray,
    panel: np.ndarray,
    top: tuple[list[str], tuple[int, int, int]],
    right: str = "",
    bottom: tuple[list[str], tuple[int, int, int]] | None = None,
) -> np.ndarray:
    """Camera frame with its caption bands, above the trace panel."""
    img = np.array(camera, dtype=np.uint8, copy=True)
    _band(img, top[0], top[1], "top", right=right)
    if bottom is not None:
        _band(img, [x for x in bottom[0] if x], bottom[1], "bottom", alpha=0.88)
    return np.concatenate([img, panel], axis=0)


def _panel_height(height: int) -> int:
    return 2 * max(20, round(height * PANEL_FRACTION / 2))


# --- writing -----------------------------------------------------------------------------------


def video_format(path: str | os.PathLike) -> str:
    """``mp4`` or ``gif`` from a file name; raises ``ValueError`` naming an unknown one."""
    ext = Path(path).suffix.lower()
    try:
        return VIDEO_FORMATS[ext]
    except KeyError:
        raise ValueError(
            f"{path}: unknown video format {ext or '(no extension)'!r}; use .mp4 or .gif"
        ) from None


@contextmanager
def _atomic_target(path: Path) -> Iterator[Path]:
    """A temporary file beside ``path``, renamed onto it if the block succeeds, else removed."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    except OSError as e:
        raise ValueError(f"{path}: cannot write there ({e.strerror or e})") from None
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, umask_mode())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


class _VideoSink:
    """Frames into an MP4 (libx264, yuv420p) or a GIF, both through imageio.

    A frame shown for ``repeat`` frame times is repeated in an MP4, whose frame rate is
    fixed, and is one GIF frame of ``repeat`` times the duration (Pillow would merge
    identical GIF frames anyway). The MP4 streams to ffmpeg; Pillow writes a GIF when it
    is closed, so a GIF's frames stay in memory until then.
    """

    def __init__(self, tmp: Path, fmt: str, fps: float) -> None:
        self.fmt, self.fps = fmt, fps
        self.size: tuple[int, int] | None = None
        self.durations: list[float] = []
        self.pending: np.ndarray | None = None
        if fmt == "mp4":
            import imageio.v2 as iio2

            self.writer: Any = iio2.get_writer(
                tmp,
                format="FFMPEG",
                mode="I",
                fps=fps,
                codec="libx264",
                pixelformat="yuv420p",
                quality=8,
                macro_block_size=2,  # frame sizes are even: never resized
                ffmpeg_log_level="error",
            )
        else:
            import imageio.v3 as iio

            self.writer = iio.imopen(tmp, "w", plugin="pillow", extension=".gif")

    def add(self, frame: np.ndarray, repeat: int = 1) -> None:
        h, w = frame.shape[:2]
        if self.size is None:
            if h % 2 or w % 2:
                raise ValueError(f"video frames must have even sizes, got {w}x{h}")
            self.size = (w, h)
        elif self.size != (w, h):
            raise ValueError(f"frame of {w}x{h} in a video of {self.size[0]}x{self.size[1]}")
        if self.fmt == "mp4":
            for _ in range(repeat):
                self.writer.append_data(frame)
            return
        # One frame is held back, so that the last write can carry the GIF-wide options
        # (every frame's duration) that Pillow applies when the file is closed.
        if self.pending is not None:
            self.writer.write(self.pending, is_batch=False)
        self.pending = frame
        self.durations.append(1000.0 * repeat / self.fps)

    def close(self) -> None:
        if self.fmt == "gif" and self.pending is not None:
            self.writer.write(self.pending, is_batch=False, duration=self.durations, loop=0)
            self.pending = None
        self.writer.close()

    def abort(self) -> None:
        # The temporary file goes anyway; keep the error that got us here.
        with contextlib.suppress(Exception):
            self.writer.close()


def _check_size(width: int, height: int) -> None:
    for name, v in (("width", width), ("height", height)):
        if not isinstance(v, int) or isinstance(v, bool) or v < 64 or v % 2:
            raise ValueError(f"{name} must be an even integer >= 64, got {v!r}")


# --- the public functions ----------------------------------------------------------------------


def render_rollouts(
    bundle: ModelBundle,
    out: str | os.PathLike,
    *,
    episodes: int = 1,
    seed: int = 0,
    estimator: str | None = None,
    estimator_params: dict[str, Any] | None = None,
    rule: str | None = "multiple",
    rule_params: dict[str, Any] | None = None,
    width: int = 480,
    height: int = 360,
    fps: float = FPS,
    alarm_hold_s: float = ALARM_HOLD_S,
    end_hold_s: float = END_HOLD_S,
    progress: bool = False,
) -> dict[str, Any]:
    """Render monitored rollouts of ``bundle`` on test instances into one video.

    The episodes are the first ``episodes`` instances of the test set at ``seed`` (the
    instances of ``aril evaluate --seed``), one after the other. Each state is one frame:
    the initial state, then the state after each action; the alarm frame and the last frame
    are held for ``alarm_hold_s`` and ``end_hold_s`` seconds.

    Args:
        bundle: the trained model; its policy acts.
        out: ``.mp4`` or ``.gif`` file, written atomically (a temporary file in the same
            folder, renamed into place; nothing is left if anything fails).
        episodes: number of episodes.
        seed: test-set seed (0: the fixed held-out set).
        estimator, estimator_params, rule, rule_params: the gate, see :func:`resolve_gate`
            (default ``dae_rollout`` T=5 at the paper's multiple).
        width, height: camera frame size (even); the trace panel adds a third of the
            height below it.
        fps: frames per second of the video.
        alarm_hold_s, end_hold_s: how long the alarm and the outcome stay on screen.
        progress: a progress bar on stderr.

    A GIF keeps its frames in memory until it is written (0.7 MB a frame at the default
    size, about 45 MB an episode); an MP4 streams them to ffmpeg.

    Returns:
        A JSON-ready summary: ``out``, ``format``, ``size`` ([w, h] of a video frame),
        ``gate``, per-episode records (``episodes``: instance seed, ``policy_steps``,
        ``alarm_step``, ``alarm_reason``, ``expert_steps``, ``solved``, ``solved_by``,
        ``policy_alone_solved``, ``peak_uncertainty`` (of the monitored states),
        ``frames``, ``hold_frames``), their totals ``frames``
        (one per state shown) and ``hold_frames`` (extra frame times of the holds),
        ``seconds`` (per part of the work), ``frames_per_s`` (over the whole call, set-up
        included) and ``ms_per_frame`` (render, compose, encode). An MP4 holds ``frames +
        hold_frames`` frames; a GIF holds ``frames`` frames, the held ones longer.

    Raises:
        ValueError: an unknown video extension, an unwritable path, bad sizes or counts,
            or a gate that does not fit the bundle.
    """
    from tqdm.auto import tqdm

    from aril.experts import make_expert

    path = Path(out)
    fmt = video_format(path)
    if not isinstance(episodes, int) or isinstance(episodes, bool) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    if not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if not (isinstance(fps, int | float) and 0 < fps <= 60):
        raise ValueError(f"fps must be in (0, 60], got {fps!r}")
    _check_size(width, height)
    t_start = time.perf_counter()
    clock = _Clock()
    gate = resolve_gate(bundle.task, estimator, estimator_params, rule, rule_params)
    holds_of = {"alarm": max(0, round(alarm_hold_s * fps)), "end": max(0, round(end_hold_s * fps))}
    seeds = instance_seeds(seed, episodes, TEST_STREAM)
    expert = make_expert(bundle.task)
    records: list[dict[str, Any]] = []
    panel_h = _panel_height(height)
    with _atomic_target(path) as tmp:  # first: an unwritable path fails before any work
        with clock("gate"):
            monitor = _monitor_for(bundle, *gate, seed=seed)
        env = _make_render_env(bundle.task, width, height)
        sink = None
        try:
            sink = _VideoSink(tmp, fmt, fps)
            panel = _TracePanel(width, panel_h)
            label = _gate_label(monitor)
            with tqdm(total=episodes, desc="render", unit="episode", disable=not progress) as bar:
                for i, inst_seed in enumerate(seeds):
                    ep = _run_episode(env, monitor, expert, inst_seed, clock)
                    with clock("compose"):
                        thr = monitor.threshold
                        panel.prepare(
                            ep.scores,
                            ep.alarm,
                            None if thr is None else thr.value,
                            max(env.task.max_steps, ep.steps),
                            label,
                        )
                    holds = _write_episode(
                        sink, panel, ep, f"episode {i + 1}/{episodes}", holds_of, clock
                    )
                    records.append(_episode_record(ep, holds))
                    bar.update(1)
            with clock("encode"):
                sink.close()
        except BaseException:
            if sink is not None:
                sink.abort()
            raise
        finally:
            env.close()
    thr = monitor.threshold
    total = time.perf_counter() - t_start
    frames = sum(r["frames"] for r in records)
    holds = sum(r["hold_frames"] for r in records)
    seconds = {k: round(v, 3) for k, v in clock.seconds.items()}
    seconds["total"] = round(total, 3)
    return {
        "out": str(path),
        "format": fmt,
        "task": bundle.task,
        "seed": seed,
        "fps": fps,
        "size": [width, height + panel_h],
        "gate": {
            "estimator": monitor.estimator.key if monitor.estimator is not None else None,
            "threshold": None if thr is None else thr.to_dict(),
        },
        "episodes": records,
        "frames": frames,
        "hold_frames": holds,
        "duration_s": round((frames + holds) / fps, 3),
        "seconds": seconds,
        "frames_per_s": round(frames / total, 2) if total > 0 else None,
        "ms_per_frame": {
            part: round(1000 * clock.seconds.get(part, 0.0) / max(frames, 1), 2)
            for part in ("render", "compose", "encode")
        },
    }


def _write_episode(
    sink: _VideoSink,
    panel: _TracePanel,
    ep: _Episode,
    right: str,
    holds_of: dict[str, int],
    clock: _Clock,
) -> int:
    """Compose and write the frames of one episode; returns the hold frames it added."""
    outcome = ep.outcome()
    holds = 0
    for t, (cam, actor) in enumerate(zip(ep.frames, ep.actors, strict=True)):
        with clock("compose"):
            img = _compose(
                cam,
                panel.frame(t),
                _caption(actor, t, ep.alarm),
                right=right,
                bottom=outcome if actor == "end" else None,
            )
        hold = holds_of.get(actor, 0)
        holds += hold
        with clock("encode"):
            sink.add(img, 1 + hold)
    ep.frames = []  # the camera frames of a written episode are not needed again
    return holds


def _episode_record(ep: _Episode, holds: int) -> dict[str, Any]:
    solved_by = None if not ep.solved else ("policy" if ep.alarm is None else "expert")
    return {
        "instance_seed": ep.instance_seed,
        "policy_steps": ep.policy_steps,
        "alarm_step": ep.alarm,
        "alarm_reason": ep.reason,
        "expert_steps": ep.steps - ep.policy_steps,
        "solved": ep.solved,
        "solved_by": solved_by,
        "policy_alone_solved": ep.policy_alone_solved,
        "peak_uncertainty": _peak(ep.scores[: ep.policy_steps + 1]),
        "frames": len(ep.actors),
        "hold_frames": holds,
    }


def _peak(scores: Sequence[float]) -> float | None:
    u = np.asarray(scores, dtype=np.float64)
    u = u[np.isfinite(u)]
    return float(u.max()) if u.size else None


# --- the failure strip -------------------------------------------------------------------------


@dataclass
class CaughtFailure:
    """A test episode the policy failed alone and the monitor alarmed in."""

    instance_seed: int
    """Its instance seed."""
    index: int
    """Its position in the test set at the search's seed."""
    alarm: int
    """Step of the first alarm."""
    reason: str
    """The monitor's reason for it."""
    scores: list[float]
    """The monitor's score at each step ``0 .. steps - 1``, and NaN for the final state."""
    snapshots: list[Any]
    """A snapshot of every state ``0 .. steps`` (to render any of them afterwards)."""

    @property
    def steps(self) -> int:
        """Steps the policy ran (the episode's length: it ran out of time)."""
        return len(self.snapshots) - 1


def find_caught_failure(
    env: TaskEnv,
    monitor: Monitor,
    seed: int = 0,
    search: int = 100,
    min_alarm_step: int = 1,
) -> tuple[CaughtFailure | None, int]:
    """The first caught failure among the first ``search`` test instances at ``seed``.

    A caught failure: the policy, run alone to the end of the episode (alarms do not stop
    it), does not solve the task, and the monitor alarmed at a step ``>= min_alarm_step``
    (default 1: an alarm on the first state shows no failure developing).

    Returns:
        ``(the failure or None, episodes tried)``.
    """
    bundle = monitor.bundle
    for i, inst_seed in enumerate(instance_seeds(seed, search, TEST_STREAM)):
        env.reset(options={"instance": sample_instance(bundle.task, inst_seed)})
        monitor.reset()
        s = env.flat_state()
        snaps = [env.snapshot()]
        solved = env.solved(s)
        while not solved:
            a, _, _ = monitor.step(s)
            s, solved, out_of_time = env.advance(a)
            snaps.append(env.snapshot())
            if out_of_time:
                break
        tr = monitor.trace
        first = tr.first_alarm
        if not solved and first is not None and first >= min_alarm_step:
            reason = next((r for st, r in tr.reasons if st == first), "alarm")
            return CaughtFailure(
                inst_seed, i, first, reason, [*tr.uncertainty, math.nan], snaps
            ), i + 1
    return None, search


def _spread_steps(last: int, must: Sequence[int], n: int) -> list[int]:
    """``n`` steps of ``0 .. last`` including ``must``, the rest spread out (farthest first)."""
    picks = set(must)
    while len(picks) < min(n, last + 1):
        free = [s for s in range(last + 1) if s not in picks]
        picks.add(max(free, key=lambda s: (min(abs(s - p) for p in picks), -s)))
    return sorted(picks)


def failure_strip(
    bundle: ModelBundle,
    *,
    seed: int = 0,
    search: int = 100,
    n_frames: int = 6,
    columns: int | None = 3,
    estimator: str | None = None,
    estimator_params: dict[str, Any] | None = None,
    rule: str | None = "multiple",
    rule_params: dict[str, Any] | None = None,
    width: int = 400,
    height: int = 300,
    min_alarm_step: int = 1,
) -> tuple[np.ndarray, dict[str, Any]]:
    """A picture of a failure the monitor caught: ``n_frames`` frames of it in a grid.

    The episode is the first caught failure (:func:`find_caught_failure`) among the first
    ``search`` test instances at ``seed``, under the gate (:func:`resolve_gate`). The
    frames are its first state, the alarm, its last state and others spread between them;
    each tile shows the trace up to its step, with the threshold and the alarm marker, and
    the part after the alarm shaded: what the policy did where the expert would have taken
    over. A header above the grid names the instance, the gate and what happened.

    Args:
        bundle: the trained model.
        seed, search: test-set seed and how many of its instances to try.
        n_frames: frames in the picture (>= 3).
        columns: tiles per row (``None``: one row).
        estimator, estimator_params, rule, rule_params: the gate.
        width, height: camera size of one tile (even).
        min_alarm_step: the earliest alarm step that counts.

    Returns:
        ``(image (H, W, 3) uint8, info)``; ``info`` has the instance, the alarm step and
        reason, the episode's steps, the steps shown and the episodes tried.

    Raises:
        RuntimeError: no caught failure among the instances tried.
    """
    if not isinstance(n_frames, int) or n_frames < 3:
        raise ValueError(f"n_frames must be an integer >= 3, got {n_frames!r}")
    if columns is not None and (not isinstance(columns, int) or columns < 1):
        raise ValueError(f"columns must be a positive integer or None, got {columns!r}")
    if not isinstance(search, int) or search < 1:
        raise ValueError(f"search must be a positive integer, got {search!r}")
    _check_size(width, height)
    gate = resolve_gate(bundle.task, estimator, estimator_params, rule, rule_params)
    monitor = _monitor_for(bundle, *gate, seed=seed)
    env = _make_render_env(bundle.task, width, height)
    try:
        found, tried = find_caught_failure(env, monitor, seed, search, min_alarm_step)
        if found is None:
            raise RuntimeError(
                f"no caught failure (policy failed alone, alarm at step >= {min_alarm_step}) "
                f"in the first {search} test instances at seed {seed}"
            )
        shown = _spread_steps(found.steps, (0, found.alarm, found.steps), n_frames)
        cams = {}
        for t in shown:
            env.restore(found.snapshots[t])
            cams[t] = env.render()
    finally:
        env.close()
    thr = monitor.threshold
    panel = _TracePanel(width, _panel_height(height))
    panel.prepare(
        found.scores,
        found.alarm,
        None if thr is None else thr.value,
        max(env.task.max_steps, found.steps),
        _gate_label(monitor),
        after="policy alone",
    )
    tiles = []
    for t in shown:
        if t < found.alarm:
            top = ([f"policy  (step {t})"], _POLICY_RGB)
        elif t == found.alarm:
            top = ([f"ALARM at step {t}: the expert would take over"], _ALARM_RGB)
        else:
            top = ([f"policy alone, past the alarm  (step {t})"], _AFTER_RGB)
        bottom = None
        if t == found.steps:
            bottom = ([f"FAILED: out of time at step {t}"], _FAILED_RGB)
        tiles.append(_compose(cams[t], panel.frame(t), top, bottom=bottom))
    grid = _grid(tiles, columns or len(tiles))
    header = [
        f"{bundle.task}: a failure the monitor caught (test instance {found.index} of the "
        f"test set at seed {seed})",
        f"ALARM at step {found.alarm} ({found.reason}); run on without the expert, the "
        f"policy did not solve the task in {found.steps} steps",
    ]
    size = round(_font_size(width) * 1.2)
    head = np.full((_band_height(size, len(header)), grid.shape[1], 3), 255, dtype=np.uint8)
    _band(head, header, (40, 40, 40), "top", alpha=1.0, size=size)
    image = np.concatenate([head, grid], axis=0)
    info = {
        "task": bundle.task,
        "seed": seed,
        "instance_seed": found.instance_seed,
        "test_index": found.index,
        "episodes_tried": tried,
        "alarm_step": found.alarm,
        "alarm_reason": found.reason,
        "steps": found.steps,
        "steps_shown": shown,
        "gate": {
            "estimator": monitor.estimator.key if monitor.estimator is not None else None,
            "threshold": None if thr is None else thr.to_dict(),
        },
        "size": [int(image.shape[1]), int(image.shape[0])],
    }
    return image, info


def _font_size(width: int) -> int:
    """Caption font size (pixels) for a frame ``width`` pixels wide."""
    return max(9, round(width / 36))


def _band_height(size: int, lines: int) -> int:
    return round(size * 1.35) * lines + round(size * 0.5)


def _grid(tiles: Sequence[np.ndarray], columns: int, gap: int = 4) -> np.ndarray:
    """Tiles (all one size) in rows of ``columns``, on white, ``gap`` pixels apart."""
    h, w = tiles[0].shape[:2]
    cols = min(columns, len(tiles))
    rows = math.ceil(len(tiles) / cols)
    out = np.full((rows * h + (rows - 1) * gap, cols * w + (cols - 1) * gap, 3), 255, np.uint8)
    for i, tile in enumerate(tiles):
        r, c = divmod(i, cols)
        out[r * (h + gap) : r * (h + gap) + h, c * (w + gap) : c * (w + gap) + w] = tile
    return out


def write_failure_strip(bundle: ModelBundle, out: str | os.PathLike, **kwargs: Any) -> dict:
    """:func:`failure_strip` into a PNG file, written atomically; returns its ``info``.

    Raises:
        ValueError: ``out`` is not a ``.png`` or cannot be written.
    """
    import imageio.v3 as iio

    path = Path(out)
    if path.suffix.lower() != ".png":
        raise ValueError(f"{path}: a failure strip is a .png file, not {path.suffix or '(none)'!r}")
    image, info = failure_strip(bundle, **kwargs)
    with _atomic_target(path) as tmp:
        iio.imwrite(tmp, image, extension=".png")
    info["out"] = str(path)
    return info


__all__ = [
    "CAMERA",
    "VIDEO_FORMATS",
    "CaughtFailure",
    "default_multiple",
    "failure_strip",
    "find_caught_failure",
    "render_rollouts",
    "resolve_gate",
    "video_format",
    "write_failure_strip",
]
