"""``aril gate-choice``: which gate with no task constant should a new task use?

The paper's gates carry a threshold multiple ``k`` tuned per task. A user's task has none,
so aril ships a *default gate* (:data:`aril.settings.DEFAULT_GATE`), chosen here, on the
``validation`` instance stream of the Fetch tasks only (:data:`CHOICE_TASKS`), and never on
a test instance. The six Meta-World tasks take no part: they are the held-out test of the
choice (``aril gates``, :mod:`aril.experiments.gates`).

Every job runs at the task's Table 1 ``al_rollout5`` setting of the preset (its N, gamma, mu
and attempt cap) with one gate of :data:`aril.experiments.gates.CANDIDATES`; PL runs at the
same N and seed (same passive demonstrations, same network seed). The final networks are
scored on :data:`VALIDATION_EPISODES` instances of the validation stream (the record's
``test_success`` field holds that success: its params say ``eval_stream: validation``). The
paper's tuned gates are not run here: they have a task constant, so they are not eligible,
and ``aril gates`` compares them with the default on test instances.

The rule (:func:`choose`): the candidate with the largest mean, over the choice tasks, of its
mean paired gain in validation success over PL. The records, the table and the choice are
in ``docs/results/gate_choice/``.
"""

from __future__ import annotations

import dataclasses
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from aril.data.demos import VALIDATION_STREAM, atomic_write_bytes
from aril.experiments.gates import CANDIDATES, candidate_variant, setting_params
from aril.experiments.inclusion import CHOICE_TASKS
from aril.experiments.metrics import compare_paired, sign_test
from aril.experiments.paired import paired_t_interval
from aril.experiments.presets import Preset
from aril.loop.algorithms import active_learning, passive_learning
from aril.runner.job import Job
from aril.runner.results import evaluate_loop, loop_metrics, setting_from_params, train_config

EXPERIMENT = "gate_choice"
"""The experiment's name in job ids and record paths."""


VALIDATION_EPISODES = 100
"""Validation instances per job (``paper`` preset; smaller presets use their M)."""

SEEDS = {"paper": 4, "quick": 1, "smoke": 1}
"""Seeds per task, per preset (``--seeds`` overrides)."""

FIRST_SEED = {"paper": 100}
"""The first seed of the choice, per preset (0 where absent). The paper preset's choice runs
on seeds 100 and up, which no Table 1, gates or benchmark run uses (they run 0-24): its
training runs share no passive demonstration, attempt or network seed with the runs that
then test the choice. (The first choice, in ``docs/results/gate_choice/records.tar.gz``, ran
on seeds 0-3, the same training runs as benchmark seeds 0-3, scored on other instances.)
The quick and smoke presets only check that the experiment connects, on seed 0."""

METHODS = ("pl", *CANDIDATES)
"""Every method of the experiment."""


def grid(preset: Preset, task: str, base: dict[str, Any]) -> list[Job]:
    """The jobs of ``task``: PL and every candidate, per seed (from :data:`FIRST_SEED`)."""
    sz = preset.sizes(task)
    rollout = sz.table1["al_rollout5"]
    seeds = preset.seeds if preset.seeds is not None else SEEDS.get(preset.name, 1)
    first = FIRST_SEED.get(preset.name, 0)
    m = VALIDATION_EPISODES if preset.name == "paper" else sz.test_instances
    common = {**base, "m_test": m, "eval_stream": VALIDATION_STREAM}
    jobs: list[Job] = []
    for seed in range(first, first + seeds):
        for method in METHODS:
            if method == "pl":
                params: dict[str, Any] = {**common, "n_demos": rollout.n_demos}
            else:
                s, train = candidate_variant(method, rollout)
                params = {**common, **setting_params(s)}
                if train:
                    params["train"] = {**base["train"], **train}
            jobs.append(Job(EXPERIMENT, task, method, seed, params))
    return jobs


def run(job: Job) -> dict[str, Any]:
    """Run one gate-choice job (the runner's function for this experiment, and for
    ``aril tune-gate``'s): PL, or AL with the gate its params state."""
    p = job.params
    if p.get("eval_stream") != VALIDATION_STREAM:
        raise ValueError(
            f"a {job.experiment} job scores on the validation stream, got eval_stream "
            f"{p.get('eval_stream')!r}"
        )
    cfg = train_config(job)
    if job.method == "pl":
        res = passive_learning(job.task, p["n_demos"], job.seed, cfg, with_dynamics=False)
    elif "gate" in p:
        res = active_learning(job.task, setting_from_params(p), job.seed, cfg)
    else:
        raise ValueError(f"{job.experiment} job {job.job_id} is not PL and states no gate")
    return evaluate_loop(job, res, loop_metrics(res))


