"""``aril report DIR [--out DIR]``."""

from __future__ import annotations

import argparse
import warnings


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``report`` command."""
    p = sub.add_parser(
        "report",
        help="write report.md and PNG figures from a results directory",
        description="Read the job records under DIR/records and write DIR/report.md (our "
        "results beside the paper's) and DIR/figures/*.png. Works on any subset of "
        "experiments and seeds, and says what is missing.",
    )
    p.add_argument("dir", metavar="DIR", help="results directory of a run (the runner's --out)")
    p.add_argument(
        "--out",
        metavar="DIR",
        default=None,
        help="write report.md and figures/ here instead of DIR",
    )
    p.set_defaults(handler=_report)


def _report(args: argparse.Namespace) -> int:
    # Here, not at the top: aril.report loads matplotlib (about half a second), which the
    # parser, built for every aril command, does not need.
    from aril.report import write_report

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        path = write_report(args.dir, args.out)
    n_figures = path.read_text().count("](figures/")
    print(f"wrote {path} with {n_figures} figure(s) under {path.parent / 'figures'}")
    for w in caught:  # e.g. a section that could not be built: say so, but keep the report
        print(f"aril report: warning: {w.message}")
    return 0
