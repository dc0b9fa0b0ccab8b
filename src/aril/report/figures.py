"""What the figures share: a headless figure, its PNG bytes, and the per-seed paired scatter.

Each experiment's own figures live in its section module, next to the data they plot; the
paired scatter is here because Table 1 and manual AL both draw it.
"""

from __future__ import annotations

import io

from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure


def new_figure(
    ncols: int = 1, width: float = 5.0, height: float = 3.8
) -> tuple[Figure, list[Axes]]:
    """A figure of ``ncols`` panels side by side, each ``width`` x ``height`` inches.

    The object-oriented API with an Agg canvas: no pyplot, no display, no global backend
    switch in a process that imported aril.
    """
    fig = Figure(figsize=(width * ncols, height), layout="constrained")
    FigureCanvasAgg(fig)
    axes = [fig.add_subplot(1, ncols, i + 1) for i in range(ncols)]
    return fig, axes


def series_color(i: int) -> tuple[float, float, float, float]:
    """The colour of the ``i``-th series of a figure with many (20 before one repeats)."""
    return colormaps["tab20"](i % 20)


def png(fig: Figure) -> bytes:
    """The figure as PNG bytes, at the report's resolution."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    return buf.getvalue()


def paired_scatter(
    title: str, xlabel: str, ylabel: str, series: dict[str, list[tuple[float, float]]]
) -> bytes:
    """One point per seed, (baseline, method), against the diagonal, one marker per series.

    Args:
        title: Figure title.
        xlabel: The baseline's axis.
        ylabel: The method's axis.
        series: ``{legend label: [(x, y) per seed]}``.

    Returns:
        PNG bytes.
    """
    fig, (ax,) = new_figure(width=4.6, height=4.2)
    ax.plot([0, 1], [0, 1], color="0.6", lw=1, ls="--", label="equal")
    for i, (label, pts) in enumerate(series.items()):
        if pts:
            xs, ys = zip(*pts, strict=True)
            ax.scatter(xs, ys, s=22, alpha=0.75, marker="os^D"[i % 4], label=label)
    # Zoom on the points (the same range on both axes, so the diagonal stays the diagonal):
    # seeds of one method usually sit within a few tenths of each other.
    vals = [v for pts in series.values() for p in pts for v in p]
    lo, hi = (min(vals), max(vals)) if vals else (0.0, 1.0)
    pad = max(0.02, 0.08 * (hi - lo))
    lo, hi = max(-0.02, lo - pad), min(1.02, hi + pad)
    ax.set_xlim(lo, hi)
    ax.set_ylim(lo, hi)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(alpha=0.3)
    return png(fig)
