"""The report's opening: what was read, what is missing, and where and how long it ran."""

from __future__ import annotations

import statistics
from collections import Counter, defaultdict

from aril.provenance import describe
from aril.report.fmt import fmt_duration, fmt_seeds, md_table
from aril.report.records import (
    EXPERIMENTS,
    OPTIONAL_EXPERIMENTS,
    Context,
    is_num,
    ordered,
    ordered_tasks,
    seed_of,
    settings,
)


def section(ctx: Context, source: str, n_loaded: int) -> list[str]:
    """The title, the records per experiment, and the runs' presets, hosts and times.

    Args:
        ctx: The kept records.
        source: Where they came from.
        n_loaded: Valid records before superseded ones were removed.

    Returns:
        Markdown lines.
    """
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
    for exp in ordered(counts, (*EXPERIMENTS, *OPTIONAL_EXPERIMENTS)):
        rs = ctx.of(exp)
        if not rs:
            rows.append([exp, 0, "-", "-", "no records"])
            continue
        rows.append(
            [
                exp,
                len(rs),
                ", ".join(ordered_tasks({r["job"]["task"] for r in rs})),
                ", ".join(sorted({r["job"]["method"] for r in rs})),
                fmt_seeds(seed_of(r) for r in rs),
            ]
        )
    for exp in EXPERIMENTS:
        if exp not in counts:
            rows.append([exp, 0, "-", "-", "**missing: no records**"])
    lines += [*md_table(["experiment", "records", "tasks", "methods", "seeds"], rows), ""]
    lines += [
        "Intervals are 95% Student-t intervals over seeds (not clipped to [0, 1]; with few "
        "seeds they are wide). Comparisons pair methods on (task, seed).",
        "",
    ]
    if not recs:
        return lines

    presets = Counter(str(settings(r).get("preset", "(not given)")) for r in recs)
    versions = Counter(str(r.get("aril_version", "(not given)")) for r in recs)
    commits = Counter(describe(r.get("code")) for r in recs)
    dirty = sum(v for k, v in commits.items() if k.endswith("(dirty tree)"))
    hosts = Counter(str(r.get("host", "?")) for r in recs)
    backends = Counter(str(r.get("backend", "?")) for r in recs)
    machines = Counter(_machine(r) for r in recs)

    def counted(c: Counter) -> str:
        return ", ".join(f"{k} ({v})" for k, v in sorted(c.items()))

    walls = [
        float(r["timings"]["runner_wall_s"])
        for r in recs
        if isinstance(r.get("timings"), dict) and is_num(r["timings"].get("runner_wall_s"))
    ]
    lines += [
        f"- Preset(s) in the jobs' params: {counted(presets)}",
        f"- aril version(s): {counted(versions)}",
        f"- Code commit(s): {counted(commits)}"
        + (f"; **{dirty} record(s) made from a tree with uncommitted changes**" if dirty else ""),
        f"- Host(s): {counted(hosts)}; backend(s): {counted(backends)}",
        f"- CPU and kernels: {counted(machines)}",
    ]
    if walls:
        per_exp = defaultdict(float)
        for r in recs:
            t = r.get("timings", {})
            if isinstance(t, dict) and is_num(t.get("runner_wall_s")):
                per_exp[r["job"]["experiment"]] += float(t["runner_wall_s"])
        lines.append(
            f"- Compute time (sum of job wall times; parallel workers overlap): "
            f"{fmt_duration(sum(walls))}; per job: mean {fmt_duration(statistics.fmean(walls))}, "
            f"median {fmt_duration(statistics.median(walls))}, max {fmt_duration(max(walls))}"
        )
        lines.append(
            "- Per experiment: "
            + ", ".join(
                f"{e} {fmt_duration(per_exp[e])}"
                for e in ordered(per_exp, (*EXPERIMENTS, *OPTIONAL_EXPERIMENTS))
            )
        )
    else:
        lines.append("- Wall time: no timings in the records")
    return [*lines, ""]


def _machine(record: dict) -> str:
    """A record's CPU and kernel mode (:func:`aril.kernels.machine_info`), as one label.
    Records from before aril stated it say so: they all came from default kernels."""
    m = record.get("machine")
    if not isinstance(m, dict):
        return "not recorded (default kernels)"
    mode = "deterministic kernels" if m.get("deterministic") else "default kernels"
    return f"{m.get('cpu', '?')}, {mode}"
