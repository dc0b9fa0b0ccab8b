"""The gates section: does the gate matter? Every gate of ``aril gates`` against PL and
against the random-step control, paired on seed, with AL - PL intervals and the
equal-effort figures.

A gates record (:mod:`aril.experiments.gates`) is an AL run at Table 1's setting with one
gate (``config.params.gate``) or a PL run. Each seed tests every method on the same test
instances (``metrics.test_successes``), so a difference is paired twice: on seed (Student t)
and on test instance (bootstrap, seeds held fixed; :mod:`aril.experiments.paired`).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from typing import Any

from aril.experiments.metrics import PairedComparison, holm
from aril.experiments.paired import Difference, bootstrap_difference, paired_t_interval
from aril.report import gates_across
from aril.report.figures import new_figure, png, series_color
from aril.report.fmt import fmt_ci, fmt_diff, fmt_num, fmt_p, md_table
from aril.report.paper import task_title
from aril.report.records import (
    Context,
    Record,
    is_num,
    mean_ci_of,
    mean_of,
    metric,
    ordered,
    ordered_tasks,
    pair,
    pair_same_n,
    variants,
)
from aril.report.table1 import compare, mean_takeover, takeover_step0

GATE_LABELS = {
    "pl": "PL (no gate)",
    "dae": "DAE, k x train mean",
    "dae_rollout": "DAE over a 5-step imagined rollout",
    "hazard": "per-step hazard of dae_rollout's alarms (matched control)",
    "random": "random step, matched to dae_rollout",
    "random_rate": "random step and alarm rate, matched to dae_rollout",
    "step5": "take over at step 5",
    "step10": "take over at step 10",
    "step15": "take over at step 15",
    "ensemble": "ensemble B=5, ThriftyDAgger quantile",
    "mc_dropout": "MC dropout K=5, ThriftyDAgger quantile",
    "thrifty_dae": "DAE, ThriftyDAgger quantile (the first default gate)",
    "thrifty_dae_rollout": "DAE over a 5-step rollout, ThriftyDAgger quantile",
    "thrifty_rnd": "RND, ThriftyDAgger quantile (the default gate)",
    "rate_dae": "DAE, half of the last round's attempts alarm",
    "thrifty_risk": "DAE or risk 1 - Q(s, pi(s)), each its ThriftyDAgger quantile",
    "thrifty_ponr": "DAE or point of no return, each its ThriftyDAgger quantile",
    "dae_scalar": "DAE, scalar state normalisation (all networks)",
    "dae_scalar_gate": "DAE, scalar normalisation in the gate only",
    "uncapped": "dae_rollout, attempt cap 200/demo",
}
"""What each method's gate is, as the table says it, in report order. The keys are
:data:`aril.experiments.gates.GATES` and ``pl`` (a test checks it); that module is not
imported here, since it loads torch and a report needs only the records."""

GATES = tuple(m for m in GATE_LABELS if m != "pl")
"""The AL methods, in report order."""

CONTROL = "hazard"
"""The control every gate is also paired with (:data:`aril.experiments.gates.CONTROL`)."""

DEFAULT = "thrifty_rnd"
"""The candidate frozen as the default gate (:data:`aril.settings.DEFAULT_GATE`,
:data:`aril.experiments.gates.DEFAULT_METHOD`), marked in the cross-task table."""

MATCHED = ("hazard", "random", "random_rate")
"""The controls matched to ``dae_rollout`` (:data:`aril.experiments.gates.MATCHED`)."""

TABLE1_METHODS = {"pl": "pl", "dae": "al_dae", "dae_rollout": "al_rollout5"}
"""The gates' methods that are Table 1's jobs (:data:`aril.experiments.gates.TABLE1_METHODS`):
their rows are Table 1's records of the seeds the gates ran."""


