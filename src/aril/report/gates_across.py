"""The gates across tasks: on how many tasks each gate beats PL and the control, the success
it gains per 1,000 labelled expert steps, its mean rank, and one figure of every task.

Built from the per-task groups of :mod:`aril.report.gates` (records by task and method, PL and
Table 1's gates included), so the pairing is the same as in the per-task tables: on seed,
each seed's records tested on the same instances.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence

from aril.experiments.metrics import holm
from aril.report.figures import new_figure, png, series_color
from aril.report.fmt import fmt_num, md_table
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


def _beaten(methods: dict[str, list[Record]], names: Sequence[str], base: str) -> set[str]:
    """The gates of ``names`` that beat ``base`` on one task: paired on seed at the same N,
    more wins than losses, and the sign test's p below :data:`SIGNIFICANT` after Holm's
    correction over every gate of the task compared with ``base`` (the family of the task
    table's column)."""
    if not methods.get(base):
        return set()
    found = {}
    for m in names:
        if m == base or not methods.get(m):
            continue
        pairs = pair_same_n(methods[m], methods[base])
        if pairs:
            found[m] = compare(pairs)
    adjusted = holm([c.p_value for c in found.values()])
    return {
        m
        for (m, c), q in zip(found.items(), adjusted, strict=True)
        if c.wins > c.losses and q < SIGNIFICANT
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
    """The cross-task table, the rank table and the figure (two tasks or more)."""
    tasks = [t for t in ordered_tasks(by_task) if by_task[t].get("pl")]
    if len(tasks) < 2:
        return []
    names = [m for m in ordered({m for t in tasks for m in by_task[t]}, gates) if m != "pl"]
    rows, points = [], []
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
    beats_pl = {t: _beaten(by_task[t], names, "pl") for t in tasks}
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
            g = _gain(by_task[t][m], by_task[t]["pl"])
            steps = mean_of(metric(r, "labelled_steps") for r in by_task[t][m])
            pl_steps = mean_of(metric(r, "labelled_steps") for r in by_task[t]["pl"])
            if g is None or not steps:
                continue
            gains.append(g)
            per_k.append(g / (steps / 1000.0))
            points.append((t, m, steps / pl_steps if pl_steps else math.nan, g))
        name = f"{m} (default)" if m == default else m
        rows.append(
            [
                name,
                labels.get(m, m),
                f"{len(pl_wins)} of {len(have)}",
                f"{len(ctl_wins)} of {len(ctl)}" if ctl else "-",
                fmt_num(mean_of(gains), 3) if gains else "-",
                fmt_num(mean_of(per_k), 3) if per_k else "-",
                fmt_num(mean_of(ranks[m]), 2) if ranks[m] else "-",
                ", ".join(pl_wins) or "none",
            ]
        )
    lines = [
        "### Across tasks",
        "",
        f"A gate beats a baseline on a task when it wins more seeds and the sign test's p, "
        "Holm-corrected over the task's gates compared with that baseline (the task table's "
        f"Holm p), is below {SIGNIFICANT}. Gain: mean paired test success over PL, averaged "
        "over tasks; "
        "per 1,000 labelled steps: that gain over the gate's labelled expert steps in "
        "thousands (the return on the expert's effort, at the same budget of "
        f"demonstrations). Rank: mean rank of the gate's mean success among PL and the gates "
        f"on each task (1 = best). Control: `{control}`.",
        "",
        *md_table(
            [
                "gate",
                "what",
                "beats PL",
                f"beats {control}",
                "mean gain over PL",
                "gain per 1,000 labelled steps",
                "mean rank",
                "tasks where it beats PL",
            ],
            rows,
        ),
        "",
    ]
    figures["gates_across_tasks.png"] = _figure(points, names)
    lines += [
        "![every task: success gain over PL against labelled steps](figures/"
        "gates_across_tasks.png)",
        "",
    ]
    return lines


def _figure(points: list[tuple[str, str, float, float]], names: list[str]) -> bytes:
    fig, axes = new_figure(ncols=1, width=7.0, height=4.6)
    ax = axes[0]
    tasks = sorted({t for t, *_ in points})
    markers = "os^Dv<>pPX*h"
    for i, m in enumerate(names):
        pts = [(x, y, t) for t, mm, x, y in points if mm == m and x == x]
        if not pts:
            continue
        ax.scatter(
            [x for x, _, _ in pts], [y for _, y, _ in pts], color=series_color(i),
            marker=markers[i % len(markers)], s=28, label=m, alpha=0.8,
        )  # fmt: skip
    ax.axhline(0.0, color="0.5", lw=0.8)
    ax.set_xlabel("labelled expert steps, relative to PL's")
    ax.set_ylabel("test success gain over PL")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best", ncol=2)
    ax.set_title(f"every gate on every task ({len(tasks)} tasks)", fontsize=10)
    return png(fig)


__all__ = ["SIGNIFICANT", "section"]
