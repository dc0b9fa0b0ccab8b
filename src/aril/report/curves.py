"""The gate benchmark's learning curves (``aril curves``): success against labelled expert
steps per task, and the labelled steps each method needs to reach PL's success at 2N.

:func:`savings` is the measure. Per method, the mean over seeds of labelled expert steps and
of test success at each budget (N/2, N, 2N, and any budget below N/2 a task adds) make a
curve; the labelled steps at which it
first reaches PL's mean success at 2N are read off it, linearly between budgets
(:func:`steps_to`; the field's "demonstrations to reach a reference success"). Their ratio
to PL's is the share of PL's labelled steps the method needs. A curve already at the target
at its first budget reads that budget's steps (an upper bound: it cannot be read below the
first budget); one
that never gets there within 2N has none. Intervals: a seed bootstrap of :data:`BOOTSTRAP`
resamples, every method's seeds resampled together and PL's target with them; a resample
whose curve never reaches its target is counted (``unreached``) and left out of the
interval. Only the seeds on which every method of the task has every budget count.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from aril.experiments.curves import CONTROLS
from aril.experiments.inclusion import inclusion
from aril.experiments.metrics import PairedComparison, compare_paired, holm, sign_test
from aril.experiments.paired import Difference, paired_t_interval
from aril.report.figures import new_figure, png, series_color
from aril.report.fmt import fmt_diff, fmt_num, md_table
from aril.report.gates import DEFAULT
from aril.report.gates_across import heatmap
from aril.report.paper import task_title
from aril.report.records import Context
from aril.tasks import TASKS

EXPERIMENT = "curves"
"""The records' experiment (:mod:`aril.experiments.curves`)."""

METHODS = ("pl", "thrifty_rnd", "thrifty_ponr", "thrifty_dae", "hazard", "hazard_dae")
"""Report order of the methods (:data:`aril.experiments.curves.METHODS`; a test checks they
agree); a method not listed comes after them."""

BOOTSTRAP = 2000
"""Seed-bootstrap resamples of :func:`savings`."""


def steps_to(steps: Sequence[float], success: Sequence[float], target: float) -> float:
    """The labelled steps at which a curve (points in budget order) first reaches
    ``target``: linear between the last point below and the first at or above it; the first
    point's steps if it is already there; ``nan`` if it never gets there."""
    x, y = np.asarray(steps, dtype=np.float64), np.asarray(success, dtype=np.float64)
    for i in range(len(y)):
        if y[i] >= target:
            if i == 0:
                return float(x[0])
            f = (target - y[i - 1]) / (y[i] - y[i - 1])
            return float(x[i - 1] + f * (x[i] - x[i - 1]))
    return math.nan


@dataclass(frozen=True)
class Saving:
    """One method on one task: its curve and the labelled steps to PL's 2N success."""

    task: str
    method: str
    seeds: int
    budgets: tuple[int, ...]
    steps: tuple[float, ...]
    """Mean labelled steps at each budget."""
    success: tuple[float, ...]
    """Mean test success at each budget."""
    success_ci: tuple[tuple[float, float], ...]
    """Seed-bootstrap 95% interval of the mean success at each budget."""
    target: float
    """PL's mean success at 2N."""
    to_target: float
    """Labelled steps to reach :attr:`target` (``nan``: never within 2N)."""
    to_target_ci: tuple[float, float]
    ratio: float
    """:attr:`to_target` over PL's."""
    ratio_ci: tuple[float, float]
    unreached: float
    """Share of bootstrap resamples in which the curve never reached the target."""

    @property
    def n(self) -> int:
        """The task's N: half its last budget, 2N (a task may add budgets below N/2)."""
        return self.budgets[-1] // 2


