"""Section 4.2 and Figure 2 (right): unsupervised failure prediction.

Records: experiment ``failure_prediction``, one per estimator after
:func:`aril.report.records.expand_failure_records` (methods ``dae_T<k>``, ``mc_dropout``,
``ensemble``); metrics ``estimator``, ``horizon`` (the DAE's rollout horizon; None for the
others), ``n_episodes``, ``failure_rate``, ``auroc``, ``rules`` (``multiple``, ``quantile``
and ``quantile_episode``, each with the confusion counts, precision, recall, f1, ...) and
``traces``.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Any

from matplotlib.lines import Line2D

from aril.experiments.metrics import MeanCI, compare_paired
from aril.report.failure_protocol import protocol_records, task_lines
from aril.report.figures import new_figure, png
from aril.report.fmt import fmt_ci, fmt_g, fmt_seeds, md_table, verdict
from aril.report.paper import PAPER_DAE_F1, PAPER_FP_F1
from aril.report.records import (
    Context,
    Record,
    by_seed,
    is_num,
    mean_ci_of,
    metric,
    ordered,
    ordered_tasks,
    pair,
    seed_of,
)

FP_METHODS = ("dae_T0", "dae_T1", "dae_T2", "dae_T5", "dae_T10", "mc_dropout", "ensemble")
"""Failure-prediction estimators, in report order."""

FP_RULES = ("multiple", "quantile", "quantile_episode")
"""Threshold rules of the failure-prediction records."""

_INTRO = (
    "Failure is the positive class: an alarm on an episode that then fails is a true "
    "positive. The policy runs to the end after the alarm so that the true outcome is "
    "known. Rules: `multiple` (threshold = k x the train-set mean score), `quantile` "
    "(calibrated on held-out expert states so that at most a fraction alpha of them "
    "alarm) and `quantile_episode` (calibrated on the peak score of each held-out expert "
    "demonstration, so that at most a fraction alpha of such episodes alarm anywhere: a "
    "per-state rate compounds over an episode's steps). AUROC is of the episode's peak "
    "score and does not depend on the rule. Steps to alarm: real steps executed before "
    'the first alarm, over failed episodes that raised one. "Always-failure F1" is the F1 of '
    "alarming on every episode, 2r/(1+r) with r the failure rate: an estimator below "
    "it is no better than the trivial predictor."
)

_TABLE_HEADER = [
    "estimator",
    "rule",
    "seeds",
    "precision",
    "recall",
    "F1",
    "always-failure F1",
    "AUROC",
    "steps to alarm",
    "alarm rate",
    "failure rate",
    "paper F1",
]


def _horizon(rec: Record) -> int | None:
    """The estimator's rollout horizon T as the record states it; None if not a DAE."""
    h = rec["metrics"].get("horizon")
    return h if isinstance(h, int) and not isinstance(h, bool) else None


def _rule_value(rec: Record, rule: str, key: str) -> float | None:
    v = rec["metrics"]["rules"].get(rule, {}).get(key)
    return float(v) if is_num(v) else None


def _has_rule(rec: Record, rule: str) -> bool:
    return isinstance(rec["metrics"]["rules"].get(rule), dict)


def _valid_rules(x: Any) -> bool:
    return isinstance(x, dict) and any(isinstance(x.get(r), dict) for r in FP_RULES)


def section(ctx: Context) -> list[str]:
    """The failure-prediction section: per task, every estimator under every rule, and
    beside it the success-calibrated protocol's tables (:mod:`aril.report.failure_protocol`)."""
    recs = ctx.usable(ctx.of("failure_prediction"), {"rules": _valid_rules}, "failure prediction")
    proto = protocol_records(ctx)
    lines = ["## Section 4.2 and Figure 2 (right): unsupervised failure prediction", "", _INTRO, ""]
    if not recs and not proto:
        return [*lines, "No `failure_prediction` records.", ""]
    tasks = {r["job"]["task"] for r in recs} | {r["job"]["task"] for r in proto}
    for task in ordered_tasks(tasks):
        by_m: dict[str, list[Record]] = defaultdict(list)
        for r in recs:
            if r["job"]["task"] == task:
                by_m[r["job"]["method"]].append(r)
        lines += [f"### `{task}`", ""]
        if by_m:
            lines += _paper_protocol(task, by_m)
        else:
            lines += ["No `failure_prediction` records for this task.", ""]
        lines += task_lines(task, [r for r in proto if r["job"]["task"] == task])
        fig = _horizon_figure(task, by_m)
        if fig is not None:
            name = f"failure_horizon_{task}.png"
            ctx.figures[name] = fig
            lines += [f"![F1 and steps to alarm vs horizon, {task}](figures/{name})", ""]
        fig = _traces_figure(task, by_m)
        if fig is not None:
            name = f"failure_traces_{task}.png"
            ctx.figures[name] = fig
            lines += [f"![uncertainty traces, {task}](figures/{name})", ""]
    return lines


