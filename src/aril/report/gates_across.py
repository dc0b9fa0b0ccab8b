"""The gates across tasks: on how many tasks each gate beats PL and the control, the success
it gains per 1,000 labelled expert steps, its mean rank, and one figure of every task.

Built from the per-task groups of :mod:`aril.report.gates` (records by task and method, PL and
Table 1's gates included), so the pairing is the same as in the per-task tables: on seed,
each seed's records tested on the same instances.
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence

import numpy as np

from aril.experiments.inclusion import inclusion
from aril.experiments.metrics import PairedComparison, holm, sign_test
from aril.report.figures import new_figure, png
from aril.report.fmt import fmt_num, md_table
from aril.report.paper import task_title
from aril.report.records import (
    Record,
    mean_of,
    metric,
    ordered,
    ordered_tasks,
    pair,
    pair_same_n,
)
from aril.report.table1 import compare

SIGNIFICANT = 0.05
"""A gate *beats* a baseline on a task when it wins more seeds and the sign test's p, after
Holm's correction over the task's gates compared with that baseline, is below this."""


def _corrected(
    methods: dict[str, list[Record]], names: Sequence[str], base: str
) -> dict[str, tuple[PairedComparison, float]]:
    """Each gate of ``names`` on one task against ``base`` (paired on seed at the same N):
    its sign-test comparison and the p after Holm's correction over all of them (the family
    of the task table's column)."""
    if not methods.get(base):
        return {}
    found = {}
    for m in names:
        if m != base and methods.get(m):
            pairs = pair_same_n(methods[m], methods[base])
            if pairs:
                found[m] = compare(pairs)
    adjusted = holm([c.p_value for c in found.values()])
    return {m: (c, q) for (m, c), q in zip(found.items(), adjusted, strict=True)}


def _beaten(methods: dict[str, list[Record]], names: Sequence[str], base: str) -> set[str]:
    """The gates that beat ``base`` on one task: more wins than losses and a Holm-corrected
    p below :data:`SIGNIFICANT`."""
    return {
        m
        for m, (c, q) in _corrected(methods, names, base).items()
        if c.wins > c.losses and q < SIGNIFICANT
    }


def _beaten_by(methods: dict[str, list[Record]], names: Sequence[str], base: str) -> set[str]:
    """The gates that ``base`` beats on one task, the same way."""
    return {
        m
        for m, (c, q) in _corrected(methods, names, base).items()
        if c.losses > c.wins and q < SIGNIFICANT
    }


def _gain(a: list[Record], pl: list[Record]) -> float | None:
    """Mean paired gain in test success over PL."""
    pairs = pair(a, pl)
    if not pairs:
        return None
    return statistics.fmean(
        metric(x, "test_success") - metric(y, "test_success")  # type: ignore[operator]
        for _, x, y in pairs
    )