def _curves(records: Sequence[dict[str, Any]]) -> dict[tuple[str, str], dict[int, dict[int, Any]]]:
    """(task, method) -> seed -> budget -> (labelled steps, success)."""
    out: dict[tuple[str, str], dict[int, dict[int, Any]]] = defaultdict(lambda: defaultdict(dict))
    for r in records:
        j = r["job"]
        if j["experiment"] != EXPERIMENT:
            continue
        p = r.get("config", {}).get("params") or j.get("params", {})
        m = r["metrics"]
        out[(j["task"], p["method"])][j["seed"]][int(p["n_demos"])] = (
            float(m["labelled_steps"]),
            float(m["test_success"]),
        )
    return out


def savings(records: Sequence[dict[str, Any]], seed: int = 0) -> list[Saving]:
    """Per task and method, :class:`Saving` on the seeds every method of the task has at
    every budget (see the module)."""
    curves = _curves(records)
    out: list[Saving] = []
    for task in sorted({t for t, _ in curves}):
        mine = {m: curves[(task, m)] for m in METHODS if (task, m) in curves}
        if "pl" not in mine:
            continue
        ns = sorted({n for c in mine.values() for per in c.values() for n in per})
        seeds = sorted(
            s
            for s in set.intersection(*(set(c) for c in mine.values()))
            if all(set(c[s]) >= set(ns) for c in mine.values())
        )
        if not seeds or len(ns) < 2:
            continue
        # arrays (methods, seeds, budgets, 2)
        data = np.array(
            [[[mine[m][s][n] for n in ns] for s in seeds] for m in mine], dtype=np.float64
        )
        rng = np.random.default_rng(seed)
        draws = rng.integers(len(seeds), size=(BOOTSTRAP, len(seeds)))
        names = list(mine)
        pl = names.index("pl")

        mean, to, ratio = _stats(data, np.arange(len(seeds)), pl)
        boot = [_stats(data, d, pl) for d in draws]
        b_succ = np.array([b[0][:, :, 1] for b in boot])  # (B, methods, budgets)
        b_to = np.array([b[1] for b in boot])
        b_ratio = np.array([b[2] for b in boot])
        for k, m in enumerate(names):
            out.append(
                Saving(
                    task, m, len(seeds), tuple(ns),
                    tuple(float(v) for v in mean[k, :, 0]),
                    tuple(float(v) for v in mean[k, :, 1]),
                    tuple(_pct(b_succ[:, k, i]) for i in range(len(ns))),
                    float(mean[pl, -1, 1]),
                    float(to[k]), _pct(b_to[:, k]), float(ratio[k]), _pct(b_ratio[:, k]),
                    float(np.mean(np.isnan(b_to[:, k]))),
                )
            )  # fmt: skip
    return out


def identical(records: Sequence[dict[str, Any]]) -> dict[str, list[tuple[str, ...]]]:
    """Per task, the groups of two or more methods whose curves are the same seed for seed:
    the same labelled steps and test success at every (seed, budget) both have (a gate whose
    extra signal never switched on runs as the gate it extends)."""
    curves = _curves(records)
    out: dict[str, list[tuple[str, ...]]] = {}
    for task in sorted({t for t, _ in curves}):
        groups: list[list[str]] = []
        for m in _ordered(m for t, m in curves if t == task):
            mine = _points(curves[(task, m)])
            for g in groups:
                theirs = _points(curves[(task, g[0])])
                common = mine.keys() & theirs.keys()
                if common and all(mine[k] == theirs[k] for k in common):
                    g.append(m)
                    break
            else:
                groups.append([m])
        same = [tuple(g) for g in groups if len(g) > 1]
        if same:
            out[task] = same
    return out


def _points(curve: dict[int, dict[int, Any]]) -> dict[tuple[int, int], Any]:
    """A method's curve as (seed, budget) -> (labelled steps, success)."""
    return {(s, n): v for s, per in curve.items() for n, v in per.items()}


