"""The records as the sections read them: validated, deduplicated, paired on seed, by budget.

A record is what :func:`aril.runner.records.load_records` returns: ``record["job"]`` (experiment,
task, method, seed, params), ``record["metrics"]`` and, from the job functions of
:mod:`aril.experiments.grids`, ``record["config"]["params"]``, the settings the job ran with.
"""

from __future__ import annotations

import math
import statistics
from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from aril.experiments.metrics import MeanCI, mean_ci
from aril.report.paper import TASKS

Record = dict[str, Any]
"""One job's record, as :func:`aril.runner.records.load_records` returns it."""

EXPERIMENTS = ("table1", "gamma_sweep", "failure_prediction", "manual_al", "media")
"""The experiments of ``aril reproduce``, in report order; the header notes each one missing."""

OPTIONAL_EXPERIMENTS = ("failure_protocol", "ablation", "gates", "curves")
"""Experiments reported when present and not noted as missing: the failure-prediction
protocol (reported inside the failure-prediction section; records from before it have
none), those run on their own (``aril ablation``), and the gates (``aril gates``; ``aril
reproduce`` runs them too, but records of earlier reproductions have none)."""


# --- fields of one record -------------------------------------------------------------------


def is_num(x: Any) -> bool:
    """Whether ``x`` is a finite number (booleans are not numbers here)."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def seed_of(rec: Record) -> int:
    """The record's seed."""
    return int(rec["job"]["seed"])


def finished_at(rec: Record) -> str:
    """When the record was written (ISO 8601, so that the strings sort in time order)."""
    return str(rec.get("finished_at", ""))


def settings(rec: Record) -> dict[str, Any]:
    """The settings the job ran with (k, horizon, gamma, n_demos, preset, ...).

    ``record["config"]["params"]`` where the job function wrote it; otherwise the job's own
    params, which it copies (records of job functions that write no config, and older ones).
    """
    config = rec.get("config")
    params = config.get("params") if isinstance(config, dict) else None
    if not isinstance(params, dict):
        params = rec["job"].get("params")
    return params if isinstance(params, dict) else {}