def _grouped(ctx: Context, recs: list[Record]) -> dict[str, dict[str, list[Record]]]:
    """The gates records by task and method, with Table 1's records for :data:`TABLE1_METHODS`
    on the seeds the gates ran (older runs filed these under ``gates``: such records win)."""
    by_task: dict[str, dict[str, list[Record]]] = defaultdict(lambda: defaultdict(list))
    for r in recs:
        by_task[r["job"]["task"]][r["job"]["method"]].append(r)
    names = {t1: name for name, t1 in TABLE1_METHODS.items()}
    for task, methods in by_task.items():
        seeds = {r["job"]["seed"] for rs in methods.values() for r in rs}
        # AL records retrained as the gates' AL records were (a directory may also hold cold
        # ones); PL does not retrain, so an older run's gates PL says nothing about it.
        retrain = {
            r["job"]["params"].get("warm_start_fraction")
            for m, rs in methods.items()
            if m != "pl"
            for r in rs
        }
        own = set(methods)
        for r in ctx.of("table1"):
            name = names.get(r["job"]["method"])
            if (
                name is not None
                and name not in own
                and r["job"]["task"] == task
                and r["job"]["seed"] in seeds
                and (name == "pl" or r["job"]["params"].get("warm_start_fraction") in retrain)
                and is_num(r["metrics"].get("test_success"))
            ):
                methods[name].append(r)
    return by_task


def _successes(rec: Record) -> list[bool] | None:
    v = rec["metrics"].get("test_successes")
    return v if isinstance(v, list) and v and all(isinstance(x, bool) for x in v) else None


def differences(
    pairs: list[tuple[int, Record, Record]],
) -> tuple[Difference | None, Difference | None]:
    """AL - PL (or A - B) over the paired seeds: a t-interval over seeds, and a bootstrap
    over test instances on the seeds whose two records tested the same number of instances."""
    if not pairs:
        return None, None
    a = [metric(x, "test_success") for _, x, _ in pairs]
    b = [metric(y, "test_success") for _, _, y in pairs]
    t = paired_t_interval(a, b)  # type: ignore[arg-type]
    sa, sb = [], []
    for _, x, y in pairs:
        ux, uy = _successes(x), _successes(y)
        if ux is not None and uy is not None and len(ux) == len(uy):
            sa.append(ux)
            sb.append(uy)
    same = bool(sa) and len({len(u) for u in sa}) == 1
    return t, (bootstrap_difference(sa, sb) if same else None)


