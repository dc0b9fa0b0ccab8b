"""Figure 2 (left): test success against gamma, the ratio of active demonstrations.

Records: experiment ``gamma_sweep``, one method per (gamma, estimator setting), e.g.
``gamma0.25`` and ``gamma0.25_rollout5``; metrics ``gamma``, ``test_success``. The sweeps are
told apart by the estimator settings the jobs ran with (``horizon``, ``k``), not by name.
"""

from __future__ import annotations

import itertools
from collections import defaultdict

from aril.experiments.metrics import MeanCI, compare_paired, mean_ci
from aril.report.figures import new_figure, png
from aril.report.fmt import fmt_ci, fmt_g, fmt_seeds, md_table, verdict
from aril.report.paper import PAPER_GAMMA_SEEDS
from aril.report.records import (
    Context,
    Record,
    finished_at,
    is_num,
    ordered_tasks,
    seed_of,
    settings,
)

_Sweep = dict[float, dict[int, float]]
"""``{gamma: {seed: test success}}`` of one estimator setting."""


def _sweep_label(rec: Record) -> str:
    """Which sweep a record belongs to: its estimator's rollout horizon and multiple."""
    params = settings(rec)
    h = rec["metrics"].get("horizon", params.get("horizon", 0))
    k = params.get("k")
    name = "no rollouts" if not h else f"{h}-step rollouts"
    return f"{name} (k={fmt_g(k)})" if is_num(k) else name


def section(ctx: Context) -> list[str]:
    """The gamma-sweep section: one table per (task, estimator setting), a figure per task."""
    recs = ctx.usable(
        ctx.of("gamma_sweep"), {"test_success": is_num, "gamma": is_num}, "the gamma sweep"
    )
    lines = [
        "## Figure 2 (left): test success against the ratio of active demonstrations gamma",
        "",
        f"The paper claims success rises with gamma (averaged over {PAPER_GAMMA_SEEDS} "
        "seeds on 1 cube); it gives no numeric values, and does not say which estimator the "
        "sweep used, so there is nothing to put beside ours but the trend. One sweep per "
        "estimator setting found.",
        "",
    ]
    if not recs:
        return [*lines, "No `gamma_sweep` records.", ""]
    for task in ordered_tasks({r["job"]["task"] for r in recs}):
        series: dict[str, tuple[_Sweep, list[MeanCI]]] = {}
        task_recs = [r for r in recs if r["job"]["task"] == task]
        for label in sorted({_sweep_label(r) for r in task_recs}):
            rs = [r for r in task_recs if _sweep_label(r) == label]
            by_gamma: _Sweep = defaultdict(dict)
            for r in sorted(rs, key=finished_at):
                g, seed = float(r["metrics"]["gamma"]), seed_of(r)
                by_gamma[g][seed] = float(r["metrics"]["test_success"])
            cis = [mean_ci(list(by_gamma[g].values())) for g in sorted(by_gamma)]
            series[label] = (by_gamma, cis)
            lines += [f"### `{task}`, AL with {label}", ""]
            lines += _sweep_table(by_gamma, cis)
        name = f"gamma_sweep_{task}.png"
        ctx.figures[name] = _figure(task, series)
        lines += [f"![test success vs gamma, {task}](figures/{name})", ""]
    return lines


def _sweep_table(by_gamma: _Sweep, cis: list[MeanCI]) -> list[str]:
    """One sweep: success per gamma, and the lowest gamma against the highest on seed."""
    gammas = sorted(by_gamma)
    all_seeds = set().union(*(set(v) for v in by_gamma.values()))
    rows = []
    for g, ci in zip(gammas, cis, strict=True):
        missing = all_seeds - set(by_gamma[g])
        rows.append(
            [
                f"{g:g}",
                fmt_seeds(by_gamma[g]),
                fmt_ci(ci),
                f"{min(by_gamma[g].values()):.3f}",
                f"{max(by_gamma[g].values()):.3f}",
                fmt_seeds(missing) if missing else "-",
            ]
        )
    lines = [
        *md_table(
            ["gamma", "seeds", "test success, mean [95% CI]", "min", "max", "seeds missing"],
            rows,
        ),
        "",
    ]
    if len(gammas) >= 2:
        lo, hi = gammas[0], gammas[-1]
        common = sorted(set(by_gamma[lo]) & set(by_gamma[hi]))
        pc = compare_paired([by_gamma[hi][s] for s in common], [by_gamma[lo][s] for s in common])
        means = [c.mean for c in cis]
        monotone = all(b >= a for a, b in itertools.pairwise(means))
        lines += [
            f"Mean success goes from {means[0]:.3f} at gamma={lo:g} to {means[-1]:.3f} at "
            f"gamma={hi:g} and is {'non-decreasing' if monotone else 'not monotone'} in "
            f"gamma. Paired on seed, gamma={hi:g} against gamma={lo:g}: "
            f"{verdict(f'gamma={hi:g}', f'gamma={lo:g}', pc)}.",
            "",
        ]
    return lines


def _figure(task: str, series: dict[str, tuple[_Sweep, list[MeanCI]]]) -> bytes:
    """Mean success against gamma with 95% intervals per sweep, and a faint line per seed."""
    fig, (ax,) = new_figure()
    n_seeds = 0
    for i, (label, (by_gamma, cis)) in enumerate(series.items()):
        color = f"C{i}"
        gammas = sorted(by_gamma)
        seeds = sorted(set().union(*(set(v) for v in by_gamma.values())))
        n_seeds = max(n_seeds, len(seeds))
        for s in seeds:
            pts = [(g, by_gamma[g][s]) for g in gammas if s in by_gamma[g]]
            ax.plot(*zip(*pts, strict=True), color=color, lw=0.5, alpha=0.25, zorder=1)
        err = [
            [0.0 if c.low is None else c.mean - c.low for c in cis],
            [0.0 if c.high is None else c.high - c.mean for c in cis],
        ]
        # Shift the settings apart a little so that their error bars do not overlap.
        shift = 0.012 * (i - (len(series) - 1) / 2)
        ax.errorbar(
            [g + shift for g in gammas],
            [c.mean for c in cis],
            yerr=err,
            color=color,
            lw=2,
            marker="o",
            capsize=4,
            zorder=3,
            label=f"AL with {label}: mean, 95% CI",
        )
    ax.plot([], [], color="0.5", lw=0.5, alpha=0.5, label="one seed")
    ax.set_xlabel("gamma (fraction of active demonstrations)")
    ax.set_ylabel("test success")
    ax.set_title(f"{task}: test success vs gamma ({n_seeds} seeds)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return png(fig)
