"""Table 1: autonomous active learning against passive learning, paired on seed.

Records: experiment ``table1``, methods ``pl``, ``al_dae``, ``al_rollout5``; metrics
``test_success``, ``n_demos``, ``active_demos``, ``expert_steps``, ``instances_tried``,
``no_alarm_instances``, ``cap_hits``, ``fallback_demos``, ``failed_expert_demos``,
``takeover_steps``.
"""

from __future__ import annotations

import statistics
from collections import defaultdict

from aril.experiments.metrics import PairedComparison, compare_paired, sign_test
from aril.report.figures import paired_scatter
from aril.report.fmt import fmt_ci, fmt_num, fmt_p, fmt_seeds, md_table, verdict
from aril.report.paper import PAPER_TABLE1, TABLE1_METHODS, task_title
from aril.report.records import (
    Context,
    Record,
    by_seed,
    is_num,
    main_variant,
    mean_ci_of,
    mean_of,
    metric,
    n_demos_of,
    ordered,
    ordered_tasks,
    pair,
    seed_of,
    variants,
)

_Cell = tuple[PairedComparison, list[tuple[int, Record, Record]]]
"""A Table 1 cell: the comparison and the (seed, AL, PL) pairs it counts."""


def alarm_takeovers(rec: Record) -> list[float] | None:
    """Takeover steps of the demonstrations an alarm triggered.

    Cap fallbacks (full demonstrations on the least-sure tried instances after a round hit
    its attempt cap) are recorded with takeover step 0; they are left out here.
    """
    steps = rec["metrics"].get("takeover_steps")
    if not isinstance(steps, list) or not steps:
        return None
    fallbacks = rec["metrics"].get("fallback_demos", 0)
    fallbacks = fallbacks if isinstance(fallbacks, int) else 0
    zeros = [s for s in steps if s == 0]
    rest = [float(s) for s in steps if s != 0]
    kept = [0.0] * max(0, len(zeros) - fallbacks) + rest
    return kept or None


def takeover_step0(rec: Record) -> float | None:
    steps = alarm_takeovers(rec)
    return None if steps is None else sum(1 for s in steps if s == 0) / len(steps)


def mean_takeover(rec: Record) -> float | None:
    steps = alarm_takeovers(rec)
    return None if steps is None else statistics.fmean(steps)


def compare(pairs: list[tuple[int, Record, Record]]) -> PairedComparison:
    return compare_paired(
        [metric(a, "test_success") for _, a, _ in pairs],
        [metric(b, "test_success") for _, _, b in pairs],
    )


def section(ctx: Context) -> list[str]:
    """The Table 1 section: the paper's layout, one verdict per cell, a detail per task."""
    recs = ctx.usable(ctx.of("table1"), {"test_success": is_num}, "Table 1")
    lines = ["## Table 1: autonomous active learning (AL) against passive learning (PL)", ""]
    if not recs:
        return [*lines, "No `table1` records.", ""]
    tasks = ordered_tasks({r["job"]["task"] for r in recs})
    by_tm: dict[tuple[str, str], list[Record]] = defaultdict(list)
    for r in recs:
        by_tm[(r["job"]["task"], r["job"]["method"])].append(r)

    # Main table in the paper's layout.
    cells: dict[tuple[str, str], _Cell | None] = {}
    for task in tasks:
        pl = by_tm.get((task, "pl"), [])
        for m in TABLE1_METHODS:
            al = main_variant(by_tm.get((task, m), []))
            pairs = pair(al, pl) if al and pl else []
            cells[(task, m)] = (compare(pairs), pairs) if pairs else None

    header = ["Task"]
    for title in TABLE1_METHODS.values():
        header += [f"{title}: ours", "paper", "p (ours)", "p (paper)"]
    rows = []
    for task in tasks:
        row = [task_title(task)]
        for m in TABLE1_METHODS:
            c = cells[(task, m)]
            paper = PAPER_TABLE1.get(task, {}).get(m)
            row += [
                c[0].cell if c else "no paired seeds",
                f"{paper[0]}-{paper[1]}" if paper else "n/a",
                fmt_p(c[0].p_value) if c else "n/a",
                fmt_p(sign_test(paper[0], paper[1])) if paper else "n/a",
            ]
        rows.append(row)
    lines += [
        "Cells: AL wins-losses (ties) against PL over seeds, paired on (task, seed); "
        "p: two-sided exact sign test, ties dropped. The paper's cells are over 25 seeds "
        "(1 cube) and 12 (2 cubes) and report no ties.",
        "",
    ]
    lines += [*md_table(header, rows), ""]
    for task in tasks:
        for m, title in TABLE1_METHODS.items():
            lines.append(_cell_text(task, m, title, cells[(task, m)]))
    lines.append("")

    for task in tasks:
        lines += _detail(ctx, task, by_tm)
    return lines


