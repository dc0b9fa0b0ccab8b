"""``aril table1 | gamma-sweep | failure-prediction | manual-al | ablation | gates |
reproduce``."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from aril.cli import non_negative_int, positive_int, task_name
from aril.experiments.presets import get_preset

COMMANDS = {
    "table1": ("table1", "Table 1: AL (no rollouts, 5 steps) against PL over many seeds"),
    "gamma-sweep": ("gamma_sweep", "Figure 2 left: test success against gamma on 1 cube"),
    "failure-prediction": (
        ("failure_prediction", "failure_protocol"),
        "Section 4.2 / Figure 2 right: F1 and steps-to-alarm of every estimator; and the "
        "success-calibrated protocol (TPR/TNR, prefix AUROC, lead time before the point of "
        "no return)",
    ),
    "manual-al": ("manual_al", "manual AL against PL (1 cube by default)"),
    "ablation": (
        "ablation",
        "1-cube AL with a 4x attempt cap, and AL ignoring first-state alarms, paired with Table 1",
    ),
    "gates": (
        "gates",
        "AL with control gates (hazard-matched, random and fixed takeover steps), peer gates "
        "and the gates with no task constant, paired with PL",
    ),
    "gate-choice": (
        "gate_choice",
        "choose the default gate: every candidate gate with no task constant against PL, "
        "on the validation stream of pick_and_place, stack2 and push (--plugin "
        "examples/push_task.py)",
    ),
    "curves": (
        "curves",
        "the gate benchmark's learning curves: PL, the default gate, the two best other "
        "candidates and the controls matched to the default and to thrifty_dae at N/2, N "
        "and 2N (Can also at N/4), on the tasks with N >= 20 that the default was not "
        "chosen on",
    ),
}
"""Sub-command -> (experiment name, or the names of the experiments it runs; help)."""


def _runner_args(p: argparse.ArgumentParser, default_out: str) -> None:
    p.add_argument("--preset", default="quick", help="quick (minutes) or paper (hours)")
    p.add_argument("--out", default=default_out, help="records and report go here")
    p.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        help="parallel jobs (default: the number of cores)",
    )
    p.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local process pool (default) or Ray",
    )
    p.add_argument(
        "--address", default=None, help="Ray cluster address (default: start a local Ray)"
    )
    p.add_argument(
        "--seeds", type=non_negative_int, default=None, help="override the preset's number of seeds"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--dry-run",
        action="store_true",
        help="run nothing: say which jobs already have records under --out, and estimate "
        "the time of the rest from them",
    )


def register(sub: argparse._SubParsersAction) -> None:
    """Add the experiment commands."""
    for cmd, (exp, help_text) in COMMANDS.items():
        p = sub.add_parser(cmd, help=help_text)
        _runner_args(p, f"results/{exp if isinstance(exp, str) else exp[0]}")
        p.add_argument(
            "--task",
            type=task_name,
            action="append",
            default=None,
            help="run on this task instead of the preset's default tasks (repeatable)",
        )
        p.add_argument("--report", action="store_true", help="write the report afterwards")
        if exp == "gates":
            p.add_argument(
                "--method",
                action="append",
                default=None,
                help="run this gate instead of the preset's (repeatable; e.g. hazard, "
                "thrifty_rnd, step10)",
            )
        p.set_defaults(handler=_run_one, experiment=exp)

    p = sub.add_parser("reproduce", help="run every experiment of a preset, then the report")
    _runner_args(p, "results/quick")
    p.set_defaults(handler=_reproduce, task=None, experiment=None)


def _preset(args: argparse.Namespace):
    p = get_preset(args.preset)
    return p if args.seeds is None else p.with_seeds(args.seeds)


def _run(args: argparse.Namespace, experiments: tuple[str, ...]) -> int:
    # The experiments load torch and the report matplotlib: only the commands that run
    # them pay for that, not every `aril` invocation that builds this parser.
    from aril.experiments.grids import all_jobs, run_job
    from aril.report import write_report  # lazy: matplotlib
    from aril.runner.plan import plan_run  # lazy: with the experiments
    from aril.runner.run import JobsFailedError, default_workers, run_jobs  # lazy: as above

    preset = _preset(args)
    tasks = tuple(args.task) if args.task else None
    methods = tuple(args.method) if getattr(args, "method", None) else None
    jobs = all_jobs(preset, experiments, tasks, methods)
    out = Path(args.out)
    t0 = time.perf_counter()
    print(
        f"aril: {len(jobs)} jobs ({', '.join(experiments)}, preset {preset.name}) -> {out}",
        file=sys.stderr,
    )
    if args.dry_run:
        workers = args.workers or default_workers()
        print("\n".join(plan_run(jobs, out).lines(workers)))
        return 0
    failed: JobsFailedError | None = None
    try:
        run_jobs(
            jobs,
            run_job,
            out,
            workers=args.workers,
            backend=args.backend,
            address=args.address,
            progress=not args.no_progress,
        )
    except JobsFailedError as e:
        failed = e
    wall = time.perf_counter() - t0
    if args.experiment is None or args.report:
        path = write_report(out)
        print(f"aril: report written to {path}", file=sys.stderr)
    if "gate_choice" in experiments:
        from aril.experiments import gate_choice  # lazy: loads torch, as the experiments do
        from aril.runner.records import load_records  # lazy: with the runner above

        path = gate_choice.write_summary(out, load_records(out, gate_choice.EXPERIMENT))
        print(f"aril: the gate choice is in {path}", file=sys.stderr)
    print(f"aril: finished in {wall / 60:.1f} min", file=sys.stderr)
    if failed is not None:
        raise failed
    return 0


def _run_one(args: argparse.Namespace) -> int:
    exp = args.experiment
    return _run(args, (exp,) if isinstance(exp, str) else tuple(exp))


def _reproduce(args: argparse.Namespace) -> int:
    from aril.experiments.grids import EXPERIMENTS  # lazy: loads torch

    return _run(args, EXPERIMENTS)