def _paper_protocol(task: str, by_m: dict[str, list[Record]]) -> list[str]:
    """The section 4.2 table of one task and its comparisons."""
    lines = []
    missing = [m for m in FP_METHODS if m not in by_m]
    if missing:
        lines += [f"Missing estimators: {', '.join(missing)}.", ""]
    rows = []
    for m in ordered(by_m, FP_METHODS):
        mrs = list(by_seed(by_m[m]).values())
        for rule in FP_RULES:
            have = [r for r in mrs if _has_rule(r, rule)]
            if have:
                rows.append(_row(task, m, rule, have))
    lines += [*md_table(_TABLE_HEADER, rows), ""]
    lines += [
        "Mean [95% CI] over seeds; AUROC and steps to alarm average the seeds where "
        "they are defined.",
        "",
    ]
    return lines + _comparisons(task, by_m)


def _row(task: str, m: str, rule: str, have: list[Record]) -> list[str]:
    """One estimator under one rule, over the seeds that have it."""
    param = "k" if rule == "multiple" else "alpha"
    params = sorted({_rule_value(r, rule, param) for r in have}, key=str)
    paper = PAPER_FP_F1.get(task, {}).get(m, "") if rule == "multiple" else ""

    def ci(key: str, nd: int = 2) -> str:
        return fmt_ci(mean_ci_of(_rule_value(r, rule, key) for r in have), nd)

    return [
        m,
        f"{rule} ({param}={'/'.join(fmt_g(p) for p in params)})",
        fmt_seeds(seed_of(r) for r in have),
        ci("precision"),
        ci("recall"),
        ci("f1"),
        ci("always_failure_f1"),
        fmt_ci(mean_ci_of(metric(r, "auroc") for r in have), 2),
        ci("mean_steps_to_alarm", 1),
        ci("alarm_rate"),
        fmt_ci(mean_ci_of(metric(r, "failure_rate") for r in have), 2),
        paper or "-",
    ]


def _comparisons(task: str, by_m: dict[str, list[Record]]) -> list[str]:
    """DAE without rollouts against the paper, the trivial predictor and the baselines."""
    out = []
    dae = list(by_seed(by_m.get("dae_T0", [])).values())
    f1 = mean_ci_of(_rule_value(r, "multiple", "f1") for r in dae)
    base = mean_ci_of(_rule_value(r, "multiple", "always_failure_f1") for r in dae)
    paper = PAPER_DAE_F1.get(task)
    if f1 is None:
        out.append(
            "- No `dae_T0` records with the `multiple` rule: nothing to set beside the paper's F1."
        )
        return [*out, ""]
    txt = f"- DAE without rollouts (`dae_T0`, `multiple` rule): F1 {fmt_ci(f1, 2)}"
    if paper is not None:
        gap = "at or above" if f1.mean >= paper else "below"
        txt += f", {gap} the paper's {paper:.2f}"
    if base is not None:
        txt += (
            f"; the always-failure baseline scores {base.mean:.2f}, so the estimator is "
            f"{'better' if f1.mean > base.mean else 'not better'} than alarming on "
            "every episode"
        )
    out.append(txt + ".")
    # The paper's comparison (its multiples), then the calibrated one: under
    # ``quantile_episode`` every estimator alarms on the same fraction of held-out expert
    # episodes, so F1 compares the scores and not how well one multiple suits each scale.
    for rule, base_m, base_name in (
        ("multiple", "mc_dropout", "dropout"),
        ("quantile_episode", "mc_dropout", "dropout"),
        ("quantile_episode", "ensemble", "ensemble"),
    ):
        pairs = [
            (s, a, b)
            for s, a, b in pair(by_m.get("dae_T0", []), by_m.get(base_m, []))
            if _rule_value(a, rule, "f1") is not None and _rule_value(b, rule, "f1") is not None
        ]
        if pairs:
            pc = compare_paired(
                [_rule_value(a, rule, "f1") for _, a, _ in pairs],
                [_rule_value(b, rule, "f1") for _, _, b in pairs],
            )
            out.append(
                f"- F1 of `dae_T0` against `{base_m}` (`{rule}` rule), paired on "
                f"seed: {verdict('DAE', base_name, pc)}."
            )
    return [*out, ""]


def _rule_ci(recs: list[Record], rule: str, key: str) -> MeanCI | None:
    """Mean and interval of one rule's ``key`` over the seeds that have the rule."""
    return mean_ci_of(
        _rule_value(r, rule, key) for r in by_seed(recs).values() if _has_rule(r, rule)
    )


