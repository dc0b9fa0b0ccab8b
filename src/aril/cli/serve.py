"""``aril serve``: the robot on a web page, gated, with a person (or the scripted expert) to
take over.

The gate is given with the flags every monitoring command shares (:mod:`aril.cli.gates`);
without them it is the task's Table 1 5-step gate (:meth:`aril.tasks.Task.default_gate`).
``python -m aril.serve ARGS`` runs the same command as ``aril serve ARGS``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from aril.cli import main as cli_main
from aril.cli import non_negative_int, positive_int, task_name
from aril.cli.gates import add_gate_arguments, gate_from_args, positive_float
from aril.gate.uncertainty import ESTIMATORS, THRESHOLD_RULES
from aril.settings import Gate
from aril.tasks import get_task


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``aril serve``."""
    p.add_argument(
        "--task",
        type=task_name,
        required=True,
        help="a registered task: a Fetch or Meta-World one, or a plug-in's",
    )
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
    add_gate_arguments(p, "the task's Table 1 5-step gate")
    p.add_argument(
        "--mu",
        type=positive_int,
        default=5,
        help="new demonstrations between retrains (default 5)",
    )
    p.add_argument(
        "--rate",
        type=positive_float,
        default=25.0,
        help="control steps per second (default 25: the Fetch control rate, dt = 0.04 s; a "
        "Meta-World step is 12.5 ms of simulated time, so it plays slower than real time)",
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


def serve_gate(args: argparse.Namespace) -> Gate:
    """The gate the flags ask for (:func:`aril.cli.gates.gate_from_args`), the task's
    default gate without them.

    The by-parts flags without ``--estimator`` (``--multiple 3``, ``--horizon 10``) apply
    to the default gate's estimator.

    Raises:
        ValueError: contradictory flags, an estimator named without a threshold rule that
            is not the default gate's, or an unknown estimator or rule name.
    """
    default = get_task(args.task).default_gate()
    if args.gate is None and args.estimator is None:
        args = argparse.Namespace(**{**vars(args), "estimator": default.estimator})
    name, _, gate = gate_from_args(args, default=default)
    if gate is None:
        raise ValueError(
            f"--estimator {name} needs a threshold rule: add --multiple K or --quantile ALPHA "
            f"(the default gate's rule is set for {default.estimator})"
        )
    # The names are checked before the session directory is made or a model trained; the
    # parameters when the gate is built on the model.
    if gate.estimator not in ESTIMATORS:
        raise ValueError(
            f"unknown estimator {gate.estimator!r}; valid estimators: {', '.join(ESTIMATORS)}"
        )
    if gate.rule not in THRESHOLD_RULES:
        raise ValueError(
            f"unknown threshold rule {gate.rule!r}; valid rules: {', '.join(THRESHOLD_RULES)}"
        )
    return gate


def _serve(args: argparse.Namespace) -> int:
    # A robot the keys cannot drive is refused before anything is made or loaded.
    from aril.serve.teleop import task_controls

    task_controls(args.task)
    gate = serve_gate(args)
    # Before the server's imports and before a session directory is made or a model
    # trained: a machine that cannot render (no display and no EGL, a bad MUJOCO_GL)
    # hears it in a second, as one line.
    from aril.serve.camera import check_renderer

    check_renderer()
    # The server loads uvicorn and torch: only `aril serve` itself pays for them.
    from aril.serve.server import run

    return run(args, gate)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m aril.serve ARGS``: ``aril serve ARGS``, through the ``aril`` CLI itself
    (same parser, same one-line errors and exit status 2)."""
    return cli_main(["serve", *(sys.argv[1:] if argv is None else argv)])


__all__ = ["add_arguments", "main", "register", "serve_gate"]
