"""The report: our measured results beside the paper's, as Markdown tables and PNG figures.

:func:`write_report` reads the runner's records (:func:`aril.runner.load_records`) and writes
``report.md`` and ``figures/*.png``. It copes with any subset of experiments, tasks, methods
and seeds, says what is missing, and never fails on an empty or partial directory: a record
that lacks what a table needs is left out of that table and listed under "Notes".

Record schemas it reads (``record["job"]`` has experiment, task, method, seed, params;
``record["metrics"]``):

- ``table1``: methods ``pl``, ``al_dae``, ``al_rollout5``; ``test_success``, ``n_demos``,
  ``active_demos``, ``expert_steps``, ``instances_tried``, ``no_alarm_instances``,
  ``cap_hits``, ``fallback_demos``, ``failed_expert_demos``, ``takeover_steps``,
  ``thresholds``.
- ``gamma_sweep``: methods like ``gamma0.25`` and ``gamma0.25_rollout5``; ``gamma``,
  ``test_success``.
- ``failure_prediction``: methods ``dae_T<k>``, ``mc_dropout``, ``ensemble``; ``estimator``,
  ``horizon``, ``n_episodes``, ``failure_rate``, ``auroc``, ``rules`` (``multiple``,
  ``quantile`` and ``quantile_episode``, each with the confusion counts, precision, recall,
  f1, ...), ``traces``.
- ``manual_al``: methods ``pl``, ``manual_al`` (initial-state scoring) and
  ``manual_al_rollout<T>`` (rollout scoring); ``test_success``, ``expert_steps``,
  ``proposals``, ``rejected``, ``cap_hits``.

Comparisons pair two methods on (task, seed): AL and PL of one seed share their first
demonstrations, network initialisation and test set, so the per-seed difference is the
quantity of interest, and the sign test over seeds is the paper's Table 1 statistic.
"""

from __future__ import annotations

import io
import itertools
import math
import os
import re
import statistics
import warnings
from collections import Counter, defaultdict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from aril.metrics import MeanCI, PairedComparison, compare_paired, mean_ci, sign_test

EXPERIMENTS = ("table1", "gamma_sweep", "failure_prediction", "manual_al")
"""The experiments the report knows, in report order."""

TASKS = ("pick_and_place", "stack2")
"""Known tasks, in report order (others found in records are appended)."""

TASK_TITLES = {"pick_and_place": "Fetch 1-Cube pick and place", "stack2": "Fetch 2-Cubes Stack"}
"""Row names of the paper's Table 1."""

TABLE1_METHODS = {"al_dae": "Aut. AL-PL - No rollouts", "al_rollout5": "Aut. AL-PL - 5 steps"}
"""Columns of the paper's Table 1: the AL method each compares against PL."""

PAPER_TABLE1 = {
    "pick_and_place": {"al_dae": (22, 3, 25), "al_rollout5": (21, 4, 25)},
    "stack2": {"al_dae": (10, 2, 12), "al_rollout5": (10, 2, 12)},
}
"""The paper's Table 1: (AL wins, PL wins, seeds); the paper reports no ties."""

PAPER_GAMMA_SEEDS = 13
"""Figure 2 (left) averages over 13 experiments; the paper gives no numeric values."""

FP_METHODS = ("dae_T0", "dae_T1", "dae_T2", "dae_T5", "dae_T10", "mc_dropout", "ensemble")
"""Failure-prediction estimators, in report order."""

FP_RULES = ("multiple", "quantile", "quantile_episode")
"""Threshold rules of the failure-prediction records."""

PAPER_FP_F1 = {
    # Section 4.2: 1 cube "0.80 F1 ... on par with ... a dropout-based method" (the horizon
    # is not stated); 2 cubes "without using future rollouts, 0.56 ... compared to 0.50".
    "pick_and_place": {"dae_T0": "0.80 (horizon not stated)", "mc_dropout": "on par with DAE"},
    "stack2": {"dae_T0": "0.56", "mc_dropout": "0.50"},
}
"""The paper's failure-prediction F1, beside our ``multiple``-rule rows."""

PAPER_MANUAL = (33, 50)
"""Manual AL ahead of PL on 33 of 50 seeds (section 4.1); losses and ties are not given."""

ALPHA = 0.05
"""Significance level of the verdicts."""

_SECTION_FAILED = "This section could not be built"


# --- formatting ---------------------------------------------------------------------------------


def fmt_p(p: float | None) -> str:
    """A p-value with 3 significant digits, e.g. ``0.625`` or ``0.000157``."""
    return "n/a" if p is None else f"{p:.3g}"


def _num(x: float | None, nd: int) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{x:.{nd}f}"


def _g(x: float | None) -> str:
    return "?" if x is None else f"{x:g}"


def _ci(m: MeanCI | None, nd: int = 3) -> str:
    if m is None:
        return "n/a"
    if m.low is None:
        return f"{m.mean:.{nd}f} (n=1)"
    return f"{m.mean:.{nd}f} [{m.low:.{nd}f}, {m.high:.{nd}f}]"


def _mean_ci(values: Iterable[float | None]) -> MeanCI | None:
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    return mean_ci(v) if v else None


