"""Failure prediction under the success-calibrated protocol (:mod:`aril.experiments.fp_protocol`):
the per-task tables that the failure-prediction section shows beside the section 4.2 ones.

Records: experiment ``failure_protocol``, method ``all``, one per (task, seed); metrics
``estimators`` (``dae_T0``, ``dae_T5``, ``mc_dropout``, ``ensemble``, ``rnd``,
``time_only``), each with ``prefix_auroc``, ``prefix_shorter``, ``auroc_peak``,
``tpr_at_fpr`` and ``rules`` (``success_max@0.05`` ...), and ``no_return`` (the points of
no return and their checks).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from aril.experiments.metrics import MeanCI, compare_paired
from aril.report.fmt import fmt_ci, fmt_g, fmt_seeds, md_table, verdict
from aril.report.records import Context, Record, by_seed, is_num, mean_ci_of, ordered, seed_of

PROTOCOL_METHODS = ("dae_T0", "dae_T5", "mc_dropout", "ensemble", "rnd", "time_only")
"""Estimators of the protocol records, in report order."""

PROTOCOL_RULE_KEYS = (
    "success_max@0.05",
    "success_band@0.05",
    "success_max@0.1",
    "success_band@0.1",
)
"""Rule keys of the protocol records (rule @ alpha), in report order."""

INTRO = (
    "**Success-calibrated protocol** (FAIL-Detect, FIPER; `aril.experiments.fp_protocol`), on "
    "the same policies and test episodes as the table above. Thresholds are calibrated on the "
    "policy's own successful rollouts on a calibration stream (disjoint from training, "
    "validation and test): `success_max` is the one-sided conformal quantile of the "
    "episode's running-max score, `success_band` a per-step conformal band of it (its "
    "guarantee is per step, so over an episode it can alarm more often than alpha). "
    "Failure is positive. *False alarms* is the realised false-alarm rate on the test "
    "successes, to set beside alpha. The *point of no return* of a failed episode is the "
    "first step from which the scripted expert, taking over from that step's simulator "
    "state with the steps the episode has left, can no longer solve the task (bisection "
    "over the replayed episode). *Lead* is the mean number of steps a timely alarm comes "
    "before it; an alarm at or after it is *late*; *caught in time* is the fraction of all "
    "failures with a timely alarm. `time_only` (the step index) is the baseline: its "
    "`success_max` threshold is the conformal quantile of the successes' lengths."
)

_RULE_HEADER = [
    "estimator",
    "rule",
    "seeds",
    "TPR",
    "TNR",
    "balanced acc.",
    "F1",
    "false alarms",
    "steps to alarm",
    "lead",
    "late alarms",
    "caught in time",
]

_SCORE_HEADER = [
    "estimator",
    "seeds",
    "AUROC t=5",
    "t=10",
    "t=15",
    "t=20",
    "AUROC (peak)",
    "TPR at 5% FPR",
]


def _valid(x: Any) -> bool:
    return isinstance(x, dict) and any(isinstance(v, dict) for v in x.values())


def protocol_records(ctx: Context) -> list[Record]:
    """The usable ``failure_protocol`` records (the rest noted)."""
    return ctx.usable(ctx.of("failure_protocol"), {"estimators": _valid}, "failure protocol")


def _est(rec: Record, method: str) -> dict[str, Any]:
    e = rec["metrics"]["estimators"].get(method)
    return e if isinstance(e, dict) else {}


def _rule(rec: Record, method: str, key: str) -> dict[str, Any] | None:
    r = _est(rec, method).get("rules", {}).get(key)
    return r if isinstance(r, dict) and "tp" in r else None


def _num(x: Any) -> float | None:
    return float(x) if is_num(x) else None


def _ci(values: Iterable[Any], nd: int = 2) -> str:
    return fmt_ci(mean_ci_of(_num(v) for v in values), nd)


def task_lines(task: str, recs: list[Record]) -> list[str]:
    """The protocol's tables for one task (``recs``: its ``failure_protocol`` records)."""
    if not recs:
        return []
    seeds = list(by_seed(recs).values())
    methods = ordered({m for r in seeds for m in r["metrics"]["estimators"]}, PROTOCOL_METHODS)
    lines = [INTRO, ""]
    rows = []
    for m in methods:
        for key in PROTOCOL_RULE_KEYS:
            have = [(r, x) for r in seeds if (x := _rule(r, m, key)) is not None]
            if not have:
                continue
            rule, _, alpha = key.partition("@")

            def col(k: str, nd: int = 2, have=have) -> str:
                return _ci((x.get(k) for _, x in have), nd)

            rows.append(
                [
                    m,
                    f"{rule} (alpha={fmt_g(float(alpha))})",
                    fmt_seeds(seed_of(r) for r, _ in have),
                    col("tpr"),
                    col("tnr"),
                    col("balanced_accuracy"),
                    col("f1"),
                    col("false_alarm_rate"),
                    col("mean_steps_to_alarm", 1),
                    col("mean_lead_time", 1),
                    col("late_alarms", 1),
                    col("caught_in_time"),
                ]
            )
    if rows:
        lines += [*md_table(_RULE_HEADER, rows), ""]
    else:
        lines += [
            "No success-calibrated thresholds: no seed had a successful calibration rollout.",
            "",
        ]
    lines += [*md_table(_SCORE_HEADER, [_score_row(m, seeds) for m in methods]), ""]
    lines += [
        "Mean [95% CI] over seeds. Prefix AUROC: the max score of each episode's first t "
        "steps (a success solved before t keeps its full max; "
        f"{_shorter(seeds)}). TPR at 5% FPR reads the ROC curve of the episode's peak score "
        "on the test episodes themselves (an operating point to compare scores, not a "
        "deployable rule). Late alarms: count per seed.",
        "",
    ]
    lines += _no_return_lines(seeds)
    lines += _comparisons(seeds)
    return lines


