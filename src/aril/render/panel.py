"""The uncertainty trace panel drawn under each frame, and the gate label it carries.

The panel is drawn with matplotlib (Agg) twice per episode, without and with the whole
trace, on one reused figure; each frame then reveals the full version up to the current
step's pixel column (a numpy slice copy), and the alarm marker and a cursor are painted
with numpy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter, LogLocator

from aril.gate.monitor import Monitor
from aril.render.frames import AFTER_RGB, ALARM_RGB, EXPERT_RGB, POLICY_RGB, hex_colour


def gate_label(monitor: Monitor) -> str:
    """A short description of the monitor's gate, for the trace panel, e.g.
    ``dae_rollout T=5, threshold 6× train mean``."""
    est = monitor.estimator
    if est is None:
        return "no estimator"
    text = est.name + (f" T={est.params['horizon']}" if "horizon" in est.params else "")
    thr = monitor.threshold
    if thr is None:
        return f"{text}, no threshold"
    if thr.rule == "multiple":
        return f"{text}, threshold {thr.params['k']:g}× train mean"
    if "alpha" in thr.params:
        return f"{text}, threshold: {thr.rule} α={thr.params['alpha']:g}"
    return f"{text}, threshold: {thr.rule}"


class TracePanel:
    """The uncertainty trace under a frame, on one matplotlib figure reused per episode.

    :meth:`prepare` draws the panel twice: the background (axes, threshold line, gate
    label) and the same with the episode's whole trace. :meth:`frame` then shows the trace
    up to a step by copying the full drawing's columns up to that step's pixel column, and
    paints the alarm marker and a cursor with numpy: no matplotlib work per frame.
    """

    def __init__(self, width: int, height: int) -> None:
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
            ax.axhline(thr, color=hex_colour(ALARM_RGB), linestyle="--", linewidth=1.0)
            ax.text(
                0.995,
                thr,
                "threshold",
                transform=ax.get_yaxis_transform(),
                fontsize=self.pt,
                va="bottom",
                ha="right",
                color=hex_colour(ALARM_RGB),
            )
        self.bg = self._draw()
        clip = np.clip(u, lo, None)  # a zero score sits on the floor of the log axis
        end = u.size if split is None else split + 1
        ax.plot(steps[:end], clip[:end], color=hex_colour(POLICY_RGB), linewidth=1.4)
        if split is not None:
            shade = EXPERT_RGB if after == "expert" else AFTER_RGB
            ax.axvspan(split, max(x_max, 1), color=hex_colour(shade), alpha=0.12, linewidth=0)
            ax.axvline(split, color=hex_colour(ALARM_RGB), linewidth=1.0)
            style = "-" if after == "expert" else "--"
            color = AFTER_RGB if after == "expert" else POLICY_RGB
            ax.plot(
                steps[split:], clip[split:], color=hex_colour(color), linewidth=1.2, linestyle=style
            )
            ax.text(
                split + 0.4,
                0.06,
                after,
                transform=ax.get_xaxis_transform(),
                fontsize=self.pt,
                va="bottom",
                ha="left",
                color=hex_colour(shade),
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
            _disk(img, self.marker, self.radius, ALARM_RGB)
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
