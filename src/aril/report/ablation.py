"""The ablations section: each ablation of an AL method, paired on seed with the unchanged
method and with PL of the same run's Table 1.

An ablation record (``aril ablation``) ran a Table 1 setting with one field changed (a
larger attempt cap, grace steps); ``config.params.ablation_of`` names the Table 1 method it
changes. Its seeds, passive demonstrations and test set are Table 1's, so the per-seed
difference isolates the change.
"""

from __future__ import annotations

from collections import defaultdict

from aril.report.fmt import fmt_ci, fmt_num, fmt_p, md_table
from aril.report.paper import task_title
from aril.report.records import (
    Context,
    Record,
    is_num,
    main_variant,
    mean_ci_of,
    mean_of,
    metric,
    ordered_tasks,
    pair,
    settings,
)
from aril.report.table1 import compare, mean_takeover, takeover_step0

CHANGED = ("attempt_cap", "grace_steps")
"""The setting fields an ablation may change, as the section describes them."""


def section(ctx: Context) -> list[str]:
    """One table per task: every ablation against its unchanged method and PL."""
    recs = ctx.usable(ctx.of("ablation"), {"test_success": is_num}, "the ablations")
    if not recs:
        return []
    t1 = ctx.usable(ctx.of("table1"), {"test_success": is_num}, "the ablations")
    lines = [
        "## Ablations of autonomous AL",
        "",
        "Each ablation reruns a Table 1 AL method with one setting changed, on Table 1's "
        "seeds, passive demonstrations and test set, and is paired on seed with the "
        "unchanged method and with PL. W-L (T): seeds won, lost and tied; p: two-sided "
        "sign test. Takeover figures count alarm-triggered demonstrations only (cap "
        "fallbacks are full demonstrations).",
        "",
    ]
    by_task: dict[str, dict[str, list[Record]]] = defaultdict(lambda: defaultdict(list))
    for r in recs:
        by_task[r["job"]["task"]][r["job"]["method"]].append(r)
    base: dict[tuple[str, str], list[Record]] = defaultdict(list)
    for r in t1:
        base[(r["job"]["task"], r["job"]["method"])].append(r)
    for task in ordered_tasks(by_task):
        rows = []
        for method in sorted(by_task[task]):
            abl = by_task[task][method]
            of = settings(abl[0]).get("ablation_of")
            change = ", ".join(
                f"{k} {settings(abl[0])[k]}" for k in CHANGED if k in settings(abl[0])
            )
            cells = []
            for other in (of, "pl"):
                pairs = pair(abl, main_variant(base.get((task, other), [])))
                if pairs:
                    pc = compare(pairs)
                    cells.append(f"{pc.cell}, p={fmt_p(pc.p_value)}")
                else:
                    cells.append("-")
            rows.append(
                [
                    method,
                    f"{of}, {change}",
                    len({r["job"]["seed"] for r in abl}),
                    fmt_ci(mean_ci_of(metric(r, "test_success") for r in abl)),
                    *cells,
                    fmt_num(mean_of(metric(r, "fallback_demos") for r in abl), 1),
                    fmt_num(mean_of(mean_takeover(r) for r in abl), 1),
                    fmt_num(mean_of(takeover_step0(r) for r in abl), 2),
                    fmt_num(mean_of(metric(r, "instances_tried") for r in abl), 0),
                    fmt_num(mean_of(metric(r, "expert_steps") for r in abl), 0),
                ]
            )
        lines += [f"### {task_title(task)}", ""]
        lines += md_table(
            [
                "ablation",
                "of (changed)",
                "seeds",
                "test success",
                "vs unchanged",
                "vs PL",
                "fallback demos",
                "mean takeover step",
                "step-0 share",
                "instances tried",
                "expert steps",
            ],
            rows,
        )
        lines.append("")
    return lines