@dataclasses.dataclass(frozen=True)
class Row:
    """One method on one task, paired with PL on the same seeds."""

    task: str
    method: str
    seeds: int
    success: float
    """Mean validation success."""
    gain: float
    """Mean paired gain over PL."""
    low: float
    high: float
    """95% paired t interval of the gain (``nan`` with one seed)."""
    wins: int
    losses: int
    labelled_steps: float
    """Mean expert steps in the final dataset."""
    failed_expert_demos: float
    """Mean failed (discarded) expert demonstrations per run."""


def rows(records: Sequence[dict[str, Any]]) -> list[Row]:
    """Per task and method, the paired comparison with PL (seeds both have)."""
    by: dict[tuple[str, str], dict[int, dict[str, Any]]] = defaultdict(dict)
    for r in records:
        j = r["job"]
        if j["experiment"] == EXPERIMENT:
            by[(j["task"], j["method"])][j["seed"]] = r["metrics"]
    out = []
    for (task, method), recs in sorted(by.items()):
        pl = by.get((task, "pl"), {})
        seeds = sorted(set(recs) & set(pl))
        if method == "pl" or not seeds:
            continue
        a = [recs[s]["test_success"] for s in seeds]
        b = [pl[s]["test_success"] for s in seeds]
        d = paired_t_interval(a, b)
        c = compare_paired(a, b)
        out.append(
            Row(
                task, method, len(seeds), float(np.mean(a)), d.mean, d.low, d.high, c.wins,
                c.losses, float(np.mean([recs[s]["labelled_steps"] for s in seeds])),
                float(np.mean([recs[s]["failed_expert_demos"] for s in seeds])),
            )
        )  # fmt: skip
    return out


def choose(records: Sequence[dict[str, Any]]) -> tuple[str, dict[str, float]]:
    """The default gate by :mod:`this module's <aril.experiments.gate_choice>` rule: the candidate
    with the largest mean over :data:`CHOICE_TASKS` of its mean paired gain over PL.

    Returns:
        The winner and every candidate's score.

    Raises:
        ValueError: a candidate lacks records on a choice task.
    """
    table = {(r.task, r.method): r for r in rows(records)}
    scores: dict[str, float] = {}
    for m in CANDIDATES:
        missing = [t for t in CHOICE_TASKS if (t, m) not in table]
        if missing:
            raise ValueError(f"candidate {m!r} has no gate-choice records on {missing}")
        scores[m] = float(np.mean([table[(t, m)].gain for t in CHOICE_TASKS]))
    return max(scores, key=lambda m: scores[m]), scores


def summary_markdown(records: Sequence[dict[str, Any]]) -> str:
    """The validation table and the choice, as Markdown."""
    lines = [
        "# Choosing the default gate, on the validation stream",
        "",
        "Success on validation instances (never test), paired with PL on the same seeds "
        "(`aril.experiments.gate_choice`). Gain: mean paired difference over PL [95% t interval].",
        "",
        "| task | gate | seeds | success | gain over PL | W-L | p (sign) | labelled steps "
        "| failed expert demos |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows(records):
        lines.append(
            f"| {r.task} | `{r.method}` | {r.seeds} | {r.success:.3f} | {r.gain:+.3f} "
            f"[{r.low:+.3f}, {r.high:+.3f}] | {r.wins}-{r.losses} | "
            f"{sign_test(r.wins, r.losses):.3f} | {r.labelled_steps:.0f} | "
            f"{r.failed_expert_demos:.1f} |"
        )
    try:
        best, scores = choose(records)
    except ValueError as e:
        lines += ["", f"No choice yet: {e}."]
        return "\n".join(lines) + "\n"
    lines += ["", "Mean gain over PL across " + ", ".join(CHOICE_TASKS) + ":", ""]
    ranked = sorted(scores, key=lambda m: -scores[m])
    for m in ranked:
        lines.append(f"- `{m}`: {scores[m]:+.4f}" + ("  **(chosen)**" if m == best else ""))
    others = [m for m in ranked if m != best][:2]
    lines += [
        "",
        "The two best others, the learning-curve benchmark's other gates "
        "(`aril.experiments.curves.OTHER_GATES`): " + ", ".join(f"`{m}`" for m in others) + ".",
    ]
    return "\n".join(lines) + "\n"


def write_summary(out: str | Path, records: Sequence[dict[str, Any]]) -> Path:
    """Write :func:`summary_markdown` to ``out/gate_choice.md``."""
    path = Path(out) / "gate_choice.md"
    atomic_write_bytes(path, summary_markdown(records).encode())
    return path


__all__ = [
    "CHOICE_TASKS",
    "EXPERIMENT",
    "FIRST_SEED",
    "METHODS",
    "SEEDS",
    "VALIDATION_EPISODES",
    "VALIDATION_STREAM",
    "Row",
    "choose",
    "grid",
    "rows",
    "run",
    "summary_markdown",
    "write_summary",
]
