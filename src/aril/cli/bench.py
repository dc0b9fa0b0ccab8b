"""``aril bench [--json] [--quick]``."""

from __future__ import annotations

import argparse

from aril.cli import print_json


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``bench`` command."""
    p = sub.add_parser(
        "bench",
        help="measure env, physics, monitor, retraining, evaluation and a Table 1 seed",
        description="Time aril's costs side by side on this machine: gymnasium-robotics' "
        "step() against raw mj_step, the monitor of every estimator at batch 1, a retrain on "
        "6000 transitions, a lockstep evaluation, and one seed of 1-cube Table 1 at the paper "
        "preset (skipped with --quick). Medians over repeated trials, with their spread.",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument(
        "--quick",
        action="store_true",
        help="fewer trials and no Table 1 seed (about a minute); the sizes stay the same",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress lines on stderr")
    p.set_defaults(handler=_bench)


def _bench(args: argparse.Namespace) -> int:
    # Here, not at the top: aril.bench loads torch (seconds), which the parser, built for
    # every aril command, must not pay for.
    from aril.bench import format_table, run_bench

    result = run_bench(quick=args.quick, progress=not args.no_progress)
    if args.json:
        print_json(result)
    else:
        print(format_table(result))
    return 0
