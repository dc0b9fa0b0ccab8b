"""The paper preset's job time, old code against new, measured on a slice of it.

The full paper preset is hours of job time, too long to run twice on one day. This runs seed
0 of every job of it (``aril reproduce --preset paper`` plus the ablations) with two versions
of aril side by side, one worker each, so that both see the same machine at the same time,
and then compares them job by job:

    # the old code (a checkout of it on PYTHONPATH) writes the job ids it ran next to OUT
    PYTHONPATH=OLD/src python scripts/paper_slice.py run OLD_OUT &
    # the new code runs the same jobs (and the jobs they need)
    PYTHONPATH=NEW/src python scripts/paper_slice.py run NEW_OUT OLD_OUT.ids &
    wait
    python scripts/paper_slice.py compare OLD_OUT NEW_OUT --committed RECORDS

(a run directory or a ``.tar.gz`` of one, such as ``docs/results/paper/records.tar.gz``).

``compare`` prints each experiment's job time under both versions, checks that every job
whose params did not change has the same metrics, and projects the full preset's job time:
the committed records' time of each (experiment, task) times that group's new/old ratio.

Two metrics are left out of the identity check: ``alarm_rate`` and ``alarm_takeover_steps``.
Since ``85fa6e2`` the gates' records count the alarms a loop realised, attempt by attempt,
where older records counted them otherwise; the loops themselves did not change.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import tarfile
from pathlib import Path

REDEFINED = {"alarm_rate", "alarm_takeover_steps"}
"""Metrics whose definition changed between the committed records and now (see above)."""


def _run(out: Path, ids: Path | None) -> None:
    # lazy: the version of aril on PYTHONPATH is the one measured, old or new
    from aril.experiments.grids import ALL_EXPERIMENTS, all_jobs, run_job
    from aril.experiments.presets import get_preset
    from aril.runner.run import run_jobs

    exps = tuple(e for e in ALL_EXPERIMENTS if e != "gate_choice")
    jobs = all_jobs(get_preset("paper").with_seeds(1), exps)
    if ids is None:
        out.parent.joinpath(out.name + ".ids").write_text("\n".join(j.job_id for j in jobs) + "\n")
    else:
        keep = set(ids.read_text().split())
        by_key = {j.key: j for j in jobs}
        chosen = {j.key: j for j in jobs if j.job_id in keep}
        todo = list(chosen.values())
        while todo:  # and the jobs they need (a twin's Table 1 job, a control's source)
            for k in todo.pop().needs:
                if k not in chosen:
                    chosen[k] = by_key[k]
                    todo.append(by_key[k])
        jobs = [j for j in jobs if j.key in chosen]
    print(f"{len(jobs)} jobs -> {out}", file=sys.stderr)
    run_jobs(jobs, run_job, out, workers=1, progress=False)


def _records(root: Path) -> dict[str, dict]:
    """The records under a run directory, or in a ``.tar.gz`` of one, by job id."""
    if root.is_file():
        with tarfile.open(root) as tar:
            texts = [
                tar.extractfile(m).read()
                for m in tar.getmembers()
                if m.isfile() and m.name.endswith(".json")
            ]
    else:
        texts = [f.read_bytes() for f in sorted(root.rglob("*.json"))]
    out = {}
    for text in texts:
        r = json.loads(text)
        if "job_id" in r:
            out[r["job_id"]] = r
    return out


def _seconds(r: dict) -> float:
    t = r["timings"]
    return float(t.get("runner_wall_s", t.get("job_s", 0.0)))


def _compare(old_dir: Path, new_dir: Path, committed: Path | None) -> None:
    old, new = _records(old_dir), _records(new_dir)
    missing = sorted(set(old) - set(new))
    if missing:
        raise SystemExit(f"the new run lacks {len(missing)} of the old jobs, e.g. {missing[0]}")
    groups: dict[tuple[str, str], list[float]] = collections.defaultdict(lambda: [0.0, 0.0])
    by_exp: dict[str, list[float]] = collections.defaultdict(lambda: [0.0, 0.0, 0])
    same, differ, changed = 0, [], 0
    for jid, o in old.items():
        n = new[jid]
        exp, task = jid.split("/")[:2]
        for acc in (groups[(exp, task)], by_exp[exp]):
            acc[0] += _seconds(o)
            acc[1] += _seconds(n)
        by_exp[exp][2] += 1
        if n["params_hash"] != o["params_hash"]:
            changed += 1  # a twin, or a control that now reads its source: not comparable
            continue
        om, nm = o["metrics"], n["metrics"]
        keys = [k for k in om if k in nm and k not in REDEFINED]
        if all(om[k] == nm[k] for k in keys):
            same += 1
        else:
            differ.append(jid)
    for exp, (a, b, k) in sorted(by_exp.items(), key=lambda kv: -kv[1][0]):
        print(f"{exp:20s} {k:3d} jobs  old {a:8.1f} s  new {b:8.1f} s  new/old {b / a:.3f}")
    to = sum(v[0] for v in groups.values())
    tn = sum(v[1] for v in groups.values())
    total = f"old {to:8.1f} s  new {tn:8.1f} s  new/old {tn / to:.3f}"
    print(f"{'all':20s} {len(old):3d} jobs  {total}")
    print(
        f"same params: {same} jobs with identical metrics, {len(differ)} differing {differ}; "
        f"{changed} jobs with new params (twins, controls reading their source)"
    )
    if committed is None:
        return
    base: dict[tuple[str, str], float] = collections.defaultdict(float)
    for jid, r in _records(committed).items():
        base[tuple(jid.split("/")[:2])] += _seconds(r)
    before = sum(base.values())
    after = sum(v * (groups[k][1] / groups[k][0] if k in groups else 1.0) for k, v in base.items())
    print(
        f"committed records: {before / 3600:.2f} h of job time -> projected "
        f"{after / 3600:.2f} h ({after / before:.3f})"
    )


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run seed 0 of the paper preset with the aril on PYTHONPATH")
    r.add_argument("out", type=Path)
    r.add_argument("ids", type=Path, nargs="?", help="run only these job ids (the old run's)")
    c = sub.add_parser("compare", help="old against new, job by job")
    c.add_argument("old", type=Path)
    c.add_argument("new", type=Path)
    c.add_argument("--committed", type=Path, help="records to project the full preset from")
    a = p.parse_args(argv)
    if a.cmd == "run":
        _run(a.out, a.ids)
    else:
        _compare(a.old, a.new, a.committed)


if __name__ == "__main__":
    main()
