"""The report: our measured results beside the paper's, as Markdown tables and PNG figures.

:func:`write_report` reads the runner's records (:func:`aril.runner.records.load_records`) and
writes ``report.md`` and ``figures/*.png``. It copes with any subset of experiments, tasks, methods
and seeds, says what is missing, and never fails on an empty or partial directory: a record
that lacks what a table needs is left out of that table and listed under "Notes".

Each record has ``record["job"]`` (experiment, task, method, seed, params),
``record["metrics"]`` and, from :mod:`aril.experiments.grids`, ``record["config"]["params"]``: the
settings the job ran with (n_demos, k, horizon, gamma, ...), which the sections read instead
of decoding method names. What each experiment's records hold is in its section's module.

Comparisons pair two methods on (task, seed): AL and PL of one seed share their first
demonstrations, network initialisation and test set, so the per-seed difference is the
quantity of interest, and the sign test over seeds is the paper's Table 1 statistic.

The modules: :mod:`~aril.report.records` (reading, deduplicating and pairing the records),
:mod:`~aril.report.fmt` (numbers, tables, verdicts), :mod:`~aril.report.figures` (what the
figures share), :mod:`~aril.report.paper` (the paper's numbers and task titles),
:mod:`~aril.report.header`, and one module per section: :mod:`~aril.report.table1`,
:mod:`~aril.report.gamma`, :mod:`~aril.report.failure`, :mod:`~aril.report.manual`,
:mod:`~aril.report.media`, :mod:`~aril.report.ablation`, :mod:`~aril.report.gates`,
:mod:`~aril.report.curves`.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

from aril.data.demos import atomic_write_bytes
from aril.report import ablation, curves, failure, gamma, gates, header, manual, media, table1
from aril.report.failure import FP_METHODS, FP_RULES
from aril.report.fmt import ALPHA, fmt_p, fmt_seeds, verdict
from aril.report.paper import (
    PAPER_DAE_F1,
    PAPER_FP_F1,
    PAPER_GAMMA_SEEDS,
    PAPER_MANUAL,
    PAPER_TABLE1,
    TABLE1_METHODS,
    TASKS,
    task_title,
)
from aril.report.records import (
    EXPERIMENTS,
    OPTIONAL_EXPERIMENTS,
    Context,
    Record,
    dedupe,
    expand_failure_records,
    valid_job,
)
from aril.runner.records import load_records

__all__ = [
    "ALPHA",
    "EXPERIMENTS",
    "FP_METHODS",
    "FP_RULES",
    "PAPER_DAE_F1",
    "PAPER_FP_F1",
    "PAPER_GAMMA_SEEDS",
    "PAPER_MANUAL",
    "PAPER_TABLE1",
    "TABLE1_METHODS",
    "TASKS",
    "build_report",
    "dedupe",
    "expand_failure_records",
    "fmt_p",
    "fmt_seeds",
    "task_title",
    "verdict",
    "write_report",
]

_SECTION_FAILED = "This section could not be built"

_SECTIONS: dict[str, Callable[[Context], list[str]]] = {
    "table1": table1.section,
    "gamma_sweep": gamma.section,
    "failure_prediction": failure.section,
    "manual_al": manual.section,
    "media": media.section,
    "ablation": ablation.section,
    "gates": gates.section,
    "curves": curves.section,
}
"""The sections, in report order (:data:`EXPERIMENTS`, then the optional ones)."""


def build_report(
    records: Sequence[Record], source: str = "records", notes: Sequence[str] = ()
) -> tuple[str, dict[str, bytes]]:
    """The report's Markdown and its figures from a list of records.

    Args:
        records: Records as :func:`aril.runner.records.load_records` returns them.
        source: Where they came from, for the header.
        notes: Problems met while loading (e.g. corrupt files), listed under "Notes".

    Returns:
        The Markdown text and ``{file name: PNG bytes}`` of the figures it references under
        ``figures/``.
    """
    records = expand_failure_records(records)
    valid = [r for r in records if valid_job(r)]
    ctx_notes = list(notes) + [
        f"record {r.get('job_id', '?')} has no valid job fields: left out"
        for r in records
        if not valid_job(r)
    ]
    kept, superseded = dedupe(valid)
    ctx = Context(kept, ctx_notes + superseded)
    unknown = sorted(
        {r["job"]["experiment"] for r in kept} - set(EXPERIMENTS) - set(OPTIONAL_EXPERIMENTS)
    )
    if unknown:
        ctx.notes.append(f"experiments this report does not know, left out: {', '.join(unknown)}")

    lines = header.section(ctx, source, len(valid))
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