def fmt_seeds(seeds: Iterable[int]) -> str:
    """Seeds as compact ranges with their count, e.g. ``0-3, 7 (5 seeds)``."""
    s = sorted(set(int(x) for x in seeds))
    if not s:
        return "none"
    parts, start, prev = [], s[0], s[0]
    for x in [*s[1:], None]:
        if x is not None and x == prev + 1:
            prev = x
            continue
        parts.append(f"{start}" if start == prev else f"{start}-{prev}")
        if x is not None:
            start = prev = x
    return f"{', '.join(parts)} ({len(s)} seed{'s' if len(s) != 1 else ''})"


def _duration(seconds: float) -> str:
    if seconds < 60:
        return f"{seconds:.1f} s"
    m, s = divmod(round(seconds), 60)
    if m < 60:
        return f"{m} min {s:02d} s"
    h, m = divmod(m, 60)
    return f"{h} h {m:02d} min"


def _table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> list[str]:
    def cell(x: Any) -> str:
        return str(x).replace("|", "\\|").replace("\n", " ")

    out = [
        "| " + " | ".join(cell(h) for h in header) + " |",
        "|" + "|".join("---" for _ in header) + "|",
    ]
    out += ["| " + " | ".join(cell(x) for x in r) + " |" for r in rows]
    return out


def verdict(a: str, b: str, pc: PairedComparison) -> str:
    """One honest sentence on a paired comparison of ``a`` against ``b`` over seeds."""
    if pc.n == 0:
        return f"no seeds where both {a} and {b} have records"
    p = pc.p_value
    text = (
        f"{a} ahead on {pc.wins} of {pc.n} seeds, {b} ahead on {pc.losses}, "
        f"{pc.ties} tied; sign test p={fmt_p(p)}: "
    )
    if p < ALPHA:
        text += f"{a if pc.wins > pc.losses else b} significantly better"
    else:
        text += "no significant difference"
    non_ties = pc.wins + pc.losses
    if 2.0 ** (1 - non_ties) >= ALPHA:  # the smallest p-value the test could give
        text += (
            f" (with {non_ties} non-tied seeds the sign test cannot reach p<{ALPHA}; "
            "more seeds are needed)"
        )
    return text


# --- records --------------------------------------------------------------------------------


def _job(rec: dict[str, Any]) -> dict[str, Any]:
    return rec["job"]


def _seed(rec: dict[str, Any]) -> int:
    return int(rec["job"]["seed"])


