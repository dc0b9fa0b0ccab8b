"""``aril validate-choices [--quick] [--check NAME]... --out DIR``."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``validate-choices`` command."""
    p = sub.add_parser(
        "validate-choices",
        help="re-check every documented design choice on the validation instance stream",
        description="Train each documented choice's candidates side by side (same "
        "demonstrations, same network seed, several seeds) and score them on the validation "
        "stream, never the test set. Writes DIR/<check>.json per check and DIR/summary.md.",
    )
    p.add_argument("--out", required=True, help="directory for the records and summary.md")
    p.add_argument(
        "--check",
        action="append",
        default=None,
        metavar="NAME",
        help="run only this check (repeatable; default: all, in order)",
    )
    p.add_argument(
        "--quick", action="store_true", help="tiny sizes (1 seed, N/10, a few instances): a test"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars on stderr")
    p.set_defaults(handler=_validate)


def _validate(args: argparse.Namespace) -> int:
    # Here, not at the top: aril.experiments.validation loads torch and MuJoCo (seconds), which the
    # parser, built for every aril command, must not pay for.
    from aril.experiments.validation import get_check, run_checks

    for name in args.check or ():
        get_check(name)  # a bad name fails before any work
    records = run_checks(args.out, args.check, quick=args.quick, progress=not args.no_progress)
    for r in records:
        print(f"{r['check']}: {r['verdict']} ({r['seconds']:.0f} s)")
    return 0
