"""Section 4.1: manual active learning against passive learning (1 cube).

Records: experiment ``manual_al``, methods ``pl`` and one per way of scoring a proposal
(``manual_al``, ``manual_al_rollout<T>``), told apart by the ``horizon`` setting the job ran
with (0: the initial state's score; T: the peak of a T-step imagined rollout); metrics
``test_success``, ``expert_steps``, ``proposals``, ``rejected``, ``cap_hits``.
"""

from __future__ import annotations

from aril.experiments.metrics import compare_paired, sign_test
from aril.report.figures import paired_scatter
from aril.report.fmt import fmt_ci, fmt_num, fmt_p, fmt_seeds, md_table, verdict
from aril.report.paper import PAPER_MANUAL
from aril.report.records import (
    Context,
    Record,
    by_seed,
    is_num,
    mean_ci_of,
    mean_of,
    metric,
    n_label,
    ordered,
    ordered_tasks,
    pair,
    seed_of,
    settings,
)

_METHODS_HEADER = [
    "method",
    "N",
    "seeds",
    "test success, mean [95% CI]",
    "expert steps",
    "proposals",
    "rejected",
    "cap hits",
]


def scoring_label(method: str, recs: list[Record]) -> str:
    """How a manual-AL method scored a proposal, from the horizon its records ran with.

    Args:
        method: The method's name, the label when the records do not agree on one horizon.
        recs: The method's records.

    Returns:
        ``initial state`` (horizon 0), ``T-step rollout`` (horizon T), or ``method``.
    """
    horizons = {settings(r).get("horizon") for r in recs}
    h = horizons.pop() if len(horizons) == 1 else None
    if not isinstance(h, int) or isinstance(h, bool) or h < 0:
        return method
    return "initial state" if h == 0 else f"{h}-step rollout"


def section(ctx: Context) -> list[str]:
    """The manual-AL section: each scoring against PL on seed, beside the paper's 33 of 50."""
    recs = ctx.usable(ctx.of("manual_al"), {"test_success": is_num}, "manual AL")
    wins, n = PAPER_MANUAL
    paper_p = sign_test(wins, n - wins)
    lines = [
        "## Manual active learning against passive learning (1 cube)",
        "",
        f"The paper: manual AL ahead of PL on {wins} of {n} seeds (losses and ties not "
        f"given; if the other {n - wins} were all losses, sign test p={fmt_p(paper_p)}, "
        "and smaller if some were ties).",
        "",
    ]
    if not recs:
        return [*lines, "No `manual_al` records.", ""]
    for task in ordered_tasks({r["job"]["task"] for r in recs}):
        rs = [r for r in recs if r["job"]["task"] == task]
        pl = [r for r in rs if r["job"]["method"] == "pl"]
        methods = {r["job"]["method"] for r in rs}
        lines += [f"### `{task}`", ""]
        missing = [m for m in ("pl", "manual_al") if m not in methods]
        if missing:
            lines += [f"Missing methods: {', '.join(missing)}.", ""]
        rows, verdicts, series = [], [], {}
        for v in ordered(methods - {"pl"}, ("manual_al",)):
            al = [r for r in rs if r["job"]["method"] == v]
            label = scoring_label(v, al)
            pairs = pair(al, pl) if al and pl else []
            pc = compare_paired(
                [metric(a, "test_success") for _, a, _ in pairs],
                [metric(b, "test_success") for _, _, b in pairs],
            )
            rows.append(
                [
                    f"ours: {label}",
                    pc.cell if pairs else "no paired seeds",
                    fmt_seeds(s for s, _, _ in pairs),
                    fmt_p(pc.p_value) if pairs else "n/a",
                ]
            )
            if pairs:
                verdicts.append(
                    f"- Manual AL ({label}) against PL: {verdict('manual AL', 'PL', pc)}."
                )
                series[v] = [
                    (metric(b, "test_success"), metric(a, "test_success")) for _, a, b in pairs
                ]
        rows.append(["paper", f"{wins} of {n} ahead", f"{n}", f"<= {fmt_p(paper_p)}"])
        lines += [*md_table(["", "manual AL vs PL: W-L (T)", "seeds", "sign-test p"], rows), ""]
        if verdicts:
            lines += [*verdicts, ""]
        lines += [*md_table(_METHODS_HEADER, _method_rows(rs, methods)), ""]
        lines += [
            '"Cap hits": demonstrations for which every proposal up to the cap was rejected, '
            "so that the most uncertain of them was accepted.",
            "",
        ]
        if series:
            name = f"manual_al_{task}.png"
            ctx.figures[name] = paired_scatter(
                f"manual AL vs PL per seed, {task}",
                "PL test success",
                "manual AL test success (same seed)",
                series,
            )
            lines += [f"![manual AL vs PL per seed, {task}](figures/{name})", ""]
    return lines


def _method_rows(rs: list[Record], methods: set[str]) -> list[list[str]]:
    """Success and the expert's costs per method, means over seeds."""
    rows = []
    for m in ordered(methods, ("pl", "manual_al")):
        mrs = list(by_seed([r for r in rs if r["job"]["method"] == m]).values())
        rows.append(
            [
                m,
                n_label(mrs),
                fmt_seeds(seed_of(r) for r in mrs),
                fmt_ci(mean_ci_of(metric(r, "test_success") for r in mrs)),
                fmt_num(mean_of(metric(r, "expert_steps") for r in mrs), 0),
                fmt_num(mean_of(metric(r, "proposals") for r in mrs), 1),
                fmt_num(mean_of(metric(r, "rejected") for r in mrs), 1),
                fmt_num(mean_of(metric(r, "cap_hits") for r in mrs), 2),
            ]
        )
    return rows