def _stats(data: np.ndarray, idx: np.ndarray, pl: int) -> tuple[Any, Any, Any]:
    """Mean curves ``(methods, budgets, 2)`` over the seeds ``idx`` of ``data`` ``(methods,
    seeds, budgets, 2)``, each method's labelled steps to PL's (row ``pl``) success at the
    last budget, and their ratio to PL's."""
    mean = data[:, idx].mean(axis=1)
    target = mean[pl, -1, 1]
    to = np.array([steps_to(c[:, 0], c[:, 1], target) for c in mean])
    return mean, to, to / to[pl]


def _pct(v: np.ndarray) -> tuple[float, float]:
    """The 2.5 and 97.5 percentiles of the finite values (``nan`` if there are none)."""
    f = v[np.isfinite(v)]
    if not f.size:
        return (math.nan, math.nan)
    lo, hi = np.percentile(f, [2.5, 97.5])
    return (float(lo), float(hi))


BASELINES = ("pl", *CONTROLS)
"""What the gates are paired with at every budget: PL, the control matched to the default gate
(:data:`aril.experiments.curves.CONTROL_SOURCE`), and the control matched to ``thrifty_dae``
(:data:`aril.experiments.curves.CONTROLS`)."""

CONTROL_OF: dict[str, tuple[str, ...]] = {"hazard_dae": (CONTROLS["hazard_dae"],)}
"""The baselines paired with only the gate they are matched to. ``hazard_dae`` joined after
the first 466 jobs, so it is kept out of the other families: against PL and against
``hazard`` each task's gates, and their Holm corrections, are those of the first run. Its
ratio to PL is in the savings table."""

OWN_CONTROL = {source: control for control, source in CONTROLS.items()}
"""Each gate that has a control matched to it, and that control."""


@dataclass(frozen=True)
class Paired:
    """One gate against one baseline at one budget of one task, on the seeds both have."""

    task: str
    n: int
    gate: str
    base: str
    counts: PairedComparison
    diff: Difference
    """Mean paired difference in test success (gate - baseline) with a t-interval over seeds."""
    p: float
    holm_p: float
    """``p`` after Holm's correction over the task's gates at this budget against ``base``."""

    @property
    def beats(self) -> bool:
        """The gate wins more seeds and the corrected test clears (Holm p below 0.05)."""
        return self.counts.wins > self.counts.losses and self.holm_p < 0.05

    @property
    def loses(self) -> bool:
        """The baseline beats the gate: :attr:`beats` the other way round."""
        return self.counts.losses > self.counts.wins and self.holm_p < 0.05

    def cell(self) -> str:
        mark = "**" if self.beats else ""
        return (
            f"{mark}{self.counts.cell}{mark} {fmt_diff(self.diff)}, p={self.p:.3g}, "
            f"Holm p={self.holm_p:.3g}"
        )


def paired(records: Sequence[dict[str, Any]]) -> list[Paired]:
    """Every gate of every task against each of :data:`BASELINES` at every budget, on the
    seeds both have, Holm-corrected over the task's gates at that budget against that
    baseline. A baseline of :data:`CONTROL_OF` is paired with its own gate only, and is no
    gate of the other families."""
    curves = _curves(records)
    out: list[Paired] = []
    for task in sorted({t for t, _ in curves}):
        ns = sorted({n for (t, _), c in curves.items() if t == task for p in c.values() for n in p})
        for n in ns:
            for base in BASELINES:
                ref = curves.get((task, base), {})
                only = CONTROL_OF.get(base)
                found: dict[str, tuple[PairedComparison, Difference]] = {}
                for m in _ordered(m for t, m in curves if t == task):
                    if m in ("pl", base) or m in CONTROL_OF or (only and m not in only):
                        continue
                    mine = curves[(task, m)]
                    seeds = sorted(s for s in mine if n in mine[s] and s in ref and n in ref[s])
                    if seeds:
                        a = [mine[s][n][1] for s in seeds]
                        b = [ref[s][n][1] for s in seeds]
                        found[m] = (compare_paired(a, b), paired_t_interval(a, b))
                adjusted = holm([c.p_value for c, _ in found.values()])
                for (m, (c, d)), q in zip(found.items(), adjusted, strict=True):
                    out.append(Paired(task, n, m, base, c, d, c.p_value, q))
    return out