def _cell_text(task: str, m: str, title: str, c: _Cell | None) -> str:
    """The verdict on one cell, its seeds and budgets, and the paper's numbers."""
    paper = PAPER_TABLE1.get(task, {}).get(m)
    paper_txt = (
        f" Paper: {paper[0]}-{paper[1]} over {paper[2]} seeds, "
        f"p={fmt_p(sign_test(paper[0], paper[1]))}."
        if paper
        else ""
    )
    if c is None:
        return (
            f"- {task}, {title}: no paired seeds (needs both `pl` and `{m}` "
            f"records of one seed).{paper_txt}"
        )
    pc, pairs = c
    n_al = sorted({n_demos_of(a) for _, a, _ in pairs}, key=str)
    n_pl = sorted({n_demos_of(b) for _, _, b in pairs}, key=str)
    n_txt = f"N: AL {'/'.join(map(str, n_al))}, PL {'/'.join(map(str, n_pl))}"
    if n_al != n_pl:
        n_txt += " (different budgets; pairs as recorded)"
    return (
        f"- {task}, {title}: {verdict('AL', 'PL', pc)}. Paired seeds: "
        f"{fmt_seeds(s for s, _, _ in pairs)}; {n_txt}.{paper_txt}"
    )


_DETAIL_HEADER = [
    "method",
    "N",
    "seeds",
    "test success, mean [95% CI]",
    "vs PL: W-L (T)",
    "sign-test p",
    "expert steps",
    "instances tried",
    "no-alarm instances",
    "cap hits",
    "failed expert demos",
    "active demos",
    "cap fallbacks",
    "takeover at step 0 (fraction)",
    "mean takeover step",
]


def _detail(ctx: Context, task: str, by_tm: dict[tuple[str, str], list[Record]]) -> list[str]:
    """One task's methods at each budget: success, costs, takeovers, per-seed values."""
    lines = [f"### {task_title(task)} (`{task}`): detail", ""]
    methods = ordered({m for (t, m) in by_tm if t == task}, ("pl", *TABLE1_METHODS))
    missing = [m for m in ("pl", *TABLE1_METHODS) if m not in methods]
    all_seeds = {seed_of(r) for m in methods for r in by_tm[(task, m)]}
    if missing:
        lines.append(f"Missing methods: {', '.join(missing)}.")
    for m in methods:
        lack = all_seeds - {seed_of(r) for r in by_tm[(task, m)]}
        if lack:
            lines.append(f"`{m}` has no record for seeds {fmt_seeds(lack)}.")
    pl = by_tm.get((task, "pl"), [])
    rows = []
    per_seed_cols: list[tuple[str, dict[int, Record]]] = []
    for m in methods:
        by_n = variants(by_tm[(task, m)])
        for n in sorted(by_n, key=lambda x: -1 if x is None else x):
            rs = by_n[n]
            label = m if len(by_n) == 1 else f"{m} (N={n})"
            per_seed_cols.append((label, by_seed(rs)))
            if m != "pl" and pl:
                pairs = pair(rs, pl)
                pc = compare(pairs)
                vs = (pc.cell, fmt_p(pc.p_value)) if pairs else ("n/a", "n/a")
            else:
                vs = ("-", "-")
            rows.append(
                [
                    label,
                    "n/a" if n is None else n,
                    fmt_seeds(seed_of(r) for r in rs),
                    fmt_ci(mean_ci_of(metric(r, "test_success") for r in rs)),
                    *vs,
                    fmt_num(mean_of(metric(r, "expert_steps") for r in rs), 0),
                    fmt_num(mean_of(metric(r, "instances_tried") for r in rs), 1),
                    fmt_num(mean_of(metric(r, "no_alarm_instances") for r in rs), 1),
                    fmt_num(mean_of(metric(r, "cap_hits") for r in rs), 2),
                    fmt_num(mean_of(metric(r, "failed_expert_demos") for r in rs), 2),
                    fmt_num(mean_of(metric(r, "active_demos") for r in rs), 1),
                    fmt_num(mean_of(metric(r, "fallback_demos") for r in rs), 1),
                    fmt_num(mean_of(takeover_step0(r) for r in rs), 2),
                    fmt_num(mean_of(mean_takeover(r) for r in rs), 1),
                ]
            )
    lines += ([""] if lines[-1] else []) + md_table(_DETAIL_HEADER, rows) + [""]
    lines += [
        'Means over seeds. "Cap fallbacks": active demonstrations given, after a round hit '
        "its attempt cap, on the tried instances with the highest peak uncertainty (full "
        'demonstrations from the start). "Takeover at step 0" and "mean takeover step" are '
        "over the alarm-triggered active demonstrations only: a step-0 takeover is an alarm "
        "before the first step, i.e. a full demonstration on an instance the agent never "
        "tried.",
        "",
    ]

    seeds = sorted({s for _, col in per_seed_cols for s in col})
    rows = [
        [
            s,
            *[
                fmt_num(metric(col[s], "test_success"), 3) if s in col else "-"
                for _, col in per_seed_cols
            ],
        ]
        for s in seeds
    ]
    lines += ["<details><summary>Per-seed test success</summary>", ""]
    lines += md_table(["seed", *[label for label, _ in per_seed_cols]], rows)
    lines += ["", "</details>", ""]

    series = {}
    for m in TABLE1_METHODS:
        al = main_variant(by_tm.get((task, m), []))
        series[m] = [
            (metric(b, "test_success"), metric(a, "test_success"))
            for _, a, b in (pair(al, pl) if al and pl else [])
        ]
    if any(series.values()):
        name = f"table1_{task}.png"
        ctx.figures[name] = paired_scatter(
            f"Table 1, {task}: AL vs PL per seed",
            "PL test success",
            "AL test success (same seed)",
            series,
        )
        lines += [f"![AL vs PL per seed, {task}](figures/{name})", ""]
    return lines