def section(ctx: Context) -> list[str]:
    """One table and one equal-effort figure per task."""
    recs = ctx.usable(ctx.of("gates"), {"test_success": is_num}, "the gates")
    if not recs:
        return []
    lines = [
        "## Does the gate matter? AL with control and peer gates",
        "",
        "Every gate runs autonomous AL at Table 1's N, gamma, mu, attempt cap, seeds and test "
        "set (`aril gates`). Controls: `hazard` takes each step of an attempt over with the "
        "probability that a `dae_rollout` attempt of the same seed (Table 1's record) still "
        "running there alarmed there; `random` takes each attempt over at a step drawn from "
        "those alarms' steps; `stepT` takes over at step T. Peers and gates with no task "
        "constant: ThriftyDAgger's rule (the 0.99 quantile of the score on a held-out "
        "10% of the demonstration states, which the scoring networks never trained on), "
        "`rate_dae` (the threshold at which half of the previous round's attempts would "
        "have alarmed), and ThriftyDAgger's novelty-or-risk switch (`thrifty_risk`: the DAE "
        "error or the risk 1 - Q(s, pi(s)) above its own held-out quantile, Q learnt in the "
        "loop from every transition with an outcome) with its point-of-no-return sibling "
        "(`thrifty_ponr`: the DAE error or the predicted chance that the expert can no longer "
        "finish; `aril.gate.outcome`). "
        "W-L (T): seeds won, lost and tied; p: two-sided sign test; Holm p: that p after Holm's "
        "correction over the column's comparisons in the table (a gate beats PL or the "
        "control only where its Holm p is below 0.05). AL - PL: mean paired "
        "difference with a 95% t-interval over seeds, and with a 95% bootstrap interval over "
        "test instances (seeds held fixed). Takeover figures count alarm takeovers only (cap "
        "fallbacks are full demonstrations). The rows `pl`, `dae` and `dae_rollout` are "
        "Table 1's `pl`, `al_dae` and `al_rollout5` records of the same seeds (the same jobs).",
        "",
    ]
    by_task = _grouped(ctx, recs)
    for task in ordered_tasks(by_task):
        methods = by_task[task]
        pl = methods.get("pl", [])
        control = methods.get(CONTROL, [])
        rows = []
        # One PL row per budget N (on 2 cubes the 5-step gates run at N = 200, the rest 300).
        pl_rows = sorted(variants(pl).items(), key=lambda kv: (kv[0] is None, kv[0] or 0))
        entries = [
            ("pl", rs, GATE_LABELS["pl"] + (f", N = {n}" if len(pl_rows) > 1 else ""))
            for n, rs in pl_rows
        ]
        entries += [
            (m, methods[m], GATE_LABELS.get(m, m)) for m in ordered(methods, GATES) if m != "pl"
        ]
        for m, rs, label in entries:
            row = [
                m,
                label,
                len({r["job"]["seed"] for r in rs}),
                fmt_ci(mean_ci_of(metric(r, "test_success") for r in rs)),
            ]
            if m == "pl":
                row += ["-", "-", "-", "-"]
            else:
                pairs = pair(rs, pl)
                row.append(_compared(pairs))
                row.append(_compared(pair_same_n(rs, control)) if m != CONTROL else None)
                t, boot = differences(pairs)
                row += [fmt_diff(t), fmt_diff(boot)]
            row += [
                fmt_num(mean_of(metric(r, "labelled_steps") for r in rs), 0),
                fmt_num(mean_of(metric(r, "expert_steps") for r in rs), 0),
                fmt_num(mean_of(metric(r, "instances_tried") for r in rs), 0),
                fmt_num(mean_of(mean_takeover(r) for r in rs), 1) if m != "pl" else "-",
                fmt_num(mean_of(takeover_step0(r) for r in rs), 2) if m != "pl" else "-",
                fmt_num(mean_of(metric(r, "fallback_demos") for r in rs), 1) if m != "pl" else "-",
                fmt_num(mean_of(metric(r, "failed_expert_demos") for r in rs), 1),
            ]
            rows.append(row)
        _holm_cells(rows, (4, 5))
        lines += [f"### {task_title(task)}", ""]
        lines += md_table(
            [
                "method",
                "gate",
                "seeds",
                "test success [95% CI]",
                "vs PL",
                f"vs {CONTROL}",
                "AL - PL (seeds)",
                "AL - PL (test bootstrap)",
                "labelled steps",
                "expert steps",
                "instances tried",
                "mean takeover step",
                "step-0 share",
                "fallback demos",
                "failed expert demos",
            ],
            rows,
        )
        lines.append("")
        lines += _matched_note(methods)
        lines += _pairwise(methods)
        name = f"gates_{task}_effort.png"
        ctx.figures[name] = _effort_figure(task, methods)
        lines += [
            f"![{task}: test success against expert effort](figures/{name})",
            "",
        ]
    lines += gates_across.section(by_task, GATES, CONTROL, GATE_LABELS, ctx.figures, DEFAULT)
    return lines


def _wl(pairs: list[tuple[int, Record, Record]]) -> str:
    if not pairs:
        return "-"
    pc = compare(pairs)
    return f"{pc.cell}, p={fmt_p(pc.p_value)}"


def _compared(pairs: list[tuple[int, Record, Record]]) -> PairedComparison | None:
    """The sign-test comparison of paired records, or ``None`` when there are none."""
    return compare(pairs) if pairs else None


def _holm_cells(rows: list[list[Any]], columns: Sequence[int]) -> None:
    """Write each comparison column's cells as ``W-L (T), p=raw, Holm p=adjusted``, Holm's
    correction taken over the column's comparisons in this table (one family per column:
    every gate against PL, every gate against the control)."""
    for col in columns:
        found = [
            (i, row[col]) for i, row in enumerate(rows) if isinstance(row[col], PairedComparison)
        ]
        adjusted = holm([pc.p_value for _, pc in found])
        for (i, pc), q in zip(found, adjusted, strict=True):
            rows[i][col] = f"{pc.cell}, p={fmt_p(pc.p_value)}, Holm p={fmt_p(q)}"
        for row in rows:
            if row[col] is None:
                row[col] = "-"