def _score_row(m: str, seeds: list[Record]) -> list[str]:
    es = [(r, _est(r, m)) for r in seeds if _est(r, m)]
    pa = [e.get("prefix_auroc", {}) for _, e in es]
    return [
        m,
        fmt_seeds(seed_of(r) for r, _ in es),
        *[_ci(p.get(str(t)) for p in pa) for t in (5, 10, 15, 20)],
        _ci(e.get("auroc_peak") for _, e in es),
        _ci(e.get("tpr_at_fpr") for _, e in es),
    ]


def _shorter(seeds: list[Record]) -> str:
    """How many test episodes ended before each prefix length, summed over seeds."""
    tot: dict[str, int] = {}
    n = 0
    for r in seeds:
        e = next(iter(r["metrics"]["estimators"].values()), {})
        for t, k in (e.get("prefix_shorter") or {}).items():
            tot[t] = tot.get(t, 0) + int(k)
        n += int(r["metrics"].get("n_episodes", 0))
    if not tot:
        return "episodes shorter than t: not recorded"
    parts = ", ".join(f"t={t}: {k}" for t, k in tot.items())
    return f"episodes shorter than t, of {n}: {parts}"


def _no_return_lines(seeds: list[Record]) -> list[str]:
    nr = [r["metrics"].get("no_return") or {} for r in seeds]
    failed = sum(int(x.get("failed", 0)) for x in nr)
    if not failed:
        return ["No failed test episodes: no point of no return to measure.", ""]
    mean = mean_ci_of(_num(x.get("mean_step")) for x in nr)
    full = mean_ci_of(_num(x.get("recoverable_with_full_budget")) for x in nr)
    checked = sum(int(x.get("monotone_checked_episodes", 0)) for x in nr)
    viol = sum(int(x.get("monotone_violations", 0)) for x in nr)
    mism = sum(int(x.get("replay_mismatches", 0)) for x in nr)
    caveat = (
        " Where it breaks, the expert's outcome flips back and forth along the episode, and "
        "the bisection's point is one such flip, not necessarily the last: read lead times "
        "and late alarms of this task as approximate."
        if viol
        else ""
    )
    return [
        f"Points of no return: {failed} failed test episodes over {len(seeds)} seed(s); mean "
        f"step {fmt_ci(mean, 1)}. From {fmt_ci(full, 2)} of these points the expert, given a "
        "full fresh budget instead of the steps left, would still solve the task: there the "
        "episode is lost to time, not to an unrecoverable state. The bisection assumes that "
        f"an episode once lost stays lost; probing every step of {checked} failed episode(s) "
        f"found {viol} step(s) that break it. Replayed states that differed from the "
        f"recorded ones: {mism}.{caveat}",
        "",
    ]


def _comparisons(seeds: list[Record]) -> list[str]:
    """The DAE (with and without imagined rollouts) against each other estimator, paired on
    seed: balanced accuracy at ``success_max`` alpha = 0.05, and AUROC of the 10-step
    prefix."""
    out = []
    for dae in ("dae_T0", "dae_T5"):
        for other in ("time_only", "rnd", "ensemble", "mc_dropout"):
            for label, get in (
                (
                    "balanced accuracy (`success_max`, alpha=0.05)",
                    lambda r, m: _num(
                        (_rule(r, m, "success_max@0.05") or {}).get("balanced_accuracy")
                    ),
                ),
                (
                    "10-step prefix AUROC",
                    lambda r, m: _num(_est(r, m).get("prefix_auroc", {}).get("10")),
                ),
            ):
                pairs = [
                    (a, b)
                    for r in seeds
                    if (a := get(r, dae)) is not None and (b := get(r, other)) is not None
                ]
                if len(pairs) < 2:
                    continue
                pc = compare_paired([a for a, _ in pairs], [b for _, b in pairs])
                out.append(
                    f"- {label}, `{dae}` against `{other}`, paired on seed: "
                    f"{verdict(dae, other, pc)}."
                )
    if not out:
        return ["Paired comparisons need at least 2 seeds.", ""]
    return [*out, ""]


def mean_of_rule(recs: list[Record], method: str, key: str, field: str) -> MeanCI | None:
    """Mean and interval over seeds of one rule's ``field`` (for the README and tests)."""
    return mean_ci_of(
        _num((_rule(r, method, key) or {}).get(field)) for r in by_seed(recs).values()
    )


__all__ = [
    "INTRO",
    "PROTOCOL_METHODS",
    "PROTOCOL_RULE_KEYS",
    "mean_of_rule",
    "protocol_records",
    "task_lines",
]