def _n_demos(rec: dict[str, Any]) -> int | None:
    v = rec["metrics"].get("n_demos", rec["job"].get("params", {}).get("n_demos"))
    return int(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def _finished(rec: dict[str, Any]) -> str:
    return str(rec.get("finished_at", ""))


def _is_num(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


@dataclass
class _Context:
    """What the sections share: the records and the notes they add."""

    records: list[dict[str, Any]]
    notes: list[str] = field(default_factory=list)
    figures: dict[str, bytes] = field(default_factory=dict)

    def of(self, experiment: str) -> list[dict[str, Any]]:
        return [r for r in self.records if r["job"]["experiment"] == experiment]

    def usable(
        self, recs: list[dict[str, Any]], required: dict[str, Callable[[Any], bool]], what: str
    ) -> list[dict[str, Any]]:
        """The records whose metrics pass ``required``; the rest are noted and left out."""
        ok = []
        for r in recs:
            bad = [k for k, check in required.items() if not check(r["metrics"].get(k))]
            if bad:
                self.notes.append(
                    f"{r['job_id']} left out of {what}: metrics "
                    f"{', '.join(repr(b) for b in bad)} missing or invalid"
                )
            else:
                ok.append(r)
        return ok


def _valid_job(rec: dict[str, Any]) -> bool:
    j = rec.get("job")
    return (
        isinstance(j, dict)
        and all(isinstance(j.get(k), str) for k in ("experiment", "task", "method"))
        and isinstance(j.get("seed"), int)
        and isinstance(rec.get("metrics"), dict)
    )


def dedupe(records: list[dict[str, Any]]) -> tuple[list[dict[str, Any]], list[str]]:
    """Keep one record per (job id, N): the latest finished.

    Records of one job id with different params are different jobs when their N differs
    (e.g. PL at the two 2-cube budgets of Table 3); with the same N they are an old run at
    other settings, superseded by the newer one.

    Returns:
        The kept records and one note per superseded record.
    """
    groups: dict[tuple[str, int | None], list[dict[str, Any]]] = defaultdict(list)
    for r in records:
        groups[(r["job_id"], _n_demos(r))].append(r)
    kept, notes = [], []
    for (jid, _), rs in groups.items():
        rs.sort(key=_finished)
        kept.append(rs[-1])
        for old in rs[:-1]:
            notes.append(
                f"{jid}: record with params {old.get('params_hash')} superseded by "
                f"the newer {rs[-1].get('params_hash')}"
            )
    kept.sort(key=lambda r: (r["job_id"], r.get("params_hash", "")))
    return kept, notes


def _ordered(found: Iterable[str], known: Sequence[str]) -> list[str]:
    found = set(found)
    return [k for k in known if k in found] + sorted(found - set(known))


def _by_seed(recs: list[dict[str, Any]]) -> dict[int, dict[str, Any]]:
    out: dict[int, dict[str, Any]] = {}
    for r in sorted(recs, key=_finished):
        out[_seed(r)] = r
    return out


def _pair(
    a_recs: list[dict[str, Any]], b_recs: list[dict[str, Any]]
) -> list[tuple[int, dict[str, Any], dict[str, Any]]]:
    """Pair records on seed. Where B has several records for a seed (different N), take the
    one with A's N, else the closest N."""
    b_by_seed: dict[int, list[dict[str, Any]]] = defaultdict(list)
    for r in b_recs:
        b_by_seed[_seed(r)].append(r)
    pairs = []
    for seed, a in sorted(_by_seed(a_recs).items()):
        cands = b_by_seed.get(seed)
        if not cands:
            continue
        na = _n_demos(a)

        def distance(c: dict[str, Any], na: int | None = na) -> float:
            nc = _n_demos(c)
            if nc == na:
                return 0.0
            return abs(nc - na) if nc is not None and na is not None else math.inf

        # Newest first, so that among equally close candidates min() takes the newest.
        cands = sorted(cands, key=_finished, reverse=True)
        pairs.append((seed, a, min(cands, key=distance)))
    return pairs


def _variants(recs: list[dict[str, Any]]) -> dict[int | None, list[dict[str, Any]]]:
    """Records of one (task, method) grouped by N."""
    out: dict[int | None, list[dict[str, Any]]] = defaultdict(list)
    for r in recs:
        out[_n_demos(r)].append(r)
    return dict(out)


def _main_variant(recs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The N with the most records (the larger N on a tie): what a Table 1 cell uses."""
    v = _variants(recs)
    if not v:
        return []
    best = max(v, key=lambda n: (len(v[n]), -1 if n is None else n))
    return v[best]


def _n_label(recs: list[dict[str, Any]]) -> str:
    ns = sorted({n for n in (_n_demos(r) for r in recs) if n is not None})
    return "/".join(str(n) for n in ns) if ns else "n/a"


# --- figures --------------------------------------------------------------------------------


def _new_figure(ncols: int = 1, width: float = 5.0, height: float = 3.8):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    # The object-oriented API with an Agg canvas: no pyplot, no display, no global backend
    # switch in a process that imported aril.
    fig = Figure(figsize=(width * ncols, height), layout="constrained")
    FigureCanvasAgg(fig)
    axes = [fig.add_subplot(1, ncols, i + 1) for i in range(ncols)]
    return fig, axes


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    return buf.getvalue()


def _paired_scatter(
    title: str, xlabel: str, ylabel: str, series: dict[str, list[tuple[float, float]]]
) -> bytes:
    fig, (ax,) = _new_figure(width=4.6, height=4.2)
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
    return _png(fig)


# --- header -----------------------------------------------------------------------------------


def _header(ctx: _Context, source: str, n_loaded: int) -> list[str]:
    recs = ctx.records
    lines = [
        "# aril: results beside the paper",
        "",
        f"Records read from `{source}`: {n_loaded} valid record(s)"
        + (f", {len(recs)} after removing superseded ones." if len(recs) != n_loaded else "."),
        "",
    ]
    counts = Counter(r["job"]["experiment"] for r in recs)
    rows = []
    for exp in _ordered(counts, EXPERIMENTS):
        rs = ctx.of(exp)
        if not rs:
            rows.append([exp, 0, "-", "-", "no records"])
            continue
        rows.append(
            [
                exp,
                len(rs),
                ", ".join(_ordered({r["job"]["task"] for r in rs}, TASKS)),
                ", ".join(sorted({r["job"]["method"] for r in rs})),
                fmt_seeds(_seed(r) for r in rs),
            ]
        )
    for exp in EXPERIMENTS:
        if exp not in counts:
            rows.append([exp, 0, "-", "-", "**missing: no records**"])
    lines += [*_table(["experiment", "records", "tasks", "methods", "seeds"], rows), ""]
    lines += [
        "Intervals are 95% Student-t intervals over seeds (not clipped to [0, 1]; with few "
        "seeds they are wide). Comparisons pair methods on (task, seed).",
        "",
    ]
    if not recs:
        return lines

    presets = Counter(str(r["job"].get("params", {}).get("preset", "(not given)")) for r in recs)
    versions = Counter(str(r.get("aril_version", "(not given)")) for r in recs)
    hosts = Counter(str(r.get("host", "?")) for r in recs)
    backends = Counter(str(r.get("backend", "?")) for r in recs)

    def counted(c: Counter) -> str:
        return ", ".join(f"{k} ({v})" for k, v in sorted(c.items()))

    walls = [
        float(r["timings"]["runner_wall_s"])
        for r in recs
        if isinstance(r.get("timings"), dict) and _is_num(r["timings"].get("runner_wall_s"))
    ]
    lines += [
        f"- Preset(s) in the jobs' params: {counted(presets)}",
        f"- aril version(s): {counted(versions)}",
        f"- Host(s): {counted(hosts)}; backend(s): {counted(backends)}",
    ]
    if walls:
        per_exp = defaultdict(float)
        for r in recs:
            t = r.get("timings", {})
            if isinstance(t, dict) and _is_num(t.get("runner_wall_s")):
                per_exp[r["job"]["experiment"]] += float(t["runner_wall_s"])
        lines.append(
            f"- Compute time (sum of job wall times; parallel workers overlap): "
            f"{_duration(sum(walls))}; per job: mean {_duration(statistics.fmean(walls))}, "
            f"median {_duration(statistics.median(walls))}, max {_duration(max(walls))}"
        )
        lines.append(
            "- Per experiment: "
            + ", ".join(f"{e} {_duration(per_exp[e])}" for e in _ordered(per_exp, EXPERIMENTS))
        )
    else:
        lines.append("- Wall time: no timings in the records")
    return [*lines, ""]


# --- Table 1 --------------------------------------------------------------------------------


def _alarm_takeovers(rec: dict[str, Any]) -> list[float] | None:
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


def _takeover_step0(rec: dict[str, Any]) -> float | None:
    steps = _alarm_takeovers(rec)
    return None if steps is None else sum(1 for s in steps if s == 0) / len(steps)


def _mean_takeover(rec: dict[str, Any]) -> float | None:
    steps = _alarm_takeovers(rec)
    return None if steps is None else statistics.fmean(steps)


def _metric(rec: dict[str, Any], key: str) -> float | None:
    v = rec["metrics"].get(key)
    return float(v) if _is_num(v) else None


def _section_table1(ctx: _Context) -> list[str]:
    recs = ctx.usable(ctx.of("table1"), {"test_success": _is_num}, "Table 1")
    lines = ["## Table 1: autonomous active learning (AL) against passive learning (PL)", ""]
    if not recs:
        return [*lines, "No `table1` records.", ""]
    tasks = _ordered({r["job"]["task"] for r in recs}, TASKS)
    by_tm: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    for r in recs:
        by_tm[(r["job"]["task"], r["job"]["method"])].append(r)

    # Main table in the paper's layout.
    cells: dict[tuple[str, str], tuple[PairedComparison, list] | None] = {}
    for task in tasks:
        pl = by_tm.get((task, "pl"), [])
        for m in TABLE1_METHODS:
            al = _main_variant(by_tm.get((task, m), []))
            pairs = _pair(al, pl) if al and pl else []
            cells[(task, m)] = (
                None
                if not pairs
                else (
                    compare_paired(
                        [_metric(a, "test_success") for _, a, _ in pairs],
                        [_metric(b, "test_success") for _, _, b in pairs],
                    ),
                    pairs,
                )
            )

    header = ["Task"]
    for title in TABLE1_METHODS.values():
        header += [f"{title}: ours", "paper", "p (ours)", "p (paper)"]
    rows = []
    for task in tasks:
        row = [TASK_TITLES.get(task, task)]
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
    lines += [*_table(header, rows), ""]

    for task in tasks:
        for m, title in TABLE1_METHODS.items():
            c = cells[(task, m)]
            paper = PAPER_TABLE1.get(task, {}).get(m)
            paper_txt = (
                f" Paper: {paper[0]}-{paper[1]} over {paper[2]} seeds, "
                f"p={fmt_p(sign_test(paper[0], paper[1]))}."
                if paper
                else ""
            )
            if c is None:
                lines.append(
                    f"- {task}, {title}: no paired seeds (needs both `pl` and `{m}` "
                    f"records of one seed).{paper_txt}"
                )
                continue
            pc, pairs = c
            n_al = sorted({_n_demos(a) for _, a, _ in pairs}, key=str)
            n_pl = sorted({_n_demos(b) for _, _, b in pairs}, key=str)
            n_txt = f"N: AL {'/'.join(map(str, n_al))}, PL {'/'.join(map(str, n_pl))}"
            if n_al != n_pl:
                n_txt += " (different budgets; pairs as recorded)"
            lines.append(
                f"- {task}, {title}: {verdict('AL', 'PL', pc)}. Paired seeds: "
                f"{fmt_seeds(s for s, _, _ in pairs)}; {n_txt}.{paper_txt}"
            )
    lines.append("")

    for task in tasks:
        lines += _table1_detail(ctx, task, by_tm)
    return lines


def _table1_detail(
    ctx: _Context, task: str, by_tm: dict[tuple[str, str], list[dict[str, Any]]]
) -> list[str]:
    lines = [f"### {TASK_TITLES.get(task, task)} (`{task}`): detail", ""]
    methods = _ordered({m for (t, m) in by_tm if t == task}, ("pl", *TABLE1_METHODS))
    missing = [m for m in ("pl", *TABLE1_METHODS) if m not in methods]
    all_seeds = {_seed(r) for m in methods for r in by_tm[(task, m)]}
    if missing:
        lines.append(f"Missing methods: {', '.join(missing)}.")
    for m in methods:
        lack = all_seeds - {_seed(r) for r in by_tm[(task, m)]}
        if lack:
            lines.append(f"`{m}` has no record for seeds {fmt_seeds(lack)}.")
    pl = by_tm.get((task, "pl"), [])
    rows = []
    per_seed_cols: list[tuple[str, dict[int, dict[str, Any]]]] = []
    for m in methods:
        variants = _variants(by_tm[(task, m)])
        for n in sorted(variants, key=lambda x: -1 if x is None else x):
            rs = variants[n]
            label = m if len(variants) == 1 else f"{m} (N={n})"
            per_seed_cols.append((label, _by_seed(rs)))
            if m != "pl" and pl:
                pairs = _pair(rs, pl)
                pc = compare_paired(
                    [_metric(a, "test_success") for _, a, _ in pairs],
                    [_metric(b, "test_success") for _, _, b in pairs],
                )
                vs = (pc.cell, fmt_p(pc.p_value)) if pairs else ("n/a", "n/a")
            else:
                vs = ("-", "-")
            rows.append(
                [
                    label,
                    "n/a" if n is None else n,
                    fmt_seeds(_seed(r) for r in rs),
                    _ci(_mean_ci(_metric(r, "test_success") for r in rs)),
                    *vs,
                    _num(_mean(_metric(r, "expert_steps") for r in rs), 0),
                    _num(_mean(_metric(r, "instances_tried") for r in rs), 1),
                    _num(_mean(_metric(r, "no_alarm_instances") for r in rs), 1),
                    _num(_mean(_metric(r, "cap_hits") for r in rs), 2),
                    _num(_mean(_metric(r, "failed_expert_demos") for r in rs), 2),
                    _num(_mean(_metric(r, "active_demos") for r in rs), 1),
                    _num(_mean(_metric(r, "fallback_demos") for r in rs), 1),
                    _num(_mean(_takeover_step0(r) for r in rs), 2),
                    _num(_mean(_mean_takeover(r) for r in rs), 1),
                ]
            )
    lines += (
        ([""] if lines[-1] else [])
        + _table(
            [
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
            ],
            rows,
        )
        + [""]
    )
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
                _num(_metric(col[s], "test_success"), 3) if s in col else "-"
                for _, col in per_seed_cols
            ],
        ]
        for s in seeds
    ]
    lines += ["<details><summary>Per-seed test success</summary>", ""]
    lines += _table(["seed", *[label for label, _ in per_seed_cols]], rows)
    lines += ["", "</details>", ""]

    series = {}
    for m in TABLE1_METHODS:
        al = _main_variant(by_tm.get((task, m), []))
        series[m] = [
            (_metric(b, "test_success"), _metric(a, "test_success"))
            for _, a, b in (_pair(al, pl) if al and pl else [])
        ]
    if any(series.values()):
        name = f"table1_{task}.png"
        ctx.figures[name] = _paired_scatter(
            f"Table 1, {task}: AL vs PL per seed",
            "PL test success",
            "AL test success (same seed)",
            series,
        )
        lines += [f"![AL vs PL per seed, {task}](figures/{name})", ""]
    return lines


def _mean(values: Iterable[float | None]) -> float | None:
    v = [x for x in values if x is not None]
    return statistics.fmean(v) if v else None


# --- gamma sweep ----------------------------------------------------------------------------


def _gamma_variant(rec: dict[str, Any]) -> str:
    """Which sweep a record belongs to: its estimator's rollout horizon and multiple."""
    params = rec["job"].get("params") or {}
    h = rec["metrics"].get("horizon", params.get("horizon", 0))
    k = params.get("k")
    name = "no rollouts" if not h else f"{h}-step rollouts"
    return f"{name} (k={_g(k)})" if _is_num(k) else name


def _section_gamma(ctx: _Context) -> list[str]:
    recs = ctx.usable(
        ctx.of("gamma_sweep"), {"test_success": _is_num, "gamma": _is_num}, "the gamma sweep"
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
    for task in _ordered({r["job"]["task"] for r in recs}, TASKS):
        series: dict[str, tuple[dict[float, dict[int, float]], list[MeanCI]]] = {}
        for variant in sorted({_gamma_variant(r) for r in recs if r["job"]["task"] == task}):
            rs = [r for r in recs if r["job"]["task"] == task and _gamma_variant(r) == variant]
            by_gamma: dict[float, dict[int, float]] = defaultdict(dict)
            for r in sorted(rs, key=_finished):
                g, seed = float(r["metrics"]["gamma"]), _seed(r)
                by_gamma[g][seed] = float(r["metrics"]["test_success"])
            cis = [mean_ci(list(by_gamma[g].values())) for g in sorted(by_gamma)]
            series[variant] = (by_gamma, cis)
            lines += [f"### `{task}`, AL with {variant}", ""]
            lines += _gamma_table(by_gamma, cis)
        name = f"gamma_sweep_{task}.png"
        ctx.figures[name] = _gamma_figure(task, series)
        lines += [f"![test success vs gamma, {task}](figures/{name})", ""]
    return lines


def _gamma_table(by_gamma: dict[float, dict[int, float]], cis: list[MeanCI]) -> list[str]:
    gammas = sorted(by_gamma)
    all_seeds = set().union(*(set(v) for v in by_gamma.values()))
    rows = []
    for g, ci in zip(gammas, cis, strict=True):
        missing = all_seeds - set(by_gamma[g])
        rows.append(
            [
                f"{g:g}",
                fmt_seeds(by_gamma[g]),
                _ci(ci),
                f"{min(by_gamma[g].values()):.3f}",
                f"{max(by_gamma[g].values()):.3f}",
                fmt_seeds(missing) if missing else "-",
            ]
        )
    lines = [
        *_table(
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


def _gamma_figure(
    task: str, series: dict[str, tuple[dict[float, dict[int, float]], list[MeanCI]]]
) -> bytes:
    fig, (ax,) = _new_figure()
    n_seeds = 0
    for i, (variant, (by_gamma, cis)) in enumerate(series.items()):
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
            label=f"AL with {variant}: mean, 95% CI",
        )
    ax.plot([], [], color="0.5", lw=0.5, alpha=0.5, label="one seed")
    ax.set_xlabel("gamma (fraction of active demonstrations)")
    ax.set_ylabel("test success")
    ax.set_title(f"{task}: test success vs gamma ({n_seeds} seeds)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return _png(fig)


# --- failure prediction -----------------------------------------------------------------------


def _horizon(rec: dict[str, Any]) -> int | None:
    h = rec["metrics"].get("horizon")
    if isinstance(h, int) and not isinstance(h, bool):
        return h
    m = re.fullmatch(r"dae_T(\d+)", rec["job"]["method"])
    return int(m.group(1)) if m else None


def _rule_value(rec: dict[str, Any], rule: str, key: str) -> float | None:
    v = rec["metrics"]["rules"].get(rule, {}).get(key)
    return float(v) if _is_num(v) else None


def _valid_rules(x: Any) -> bool:
    return isinstance(x, dict) and any(isinstance(x.get(r), dict) for r in FP_RULES)


def _section_failure(ctx: _Context) -> list[str]:
    recs = ctx.usable(ctx.of("failure_prediction"), {"rules": _valid_rules}, "failure prediction")
    lines = [
        "## Section 4.2 and Figure 2 (right): unsupervised failure prediction",
        "",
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
        "it is no better than the trivial predictor.",
        "",
    ]
    if not recs:
        return [*lines, "No `failure_prediction` records.", ""]
    for task in _ordered({r["job"]["task"] for r in recs}, TASKS):
        rs = [r for r in recs if r["job"]["task"] == task]
        by_m: dict[str, list[dict[str, Any]]] = defaultdict(list)
        for r in rs:
            by_m[r["job"]["method"]].append(r)
        methods = _ordered(by_m, FP_METHODS)
        lines += [f"### `{task}`", ""]
        missing = [m for m in FP_METHODS if m not in by_m]
        if missing:
            lines += [f"Missing estimators: {', '.join(missing)}.", ""]
        rows = []
        for m in methods:
            mrs = list(_by_seed(by_m[m]).values())
            for rule in FP_RULES:
                have = [r for r in mrs if isinstance(r["metrics"]["rules"].get(rule), dict)]
                if not have:
                    continue
                param = "k" if rule == "multiple" else "alpha"
                params = sorted({_rule_value(r, rule, param) for r in have}, key=str)
                paper = PAPER_FP_F1.get(task, {}).get(m, "") if rule == "multiple" else ""
                rows.append(
                    [
                        m,
                        f"{rule} ({param}={'/'.join(_g(p) for p in params)})",
                        fmt_seeds(_seed(r) for r in have),
                        _ci(_mean_ci(_rule_value(r, rule, "precision") for r in have), 2),
                        _ci(_mean_ci(_rule_value(r, rule, "recall") for r in have), 2),
                        _ci(_mean_ci(_rule_value(r, rule, "f1") for r in have), 2),
                        _ci(_mean_ci(_rule_value(r, rule, "always_failure_f1") for r in have), 2),
                        _ci(_mean_ci(_metric(r, "auroc") for r in have), 2),
                        _ci(_mean_ci(_rule_value(r, rule, "mean_steps_to_alarm") for r in have), 1),
                        _ci(_mean_ci(_rule_value(r, rule, "alarm_rate") for r in have), 2),
                        _ci(_mean_ci(_metric(r, "failure_rate") for r in have), 2),
                        paper or "-",
                    ]
                )
        lines += [
            *_table(
                [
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
                ],
                rows,
            ),
            "",
        ]
        lines += [
            "Mean [95% CI] over seeds; AUROC and steps to alarm average the seeds where "
            "they are defined.",
            "",
        ]
        lines += _failure_text(task, by_m)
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


def _failure_text(task: str, by_m: dict[str, list[dict[str, Any]]]) -> list[str]:
    out = []
    dae = list(_by_seed(by_m.get("dae_T0", [])).values())
    f1 = _mean_ci(_rule_value(r, "multiple", "f1") for r in dae)
    base = _mean_ci(_rule_value(r, "multiple", "always_failure_f1") for r in dae)
    paper = {"pick_and_place": 0.80, "stack2": 0.56}.get(task)
    if f1 is not None:
        txt = f"- DAE without rollouts (`dae_T0`, `multiple` rule): F1 {_ci(f1, 2)}"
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
                for s, a, b in _pair(by_m.get("dae_T0", []), by_m.get(base_m, []))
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
    else:
        out.append(
            "- No `dae_T0` records with the `multiple` rule: nothing to set beside the paper's F1."
        )
    return [*out, ""]


def _horizon_figure(task: str, by_m: dict[str, list[dict[str, Any]]]) -> bytes | None:
    dae = {m: rs for m, rs in by_m.items() if _horizon(rs[0]) is not None and m.startswith("dae")}
    refs = {m: by_m[m] for m in ("mc_dropout", "ensemble") if m in by_m}
    if not dae and not refs:
        return None
    fig, axes = _new_figure(ncols=2, width=4.8)
    panels = (
        ("f1", "F1 (failure positive)", 2),
        ("mean_steps_to_alarm", "real steps before the alarm", 1),
    )
    styles = {"multiple": "-", "quantile": "--", "quantile_episode": ":"}
    colors = {"multiple": "C0", "quantile": "C1", "quantile_episode": "C4"}
    shifts = {"multiple": -0.1, "quantile": 0.0, "quantile_episode": 0.1}
    ref_colors = {"mc_dropout": "C2", "ensemble": "C3"}
    for ax, (key, label, _) in zip(axes, panels, strict=True):
        for rule, ls in styles.items():
            pts = []
            for rs in dae.values():
                ci = _mean_ci(
                    _rule_value(r, rule, key)
                    for r in _by_seed(rs).values()
                    if isinstance(r["metrics"]["rules"].get(rule), dict)
                )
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
                ci = _mean_ci(
                    _rule_value(r, rule, key)
                    for r in _by_seed(rs).values()
                    if isinstance(r["metrics"]["rules"].get(rule), dict)
                )
                if ci is not None:
                    ax.axhline(ci.mean, color=ref_colors[m], ls=ls, lw=1.2, label=f"{m}, {rule}")
        ax.set_xlabel("rollout horizon T (imagined steps)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_title(f"{task}: failure-prediction F1", fontsize=10)
    axes[1].set_title(f"{task}: steps to alarm (failed episodes)", fontsize=10)
    axes[0].legend(fontsize=7)
    return _png(fig)


def _traces_figure(task: str, by_m: dict[str, list[dict[str, Any]]]) -> bytes | None:
    chosen = []
    for m in _ordered(by_m, ("dae_T0", "dae_T5", "mc_dropout", "ensemble")):
        recs = sorted(by_m[m], key=_seed)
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
    fig, axes = _new_figure(ncols=len(chosen), width=4.2)
    for ax, (m, rec) in zip(axes, chosen, strict=True):
        for tr in rec["metrics"]["traces"][:4]:
            u = [float(x) for x in tr.get("uncertainty", []) if _is_num(x)]
            if not u:
                continue
            color = "C2" if tr.get("success") else "C3"
            ax.plot(range(len(u)), u, color=color, lw=1.1, alpha=0.85)
            if _is_num(tr.get("threshold")):
                ax.axhline(float(tr["threshold"]), color="0.3", ls="--", lw=0.8)
            a = tr.get("alarm_step")
            if isinstance(a, int) and 0 <= a < len(u):
                ax.plot([a], [u[a]], marker="X", ms=9, color=color, mec="k", mew=0.6)
        ax.set_title(f"{m}, seed {_seed(rec)}", fontsize=10)
        ax.set_xlabel("control step")
        ax.set_ylabel("uncertainty")
        ax.grid(alpha=0.3)
    from matplotlib.lines import Line2D

    axes[0].legend(
        handles=[
            Line2D([], [], color="C2", label="episode succeeded"),
            Line2D([], [], color="C3", label="episode failed"),
            Line2D([], [], color="0.3", ls="--", label="threshold"),
            Line2D([], [], color="w", marker="X", mec="k", mfc="0.5", ms=9, label="first alarm"),
        ],
        fontsize=7,
    )
    return _png(fig)


# --- manual AL ------------------------------------------------------------------------------


def _section_manual(ctx: _Context) -> list[str]:
    recs = ctx.usable(ctx.of("manual_al"), {"test_success": _is_num}, "manual AL")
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
    for task in _ordered({r["job"]["task"] for r in recs}, TASKS):
        rs = [r for r in recs if r["job"]["task"] == task]
        pl = [r for r in rs if r["job"]["method"] == "pl"]
        methods = {r["job"]["method"] for r in rs}
        variants = _ordered(methods - {"pl"}, ("manual_al",))
        lines += [f"### `{task}`", ""]
        missing = [m for m in ("pl", "manual_al") if m not in methods]
        if missing:
            lines += [f"Missing methods: {', '.join(missing)}.", ""]
        rows, verdicts, series = [], [], {}
        for v in variants:
            al = [r for r in rs if r["job"]["method"] == v]
            pairs = _pair(al, pl) if al and pl else []
            pc = compare_paired(
                [_metric(a, "test_success") for _, a, _ in pairs],
                [_metric(b, "test_success") for _, _, b in pairs],
            )
            rows.append(
                [
                    f"ours: {_manual_label(v)}",
                    pc.cell if pairs else "no paired seeds",
                    fmt_seeds(s for s, _, _ in pairs),
                    fmt_p(pc.p_value) if pairs else "n/a",
                ]
            )
            if pairs:
                verdicts.append(
                    f"- Manual AL ({_manual_label(v)}) against PL: "
                    f"{verdict('manual AL', 'PL', pc)}."
                )
                series[v] = [
                    (_metric(b, "test_success"), _metric(a, "test_success")) for _, a, b in pairs
                ]
        rows.append(["paper", f"{wins} of {n} ahead", f"{n}", f"<= {fmt_p(paper_p)}"])
        lines += [*_table(["", "manual AL vs PL: W-L (T)", "seeds", "sign-test p"], rows), ""]
        if verdicts:
            lines += [*verdicts, ""]
        rows = []
        for m in _ordered(methods, ("pl", "manual_al")):
            mrs = list(_by_seed([r for r in rs if r["job"]["method"] == m]).values())
            rows.append(
                [
                    m,
                    _n_label(mrs),
                    fmt_seeds(_seed(r) for r in mrs),
                    _ci(_mean_ci(_metric(r, "test_success") for r in mrs)),
                    _num(_mean(_metric(r, "expert_steps") for r in mrs), 0),
                    _num(_mean(_metric(r, "proposals") for r in mrs), 1),
                    _num(_mean(_metric(r, "rejected") for r in mrs), 1),
                    _num(_mean(_metric(r, "cap_hits") for r in mrs), 2),
                ]
            )
        lines += [
            *_table(
                [
                    "method",
                    "N",
                    "seeds",
                    "test success, mean [95% CI]",
                    "expert steps",
                    "proposals",
                    "rejected",
                    "cap hits",
                ],
                rows,
            ),
            "",
            '"Cap hits": demonstrations for which every proposal up to the cap was rejected, '
            "so that the most uncertain of them was accepted.",
            "",
        ]
        if series:
            name = f"manual_al_{task}.png"
            ctx.figures[name] = _paired_scatter(
                f"manual AL vs PL per seed, {task}",
                "PL test success",
                "manual AL test success (same seed)",
                series,
            )
            lines += [f"![manual AL vs PL per seed, {task}](figures/{name})", ""]
    return lines


def _manual_label(method: str) -> str:
    """How a manual-AL method scores a proposal."""
    if method == "manual_al":
        return "initial state"
    if method.startswith("manual_al_rollout"):
        return f"{method.removeprefix('manual_al_rollout')}-step rollout"
    return method


# --- the whole report -------------------------------------------------------------------------

_SECTIONS: dict[str, Callable[[_Context], list[str]]] = {
    "table1": _section_table1,
    "gamma_sweep": _section_gamma,
    "failure_prediction": _section_failure,
    "manual_al": _section_manual,
}


def expand_failure_records(records: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Split each failure-prediction record that holds every estimator (method ``all``, as
    :mod:`aril.experiments` writes them: one job runs the episodes once and scores them with
    every estimator) into one record per estimator, the form the tables read."""
    out: list[dict[str, Any]] = []
    for r in records:
        job = r.get("job") if isinstance(r, dict) else None
        ests = (r.get("metrics") or {}).get("estimators") if isinstance(job, dict) else None
        if job and job.get("experiment") == "failure_prediction" and isinstance(ests, dict):
            for method, metrics in ests.items():
                out.append(
                    {
                        **r,
                        "job": {**job, "method": method},
                        "job_id": f"{r.get('job_id', '?')}:{method}",
                        "metrics": metrics,
                    }
                )
        else:
            out.append(r)
    return out


def build_report(
    records: Sequence[dict[str, Any]], source: str = "records", notes: Sequence[str] = ()
) -> tuple[str, dict[str, bytes]]:
    """The report's Markdown and its figures from a list of records.

    Args:
        records: Records as :func:`aril.runner.load_records` returns them.
        source: Where they came from, for the header.
        notes: Problems met while loading (e.g. corrupt files), listed under "Notes".

    Returns:
        The Markdown text and ``{file name: PNG bytes}`` of the figures it references under
        ``figures/``.
    """
    records = expand_failure_records(records)
    valid = [r for r in records if _valid_job(r)]
    ctx_notes = list(notes) + [
        f"record {r.get('job_id', '?')} has no valid job fields: left out"
        for r in records
        if not _valid_job(r)
    ]
    kept, superseded = dedupe(valid)
    ctx = _Context(kept, ctx_notes + superseded)
    unknown = sorted({r["job"]["experiment"] for r in kept} - set(EXPERIMENTS))
    if unknown:
        ctx.notes.append(f"experiments this report does not know, left out: {', '.join(unknown)}")

    lines = _header(ctx, source, len(valid))
    if not kept:
        lines += [
            "**No records found**: nothing has been run into this directory yet, or "
            "every record was unreadable. Run the experiments first (e.g. `aril "
            "reproduce --preset quick --out DIR`).",
            "",
        ]
    else:
        for name, section in _SECTIONS.items():
            try:
                lines += section(ctx)
            except Exception as e:  # one broken section must not hide the others
                msg = f"{type(e).__name__}: {e}"
                warnings.warn(f"report section {name}: {msg}", RuntimeWarning, stacklevel=2)
                lines += [f"## {name}", "", f"**{_SECTION_FAILED}**: {msg}", ""]
    if ctx.notes:
        lines += ["## Notes", ""] + [f"- {n}" for n in ctx.notes] + [""]
    return "\n".join(lines).rstrip() + "\n", ctx.figures


def write_report(records_dir: str | os.PathLike, out_dir: str | os.PathLike | None = None) -> Path:
    """Read the records under ``records_dir`` and write ``report.md`` and ``figures/*.png``.

    Args:
        records_dir: A runner output directory (records under ``records_dir/records``).
        out_dir: Where to write; default ``records_dir``.

    Returns:
        The path of ``report.md``.

    Raises:
        FileNotFoundError: ``records_dir`` does not exist.
    """
    from aril.data import atomic_write_bytes
    from aril.runner import load_records

    src = Path(records_dir)
    if not src.is_dir():
        raise FileNotFoundError(f"no such directory: {src}")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        records = load_records(src)
    notes = [str(w.message) for w in caught]
    markdown, figures = build_report(records, source=str(src), notes=notes)
    out = Path(out_dir) if out_dir is not None else src
    for name, png in figures.items():
        atomic_write_bytes(out / "figures" / name, png)
    path = out / "report.md"
    atomic_write_bytes(path, markdown.encode())
    return path
