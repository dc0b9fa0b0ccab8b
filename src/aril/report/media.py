"""The picture section: a failure the monitor caught, per task, from the ``media`` records.

A ``media`` record carries the PNG of its strip (base64, ``metrics.strip_png_b64``) and
what it shows (``metrics.strip``): the test instance, the alarm step and reason, and how
many steps the policy ran without solving the task.
"""

from __future__ import annotations

import base64
import binascii

from aril.report.paper import task_title
from aril.report.records import Context, by_seed, ordered_tasks


def section(ctx: Context) -> list[str]:
    """One picture per task, with a caption; a record without one is noted."""
    recs = ctx.of("media")
    if not recs:
        return []
    lines = ["## A failure the monitor caught", ""]
    tasks = ordered_tasks({r["job"]["task"] for r in recs})
    for task in tasks:
        for r in by_seed([x for x in recs if x["job"]["task"] == task]).values():
            m = r["metrics"]
            info = m.get("strip") if isinstance(m.get("strip"), dict) else {}
            png = m.get("strip_png_b64")
            if not isinstance(png, str):
                ctx.notes.append(
                    f"{r['job_id']}: no picture ({info.get('none', 'no PNG in the record')})"
                )
                continue
            try:
                data = base64.b64decode(png, validate=True)
            except (binascii.Error, ValueError):
                ctx.notes.append(f"{r['job_id']}: its picture is not valid base64: left out")
                continue
            name = f"failure_strip_{task}.png"
            ctx.figures[name] = data
            lines += [
                f"**{task_title(task)}.** The failure-prediction policy (seed "
                f"{r['job']['seed']}) on test instance {info.get('test_index', '?')}: the "
                f"gate alarmed at step {info.get('alarm_step', '?')}; run on without the "
                f"expert, the policy did not solve the task in {info.get('steps', '?')} "
                f"steps. Frames at steps {info.get('steps_shown', '?')}.",
                "",
                f"![a failure the monitor caught, {task}](figures/{name})",
                "",
            ]
    return lines