def _rank(method: str) -> tuple[int, str]:
    """The sort key of :data:`METHODS` order, any other method after them by name."""
    return (METHODS.index(method) if method in METHODS else len(METHODS), method)


def _ordered(methods: Any) -> list[str]:
    """``methods`` in :data:`METHODS` order, any other after them by name."""
    return sorted(set(methods), key=_rank)


def paired_rows(records: Sequence[dict[str, Any]]) -> list[list[str]]:
    """:func:`paired` as table rows: per task, budget and gate, its cell against each of
    :data:`BASELINES` (W-L (ties), the mean paired difference with its 95% interval, the
    sign test's p and the Holm p; bold where the gate beats the baseline)."""
    return _paired_rows(paired(records))


def _paired_rows(pairs: Sequence[Paired]) -> list[list[str]]:
    cells: dict[tuple[str, int, str], list[str]] = {}
    for c in pairs:
        row = cells.setdefault((c.task, c.n, c.gate), ["-"] * len(BASELINES))
        row[BASELINES.index(c.base)] = c.cell()
    keys = sorted(cells, key=lambda k: (k[0], k[1], _rank(k[2])))
    return [[t, str(n), m, *cells[(t, n, m)]] for t, n, m in keys]


GOAL_SEEDS = 8
"""The fewest seeds a task needs before :func:`goal` gives a verdict: the curves' paper
preset (:data:`aril.experiments.curves.DEFAULT_SIZES`), the fewest at which a gate can clear
Holm's correction."""

SAVES = 0.7
"""The goal's share of PL's labelled steps: a gate *saves demonstrations* on a task when its
ratio to PL (:attr:`Saving.ratio`) is at most this."""


@dataclass(frozen=True)
class Summary:
    """One gate across the included tasks it ran on (:func:`summary`)."""

    gate: str
    tasks: tuple[str, ...]
    saves: tuple[str, ...]
    """Tasks where its ratio to PL is at most :data:`SAVES`."""
    fewer: int
    """Tasks where its ratio is below 1 (fewer labelled steps than PL)."""
    more: int
    """Tasks where its ratio is above 1, or it never reached PL's 2N success."""
    beats_pl: tuple[str, ...]
    """Tasks where it beats PL at N (Holm-corrected, :class:`Paired`)."""
    beats_hazard: tuple[str, ...]
    """Tasks where it beats the hazard control at N (Holm-corrected)."""
    beats_own: tuple[str, ...] | None = None
    """Tasks where it beats the control matched to it (:data:`OWN_CONTROL`) at N
    (Holm-corrected); ``None`` for a gate with no control of its own."""
    seeds: int = 0
    """The fewest seeds any of its tasks has."""

    @property
    def task_p(self) -> float:
        """The task-level sign test of :attr:`fewer` against :attr:`more`."""
        return sign_test(self.fewer, self.more)


def summary(records: Sequence[dict[str, Any]]) -> list[Summary]:
    """Per gate, over the included tasks (:func:`aril.experiments.inclusion.inclusion`) with
    curves: where it saves demonstrations, and where it beats PL and the control at the
    task's N (the middle budget, the N chosen on validation; fixed before any run, so that
    three budgets do not give three chances)."""
    return _summary(savings(records), paired(records))


