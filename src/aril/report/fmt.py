"""How the report writes numbers, intervals, p-values, seeds, durations, tables and verdicts."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

from aril.experiments.metrics import MeanCI, PairedComparison
from aril.experiments.paired import Difference

ALPHA = 0.05
"""Significance level of the verdicts."""


def fmt_p(p: float | None) -> str:
    """A p-value with 3 significant digits, e.g. ``0.625`` or ``0.000157``."""
    return "n/a" if p is None else f"{p:.3g}"


def fmt_num(x: float | None, nd: int) -> str:
    """``x`` with ``nd`` decimals; ``n/a`` for a missing or non-finite value."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{x:.{nd}f}"


def fmt_diff(d: Difference | None) -> str:
    """A paired difference with its interval, ``+0.052 [+0.011, +0.093]``; ``-`` if missing,
    the mean alone with one pair (no interval)."""
    if d is None:
        return "-"
    if d.low != d.low:  # nan: one seed
        return f"{d.mean:+.3f}"
    return f"{d.mean:+.3f} [{d.low:+.3f}, {d.high:+.3f}]"


def fmt_g(x: float | None) -> str:
    """A setting such as k or alpha in its shortest form (``8``, ``0.05``); ``?`` if missing."""
    return "?" if x is None else f"{x:g}"


def fmt_ci(m: MeanCI | None, nd: int = 3) -> str:
    """A mean with its interval, ``0.852 [0.801, 0.903]``; one seed has no interval."""
    if m is None:
        return "n/a"
    if m.low is None:
        return f"{m.mean:.{nd}f} (n=1)"
    return f"{m.mean:.{nd}f} [{m.low:.{nd}f}, {m.high:.{nd}f}]"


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


def fmt_duration(seconds: float) -> str:
    """A duration to the unit that matters: ``12.5 s``, ``3 min 07 s``, ``2 h 05 min``."""
    if seconds < 60:
        return f"{seconds:.1f} s"
    m, s = divmod(round(seconds), 60)
    if m < 60:
        return f"{m} min {s:02d} s"
    h, m = divmod(m, 60)
    return f"{h} h {m:02d} min"


def md_table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> list[str]:
    """A Markdown table, one line per row; ``|`` and newlines in cells are escaped."""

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