def section(
    by_task: dict[str, dict[str, list[Record]]],
    gates: Sequence[str],
    control: str,
    labels: dict[str, str],
    figures: dict[str, bytes],
    default: str | None = None,
) -> list[str]:
    """The cross-task table over the benchmark's tasks
    (:func:`aril.experiments.inclusion.inclusion`), the tasks left out and why, and the
    heatmap of every task (two tasks or more)."""
    every = [t for t in ordered_tasks(by_task) if by_task[t].get("pl")]
    if len(every) < 2:
        return []
    judged = {t: inclusion(t) for t in every}
    tasks = [t for t in every if judged[t][0]]
    out = [t for t in every if not judged[t][0]]
    names = [m for m in ordered({m for t in every for m in by_task[t]}, gates) if m != "pl"]
    rows = []
    ranks: dict[str, list[float]] = {m: [] for m in names}
    for t in tasks:
        methods = by_task[t]
        means = {
            m: mean_of(metric(r, "test_success") for r in methods[m])
            for m in ["pl", *names]
            if methods.get(m)
        }
        order = sorted(means, key=lambda m: -(means[m] or 0.0))
        for m in names:
            if m in means:
                # Ties share the mean of their ranks.
                tied = [i + 1 for i, x in enumerate(order) if means[x] == means[m]]
                ranks[m].append(statistics.fmean(tied))
    beats_pl = {t: _beaten(by_task[t], names, "pl") for t in every}
    # PL beating a gate, corrected the same way (PL against each gate of the task).
    loses_pl = {t: _beaten_by(by_task[t], names, "pl") for t in every}
    gains_at: dict[tuple[str, str], float] = {}
    for t in every:
        for m in names:
            if by_task[t].get(m):
                g = _gain(by_task[t][m], by_task[t]["pl"])
                if g is not None:
                    gains_at[(t, m)] = g
    beats_ctl = {t: _beaten(by_task[t], names, control) for t in tasks}
    for m in names:
        have = [t for t in tasks if by_task[t].get(m)]
        if not have:
            continue
        pl_wins = [t for t in have if m in beats_pl[t]]
        ctl = [t for t in have if by_task[t].get(control) and m != control]
        ctl_wins = [t for t in ctl if m in beats_ctl[t]]
        gains, per_k = [], []
        for t in have:
            g = gains_at.get((t, m))
            steps = mean_of(metric(r, "labelled_steps") for r in by_task[t][m])
            if g is None or not steps:
                continue
            gains.append(g)
            per_k.append(g / (steps / 1000.0))
        # The task-level sign test: tasks whose mean paired gain over PL is above 0
        # against those below (a task with no gain is a tie).
        up, down = sum(g > 0 for g in gains), sum(g < 0 for g in gains)
        name = f"{m} (default)" if m == default else m
        rows.append(
            [
                name,
                labels.get(m, m),
                f"{len(pl_wins)} of {len(have)}",
                f"{len(ctl_wins)} of {len(ctl)}" if ctl else "-",
                fmt_num(mean_of(gains), 3) if gains else "-",
                f"{up}-{down} (p = {sign_test(up, down):.3g})" if gains else "-",
                fmt_num(mean_of(per_k), 3) if per_k else "-",
                fmt_num(mean_of(ranks[m]), 2) if ranks[m] else "-",
                ", ".join(pl_wins) or "none",
            ]
        )
    lines = [
        "### Across tasks",
        "",
        "The benchmark's tasks only (`aril.experiments.inclusion`: PL's N chosen on "
        "validation and at least 20, and not a task the default gate was chosen on): "
        + (", ".join(f"`{t}`" for t in tasks) if tasks else "none has records here")
        + ". Left out: "
        + ("; ".join(f"`{t}` ({judged[t][1]})" for t in out) or "none")
        + ". The per-task tables above and the heatmap below show every task.",
        "",
        f"A gate beats a baseline on a task when it wins more seeds and the sign test's p, "
        "Holm-corrected over the task's gates compared with that baseline (the task table's "
        f"Holm p), is below {SIGNIFICANT}. Gain: mean paired test success over PL, averaged "
        "over tasks; "
        "per 1,000 labelled steps: that gain over the gate's labelled expert steps in "
        "thousands (the return on the expert's effort, at the same budget of "
        f"demonstrations). Rank: mean rank of the gate's mean success among PL and the gates "
        f"on each task (1 = best). Tasks up-down: the tasks on which the gate's mean paired "
        "gain over PL is above and below 0, with the task-level sign test's two-sided p. "
        f"Control: `{control}`.",
        "",
        *md_table(
            [
                "gate",
                "what",
                "beats PL",
                f"beats {control}",
                "mean gain over PL",
                "tasks up-down (sign p)",
                "gain per 1,000 labelled steps",
                "mean rank",
                "tasks where it beats PL",
            ],
            rows,
        ),
        "",
    ]
    figures["gates_across_tasks.png"] = heatmap(gains_at, beats_pl, loses_pl, every, names, out)
    lines += [
        "![every task: success gain over PL against labelled steps](figures/"
        "gates_across_tasks.png)",
        "",
    ]
    return lines


def heatmap(
    gains: dict[tuple[str, str], float],
    beats: dict[str, set[str]],
    loses: dict[str, set[str]],
    tasks: list[str],
    names: list[str],
    out: Sequence[str] = (),
) -> bytes:
    """A gate x task heatmap of the mean paired gain in test success over PL: a cell is
    marked ``+`` where the gate beats PL after Holm's correction, ``-`` where PL beats it,
    and left blank where the gate did not run; a task outside the benchmark (``out``) is
    labelled so."""
    fig, axes = new_figure(
        ncols=1, width=max(5.5, 1.0 + 0.9 * len(tasks)), height=1.2 + 0.38 * len(names)
    )
    ax = axes[0]
    grid = np.full((len(names), len(tasks)), np.nan)
    for (t, m), g in gains.items():
        grid[names.index(m), tasks.index(t)] = g
    lim = max(0.05, float(np.nanmax(np.abs(grid)))) if np.isfinite(grid).any() else 0.05
    im = ax.imshow(grid, cmap="RdBu", vmin=-lim, vmax=lim, aspect="auto")
    for r, m in enumerate(names):
        for c, t in enumerate(tasks):
            g = grid[r, c]
            if not np.isfinite(g):
                continue
            mark = "+" if m in beats[t] else "-" if m in loses[t] else ""
            ax.text(
                c, r, f"{g:+.2f}{mark}", ha="center", va="center", fontsize=7,
                color="white" if abs(g) > 0.6 * lim else "black",
                fontweight="bold" if mark else "normal",
            )  # fmt: skip
    labels = [task_title(t) + (" (out)" if t in out else "") for t in tasks]
    ax.set_xticks(range(len(tasks)), labels, rotation=30, ha="right")
    ax.set_yticks(range(len(names)), names)
    ax.tick_params(labelsize=7)
    fig.colorbar(im, ax=ax, fraction=0.03, pad=0.02, label="gain over PL")
    ax.set_title(
        "mean paired gain over PL; +: beats PL, -: PL beats it (sign test, Holm-corrected)",
        fontsize=9,
    )
    return png(fig)


__all__ = ["SIGNIFICANT", "heatmap", "section"]