def _summary(saved: Sequence[Saving], pairs: Sequence[Paired]) -> list[Summary]:
    rows = [r for r in saved if inclusion(r.task)[0]]
    cmp = {(c.task, c.n, c.gate, c.base): c for c in pairs}
    out: list[Summary] = []
    for gate in _ordered(r.method for r in rows if r.method != "pl" and r.method not in CONTROL_OF):
        mine = [r for r in rows if r.method == gate]
        tasks = tuple(r.task for r in mine)
        ratios = {r.task: r.ratio for r in mine}
        beats = {
            base: tuple(
                r.task
                for r in mine
                if (c := cmp.get((r.task, r.n, gate, base))) is not None and c.beats
            )
            for base in BASELINES
        }
        out.append(
            Summary(
                gate,
                tasks,
                tuple(t for t in tasks if math.isfinite(ratios[t]) and ratios[t] <= SAVES),
                sum(1 for t in tasks if math.isfinite(ratios[t]) and ratios[t] < 1),
                sum(1 for t in tasks if not math.isfinite(ratios[t]) or ratios[t] > 1),
                beats["pl"],
                beats["hazard"],
                beats[OWN_CONTROL[gate]] if gate in OWN_CONTROL else None,
                min(r.seeds for r in mine),
            )
        )
    return out


def goal(
    rows: Sequence[Summary], default: str = DEFAULT, expected: Sequence[str] = ()
) -> str | None:
    """The benchmark's goal for the default gate, as one line: it saves demonstrations
    (ratio at most :data:`SAVES`) on at least three in four of the included tasks, and beats
    the hazard control at N on at least half of them, Holm-corrected; ``None`` if the
    default has no curves."""
    me = next((r for r in rows if r.gate == default), None)
    if me is None or not me.tasks:
        return None
    k = len(me.tasks)
    missing = [t for t in expected if t not in me.tasks]
    if missing:
        return (
            f"The goal's verdict waits for every included task: the default gate (`{default}`) "
            f"has curves on {k}, none yet on {', '.join(missing)}."
        )
    if me.seeds < GOAL_SEEDS:
        return (
            f"The goal's verdict needs {GOAL_SEEDS} seeds on every included task; the default "
            f"gate (`{default}`) has {me.seeds} on some of its {k}, so these records only show "
            "that the parts run."
        )
    need_save, need_beat = math.ceil(0.75 * k), math.ceil(0.5 * k)
    ok = len(me.saves) >= need_save and len(me.beats_hazard) >= need_beat
    return (
        f"**Goal {'met' if ok else 'not met'}.** The default gate (`{default}`) needs at most "
        f"{SAVES}x PL's labelled steps to reach PL's 2N success on {len(me.saves)} of {k} "
        f"included tasks (needed: {need_save}), and beats the hazard-matched control at N, "
        f"Holm-corrected, on {len(me.beats_hazard)} of {k} (needed: {need_beat})."
    )