def _horizon_figure(task: str, by_m: dict[str, list[Record]]) -> bytes | None:
    """F1 and steps to alarm against the DAE's horizon, the baselines as horizontal lines."""
    # The DAE estimators are the ones with a rollout horizon (the records give None for the
    # others).
    dae = {m: rs for m, rs in by_m.items() if _horizon(rs[0]) is not None}
    refs = {m: by_m[m] for m in ("mc_dropout", "ensemble") if m in by_m}
    if not dae and not refs:
        return None
    fig, axes = new_figure(ncols=2, width=4.8)
    panels = (
        ("f1", "F1 (failure positive)"),
        ("mean_steps_to_alarm", "real steps before the alarm"),
    )
    styles = {"multiple": "-", "quantile": "--", "quantile_episode": ":"}
    colors = {"multiple": "C0", "quantile": "C1", "quantile_episode": "C4"}
    shifts = {"multiple": -0.1, "quantile": 0.0, "quantile_episode": 0.1}
    ref_colors = {"mc_dropout": "C2", "ensemble": "C3"}
    for ax, (key, label) in zip(axes, panels, strict=True):
        for rule, ls in styles.items():
            pts = []
            for rs in dae.values():
                ci = _rule_ci(rs, rule, key)
                if ci is not None:
                    pts.append((_horizon(rs[0]), ci))
            pts.sort(key=lambda p: p[0])
            if pts:
                # The rules share x; shift them apart a little so both sets of bars show.
                xs = [p[0] + shifts[rule] for p in pts]
                ax.errorbar(
                    xs,
                    [p[1].mean for p in pts],
                    yerr=[
                        [
                            p[1].mean - (p[1].low if p[1].low is not None else p[1].mean)
                            for p in pts
                        ],
                        [
                            (p[1].high if p[1].high is not None else p[1].mean) - p[1].mean
                            for p in pts
                        ],
                    ],
                    color=colors[rule],
                    ls=ls,
                    marker="o",
                    capsize=3,
                    label=f"DAE rollout, {rule}",
                )
            for m, rs in refs.items():
                ci = _rule_ci(rs, rule, key)
                if ci is not None:
                    ax.axhline(ci.mean, color=ref_colors[m], ls=ls, lw=1.2, label=f"{m}, {rule}")
        ax.set_xlabel("rollout horizon T (imagined steps)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_title(f"{task}: failure-prediction F1", fontsize=10)
    axes[1].set_title(f"{task}: steps to alarm (failed episodes)", fontsize=10)
    axes[0].legend(fontsize=7)
    return png(fig)


def _traces_figure(task: str, by_m: dict[str, list[Record]]) -> bytes | None:
    """Uncertainty over an episode for up to three estimators, one seed each."""
    chosen = []
    for m in ordered(by_m, ("dae_T0", "dae_T5", "mc_dropout", "ensemble")):
        recs = sorted(by_m[m], key=seed_of)
        rec = next(
            (
                r
                for r in recs
                if isinstance(r["metrics"].get("traces"), list) and r["metrics"]["traces"]
            ),
            None,
        )
        if rec is not None:
            chosen.append((m, rec))
        if len(chosen) == 3:
            break
    if not chosen:
        return None
    fig, axes = new_figure(ncols=len(chosen), width=4.2)
    for ax, (m, rec) in zip(axes, chosen, strict=True):
        for tr in rec["metrics"]["traces"][:4]:
            u = [float(x) for x in tr.get("uncertainty", []) if is_num(x)]
            if not u:
                continue
            color = "C2" if tr.get("success") else "C3"
            ax.plot(range(len(u)), u, color=color, lw=1.1, alpha=0.85)
            if is_num(tr.get("threshold")):
                ax.axhline(float(tr["threshold"]), color="0.3", ls="--", lw=0.8)
            a = tr.get("alarm_step")
            if isinstance(a, int) and 0 <= a < len(u):
                ax.plot([a], [u[a]], marker="X", ms=9, color=color, mec="k", mew=0.6)
        ax.set_title(f"{m}, seed {seed_of(rec)}", fontsize=10)
        ax.set_xlabel("control step")
        # Log scale: on a linear axis the successes' traces vanish under the failures'
        # (DAE errors of ~25,000 against tens).
        ax.set_yscale("log")
        ax.set_ylabel("uncertainty (log scale)")
        ax.grid(alpha=0.3)
    axes[0].legend(
        handles=[
            Line2D([], [], color="C2", label="episode succeeded"),
            Line2D([], [], color="C3", label="episode failed"),
            Line2D([], [], color="0.3", ls="--", label="threshold"),
            Line2D([], [], color="w", marker="X", mec="k", mfc="0.5", ms=9, label="first alarm"),
        ],
        fontsize=7,
    )
    return png(fig)