def _pairwise(methods: dict[str, list[Record]]) -> list[str]:
    """W-L of every method (row) against every other (column), paired on seed."""
    names = ordered(methods, ("pl", *GATES))
    if len(names) < 3:
        return []
    rows = []
    for a in names:
        cells: list[str] = [a]
        for b in names:
            if a == b:
                cells.append("")
                continue
            pairs = pair_same_n(methods[a], methods[b])
            cells.append(compare(pairs).cell if pairs else "-")
        rows.append(cells)
    return [
        "Every method (row) against every other (column): seeds won-lost (tied).",
        "",
        *md_table(["", *names], rows),
        "",
    ]


def _matched_note(methods: dict[str, list[Record]]) -> list[str]:
    """How closely each matched control's realised takeovers followed their source: the
    mean alarm step and the share of attempts that alarmed, source against realised."""
    rows = []
    for m in MATCHED:
        src_step, got_step, src_rate, got_rate = [], [], [], []
        for r in methods.get(m, []):
            mm = r["metrics"]
            s, g = mm.get("matched_steps"), mm.get("alarm_takeover_steps")
            if isinstance(s, list) and s and isinstance(g, list) and g:
                src_step.append(sum(s) / len(s))
                got_step.append(sum(g) / len(g))
            if is_num(mm.get("matched_rate")) and is_num(mm.get("alarm_rate")):
                src_rate.append(mm["matched_rate"])
                got_rate.append(mm["alarm_rate"])
        if src_step or src_rate:
            rows.append(
                [
                    m,
                    len(methods[m]),
                    fmt_num(mean_of(src_step), 1) if src_step else "-",
                    fmt_num(mean_of(got_step), 1) if got_step else "-",
                    f"{mean_of(src_rate):.1%}" if src_rate else "-",
                    f"{mean_of(got_rate):.1%}" if got_rate else "-",
                ]
            )
    if not rows:
        return []
    return [
        "Matched controls against their source (`dae_rollout`'s attempts on the same seed; "
        "an alarm counts whether or not the expert's demonstration then succeeded):",
        "",
        *md_table(
            [
                "control",
                "seeds",
                "source mean alarm step",
                "realised mean alarm step",
                "source alarm rate",
                "realised alarm rate",
            ],
            rows,
        ),
        "",
    ]


def _effort_figure(task: str, methods: dict[str, list[Record]]) -> bytes:
    """Mean test success against mean labelled expert steps and against instances tried, per
    method, with 95% intervals of the success and one faint point per seed."""
    fig, axes = new_figure(ncols=2, width=5.2, height=4.2)
    for ax, key, label in (
        (axes[0], "labelled_steps", "expert steps labelled (in the final dataset)"),
        (axes[1], "instances_tried", "instances tried (the robot's own time)"),
    ):
        for i, m in enumerate(ordered(methods, ("pl", *GATES))):
            rs = methods[m]
            pts = [(metric(r, key), metric(r, "test_success")) for r in rs]
            pts = [(x, y) for x, y in pts if x is not None and y is not None]
            if not pts:
                continue
            color = series_color(i)
            ax.scatter(*zip(*pts, strict=True), s=8, alpha=0.25, color=color)
            ci = mean_ci_of(y for _, y in pts)
            mx = mean_of(x for x, _ in pts)
            low = ci.mean - ci.low if ci and ci.low is not None else 0.0
            high = ci.high - ci.mean if ci and ci.high is not None else 0.0
            ax.errorbar(
                [mx], [ci.mean if ci else 0.0], yerr=[[low], [high]], color=color,
                marker="os^Dv<>pPX*"[i % 11], capsize=3, ms=6, lw=1.5, label=m,
            )  # fmt: skip
        ax.set_xlabel(label)
        ax.set_ylabel("test success")
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7, loc="best")
    fig.suptitle(f"{task}: test success against expert effort (mean, 95% CI)", fontsize=10)
    return png(fig)


__all__ = ["GATE_LABELS", "TABLE1_METHODS", "differences", "section"]