def n_demos_of(rec: Record) -> int | None:
    """The record's demonstration budget N: as measured, else as set."""
    v = rec["metrics"].get("n_demos", settings(rec).get("n_demos"))
    return int(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def metric(rec: Record, key: str) -> float | None:
    """A numeric metric, or None if it is missing or not a finite number."""
    v = rec["metrics"].get(key)
    return float(v) if is_num(v) else None


def mean_of(values: Iterable[float | None]) -> float | None:
    """The mean of the values that are present, or None if none are."""
    v = [x for x in values if x is not None]
    return statistics.fmean(v) if v else None


def mean_ci_of(values: Iterable[float | None]) -> MeanCI | None:
    """Mean and 95% interval of the finite values, or None if there are none."""
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    return mean_ci(v) if v else None


# --- the record set -------------------------------------------------------------------------


@dataclass
class Context:
    """What the sections share: the records and the notes and figures they add."""

    records: list[Record]
    notes: list[str] = field(default_factory=list)
    figures: dict[str, bytes] = field(default_factory=dict)

    def of(self, experiment: str) -> list[Record]:
        """The records of one experiment."""
        return [r for r in self.records if r["job"]["experiment"] == experiment]

    def usable(
        self, recs: list[Record], required: dict[str, Callable[[Any], bool]], what: str
    ) -> list[Record]:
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


def valid_job(rec: Record) -> bool:
    """Whether the record has the job fields every section relies on."""
    j = rec.get("job")
    return (
        isinstance(j, dict)
        and all(isinstance(j.get(k), str) for k in ("experiment", "task", "method"))
        and isinstance(j.get("seed"), int)
        and isinstance(rec.get("metrics"), dict)
    )


def expand_failure_records(records: Sequence[Record]) -> list[Record]:
    """Split each failure-prediction record that holds every estimator (method ``all``, as
    :mod:`aril.experiments.grids` writes them: one job runs the episodes once and scores them with
    every estimator) into one record per estimator, the form the tables read."""
    out: list[Record] = []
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


def dedupe(records: list[Record]) -> tuple[list[Record], list[str]]:
    """Keep one record per (job id, N): the latest finished.

    Records of one job id with different params are different jobs when their N differs
    (e.g. PL at the two 2-cube budgets of Table 3); with the same N they are an old run at
    other settings, superseded by the newer one.

    Returns:
        The kept records and one note per superseded record.
    """
    groups: dict[tuple[str, int | None], list[Record]] = defaultdict(list)
    for r in records:
        groups[(r["job_id"], n_demos_of(r))].append(r)
    kept, notes = [], []
    for (jid, _), rs in groups.items():
        rs.sort(key=finished_at)
        kept.append(rs[-1])
        for old in rs[:-1]:
            notes.append(
                f"{jid}: record with params {old.get('params_hash')} superseded by "
                f"the newer {rs[-1].get('params_hash')}"
            )
    kept.sort(key=lambda r: (r["job_id"], r.get("params_hash", "")))
    return kept, notes


def ordered(found: Iterable[str], known: Sequence[str]) -> list[str]:
    """The names in ``found``: those in ``known`` first in its order, then the rest sorted."""
    found = set(found)
    return [k for k in known if k in found] + sorted(found - set(known))


def ordered_tasks(found: Iterable[str]) -> list[str]:
    """Tasks in report order: the paper's first, then any other (plug-in) task, sorted."""
    return ordered(found, TASKS)


# --- pairing and budgets --------------------------------------------------------------------


def by_seed(recs: list[Record]) -> dict[int, Record]:
    """One record per seed: the latest finished."""
    out: dict[int, Record] = {}
    for r in sorted(recs, key=finished_at):
        out[seed_of(r)] = r
    return out


def pair(a_recs: list[Record], b_recs: list[Record]) -> list[tuple[int, Record, Record]]:
    """Pair records on seed. Where B has several records for a seed (different N), take the
    one with A's N, else the closest N."""
    b_by_seed: dict[int, list[Record]] = defaultdict(list)
    for r in b_recs:
        b_by_seed[seed_of(r)].append(r)
    pairs = []
    for seed, a in sorted(by_seed(a_recs).items()):
        cands = b_by_seed.get(seed)
        if not cands:
            continue
        na = n_demos_of(a)

        def distance(c: Record, na: int | None = na) -> float:
            nc = n_demos_of(c)
            if nc == na:
                return 0.0
            return abs(nc - na) if nc is not None and na is not None else math.inf

        # Newest first, so that among equally close candidates min() takes the newest.
        cands = sorted(cands, key=finished_at, reverse=True)
        pairs.append((seed, a, min(cands, key=distance)))
    return pairs


def pair_same_n(a_recs: list[Record], b_recs: list[Record]) -> list[tuple[int, Record, Record]]:
    """:func:`pair`, keeping only the seeds where both ran at the same N: a comparison of
    two AL methods (on 2 cubes the current-state gate runs at N = 300, the rest at 200)."""
    return [(s, a, b) for s, a, b in pair(a_recs, b_recs) if n_demos_of(a) == n_demos_of(b)]


def variants(recs: list[Record]) -> dict[int | None, list[Record]]:
    """Records of one (task, method) grouped by N."""
    out: dict[int | None, list[Record]] = defaultdict(list)
    for r in recs:
        out[n_demos_of(r)].append(r)
    return dict(out)


def main_variant(recs: list[Record]) -> list[Record]:
    """The N with the most records (the larger N on a tie): what a Table 1 cell uses."""
    v = variants(recs)
    if not v:
        return []
    best = max(v, key=lambda n: (len(v[n]), -1 if n is None else n))
    return v[best]


def n_label(recs: list[Record]) -> str:
    """The budgets N of the records, e.g. ``60`` or ``200/300``."""
    ns = sorted({n for n in (n_demos_of(r) for r in recs) if n is not None})
    return "/".join(str(n) for n in ns) if ns else "n/a"