def section(ctx: Context) -> list[str]:
    """The learning-curve table and the per-task panels (nothing without records)."""
    recs = ctx.of(EXPERIMENT)
    if not recs:
        return []
    rows = savings(recs)
    lines = [
        "## Demonstrations saved: learning curves",
        "",
        "`aril curves`: PL and the gates at N/2, N and 2N on the gate benchmark's tasks, on "
        "the same seeds (a budget a task adds below N/2 comes first in its success cell, "
        "named). Steps to PL@2N: the labelled expert steps at which the method's mean "
        "curve (over seeds) first reaches PL's mean test success at 2N, read linearly between "
        "budgets; ratio: that over PL's own (below 1: fewer labelled steps than PL). 95% "
        f"intervals: seed bootstrap ({BOOTSTRAP} resamples, methods resampled together); "
        "unreached: the share of resamples in which the curve never reached the target "
        "within 2N (left out of the interval). A curve at the target at its first budget "
        "reads that budget's steps, an upper bound.",
        "",
    ]
    table = []
    for r in rows:
        ok, _ = inclusion(r.task)
        table.append(
            [
                r.task + ("" if ok else " (not in the benchmark)"),
                r.method,
                r.seeds,
                _success(r),
                fmt_num(r.target, 3),
                _steps(r.to_target, r.to_target_ci),
                _ratio(r.ratio, r.ratio_ci),
                fmt_num(r.unreached, 2),
            ]
        )
    lines += md_table(
        [
            "task",
            "method",
            "seeds",
            "success at N/2 / N / 2N",
            "PL@2N",
            "steps to PL@2N [95%]",
            "ratio to PL [95%]",
            "unreached",
        ],
        table,
    )
    lines.append("")
    same = identical(recs)
    if same:
        lines += [
            "Identical seed for seed (labelled steps and test success on every seed and budget "
            "both ran): "
            + "; ".join(
                f"{' and '.join(f'`{m}`' for m in g)} on {task}"
                for task, groups in same.items()
                for g in groups
            )
            + ". An outcome gate (`thrifty_ponr`, `thrifty_risk`) runs as `thrifty_dae` until "
            "its classifier has seen a failure (`aril.gate.outcome`).",
            "",
        ]
    pairs = paired(recs)
    table_rows = _paired_rows(pairs)
    if table_rows:
        lines += [
            "Paired on seed at each budget: W-L (ties) against PL and against the "
            "hazard-matched controls, the mean paired difference in test success with its 95% "
            "t-interval over seeds, the sign test's p, and that p after Holm's correction "
            "over the task's gates at that budget against that baseline; bold where a gate "
            "wins and its Holm p is below 0.05. `hazard` is matched to the default and paired "
            "with every gate; `hazard_dae` is matched to `thrifty_dae` and paired with it "
            "alone.",
            "",
            *md_table(
                ["task", "N", "gate", *(f"against {_base_name(b)}" for b in BASELINES)],
                table_rows,
            ),
            "",
        ]
    across = _summary(rows, pairs)
    if across:
        lines += [
            "**Across the included tasks.** Saves: the ratio to PL is at most "
            f"{SAVES}. Fewer-more: tasks with a ratio below 1 against above 1 (or never "
            "reaching PL@2N), with the task-level sign test's p. Beats: wins more seeds at "
            "the task's N and clears Holm's correction, against PL, against the default's "
            "control, and against the control matched to the gate itself (where it has one).",
            "",
            *md_table(
                [
                    "gate",
                    "tasks",
                    "saves",
                    "fewer-more (p)",
                    "beats PL at N",
                    "beats hazard at N",
                    "beats its own control at N",
                ],
                [
                    [
                        r.gate,
                        len(r.tasks),
                        _tasks(r.saves),
                        f"{r.fewer}-{r.more} (p={r.task_p:.3g})",
                        _tasks(r.beats_pl),
                        _tasks(r.beats_hazard),
                        "no control" if r.beats_own is None else _tasks(r.beats_own),
                    ]
                    for r in across
                ],
            ),
            "",
        ]
        verdict = goal(across, expected=[t for t in TASKS if inclusion(t)[0]])
        if verdict:
            lines += [verdict, ""]
    if rows:
        ctx.figures["curves.png"] = _figure(rows)
        n_of = {r.task: r.n for r in rows}
        at_n = [c for c in pairs if c.base == "pl" and c.n == n_of.get(c.task)]
        if at_n:
            ctx.figures["curves_heatmap.png"] = _heatmap(at_n)
            lines += [
                "![gate x task: the mean paired gain over PL at N, marked where the "
                "Holm-corrected sign test clears](figures/curves_heatmap.png)",
                "",
            ]
        lines += ["![success against labelled expert steps](figures/curves.png)", ""]
    return lines


def _heatmap(at_n: Sequence[Paired]) -> bytes:
    """The gate x task heatmap of the paired gain over PL at each task's N, ``+`` where the
    gate beats PL after Holm's correction and ``-`` where PL beats it; tasks outside the
    benchmark are labelled so."""
    tasks = sorted({c.task for c in at_n})
    names = _ordered(c.gate for c in at_n)
    gains = {(c.task, c.gate): c.diff.mean for c in at_n}
    beats = {t: {c.gate for c in at_n if c.task == t and c.beats} for t in tasks}
    loses = {t: {c.gate for c in at_n if c.task == t and c.loses} for t in tasks}
    out = [t for t in tasks if not inclusion(t)[0]]
    return heatmap(gains, beats, loses, tasks, names, out)


