"""``aril serve``: the robot on a web page, gated, with a person (or the scripted expert) to
take over.

``python -m aril.serve ARGS`` runs the same command as ``aril serve ARGS``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from aril.cli import non_negative_int, positive_int, task_name
from aril.cli.gates import fraction as _fraction
from aril.cli.gates import positive_float as _positive_float


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``aril serve``."""
    p.add_argument("--task", type=task_name, required=True, help="pick_and_place or stack2")
    p.add_argument("--model", help="model bundle to start a new session from")
    p.add_argument(
        "--demos",
        help="dataset .npz: the new session's starting demonstrations (retrains learn from "
        "them too; without --model, the first model is trained on them)",
    )
    p.add_argument(
        "--session",
        help="session directory: created if missing or empty, resumed if aril serve made it "
        "(default: a new aril-session-DATE-TIME in the current directory)",
    )
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument(
        "--port", type=non_negative_int, default=8765, help="port (default 8765; 0: any free one)"
    )
    p.add_argument(
        "--expert",
        choices=("human", "scripted"),
        default="human",
        help="who answers a takeover request: a person at the page's keys (default) or the "
        "task's scripted expert, unattended",
    )
    p.add_argument(
        "--estimator", default="dae_rollout", help="gate estimator (default dae_rollout)"
    )
    p.add_argument(
        "--horizon", type=non_negative_int, help="imagined steps of dae_rollout (default 5)"
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--multiple",
        type=_positive_float,
        metavar="K",
        help="alarm above K times the train-set mean score (default 6)",
    )
    g.add_argument(
        "--quantile",
        type=_fraction,
        metavar="ALPHA",
        help="alarm threshold calibrated so that ALPHA of held-out expert states alarm",
    )
    p.add_argument(
        "--calib-demos",
        type=positive_int,
        default=30,
        help="held-out expert demos for --quantile (default 30)",
    )
    p.add_argument(
        "--mu",
        type=positive_int,
        default=5,
        help="new demonstrations between retrains (default 5)",
    )
    p.add_argument(
        "--rate",
        type=_positive_float,
        default=25.0,
        help="control steps per second (default 25: the Fetch control rate, dt = 0.04 s)",
    )
    p.add_argument(
        "--pause",
        type=float,
        default=1.0,
        help="seconds between the end of an episode and the next (default 1)",
    )
    p.add_argument("--seed", type=non_negative_int, default=0, help="seed of the episode instances")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="training config override for a first model trained from --demos, repeatable",
    )


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``serve``."""
    p = sub.add_parser("serve", help="run the robot on a web page; a person takes over at alarms")
    add_arguments(p)
    p.set_defaults(handler=_serve)


def _serve(args: argparse.Namespace) -> int:
    from aril.serve.server import run

    return run(args)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m aril.serve ARGS``: ``aril serve ARGS``, through the ``aril`` CLI itself
    (same parser, same one-line errors and exit status 2)."""
    from aril import cli

    # Until aril.cli.COMMAND_MODULES lists this module, add it for this process only.
    if __name__ not in cli.COMMAND_MODULES:
        cli.COMMAND_MODULES = (*cli.COMMAND_MODULES, __name__)
    return cli.main(["serve", *(sys.argv[1:] if argv is None else argv)])


__all__ = ["add_arguments", "main", "register"]