def _success(r: Saving) -> str:
    """The mean success at N/2 / N / 2N; a budget below N/2 comes first, named, before a
    semicolon (``n20 0.150; 0.432 / 0.682 / 0.647``)."""
    k = max(0, len(r.budgets) - 3)
    main = " / ".join(fmt_num(v, 3) for v in r.success[k:])
    extra = ", ".join(
        f"n{n} {fmt_num(v, 3)}" for n, v in zip(r.budgets[:k], r.success[:k], strict=True)
    )
    return f"{extra}; {main}" if extra else main


def _tasks(tasks: Sequence[str]) -> str:
    """A count of tasks and their names: ``2 (rs_lift, mw_reach)``, ``0 (none)``."""
    return f"{len(tasks)} ({', '.join(tasks) or 'none'})"


def _base_name(base: str) -> str:
    """A baseline as a table header names it."""
    return "PL" if base == "pl" else base


def _steps(v: float, ci: tuple[float, float]) -> str:
    if not math.isfinite(v):
        return "not reached"
    return f"{v:.0f} [{fmt_num(ci[0], 0)}, {fmt_num(ci[1], 0)}]"


def _ratio(v: float, ci: tuple[float, float]) -> str:
    if not math.isfinite(v):
        return "n/a"
    return f"{v:.2f} [{fmt_num(ci[0], 2)}, {fmt_num(ci[1], 2)}]"


_LINES = ("-", (0, (5, 2)), (0, (5, 1, 1, 1)), (0, (1, 1)))
_MARKERS = ("o", "s", "^", "D", "v", "P")


def _figure(rows: Sequence[Saving]) -> bytes:
    """One small panel per task: mean test success (seed-bootstrap 95% band) against mean
    labelled expert steps, one line per method, PL's 2N success dashed (grey). Each method
    has its own colour, line style and marker, so that a method whose curve is another's
    seed for seed (:func:`identical`) still shows; one legend names every method."""
    tasks = sorted({r.task for r in rows})
    fig, axes = new_figure(ncols=len(tasks), width=3.4, height=3.0)
    handles: dict[str, Any] = {}
    for ax, task in zip(axes, tasks, strict=True):
        mine = sorted((r for r in rows if r.task == task), key=lambda r: _rank(r.method))
        for r in mine:
            k = _rank(r.method)[0]
            c = series_color(2 * k)
            lo = [a for a, _ in r.success_ci]
            hi = [b for _, b in r.success_ci]
            ax.fill_between(r.steps, lo, hi, color=c, alpha=0.15, lw=0)
            (line,) = ax.plot(
                r.steps,
                r.success,
                marker=_MARKERS[k % len(_MARKERS)],
                ms=3.5,
                lw=1.3,
                ls=_LINES[k % len(_LINES)],
                color=c,
                label=r.method,
            )
            handles.setdefault(r.method, line)
        ax.axhline(mine[0].target, color="0.4", lw=0.8, ls="--")
        ax.set_title(task_title(task), fontsize=9)
        ax.set_xlabel("labelled expert steps", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("test success", fontsize=8)
    names = _ordered(handles)
    fig.legend([handles[n] for n in names], names, loc="outside right center", fontsize=7)
    return png(fig)


__all__ = [
    "BASELINES",
    "BOOTSTRAP",
    "CONTROL_OF",
    "EXPERIMENT",
    "GOAL_SEEDS",
    "METHODS",
    "OWN_CONTROL",
    "SAVES",
    "Paired",
    "Saving",
    "Summary",
    "goal",
    "identical",
    "paired",
    "paired_rows",
    "savings",
    "section",
    "steps_to",
    "summary",
]
