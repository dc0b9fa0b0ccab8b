"""The ``aril`` command line. Each sub-module registers its own sub-commands."""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from aril import kernels
from aril.settings import Gate, parse_gate
from aril.tasks import PLUGINS_ENV, add_plugin, get_task
from aril.version import __version__

COMMAND_MODULES = (
    "aril.cli.demos",
    "aril.cli.learn",
    "aril.cli.experiments",
    "aril.cli.report",
    "aril.cli.bench",
    "aril.cli.formats",
    "aril.cli.media",
    "aril.cli.serve",
    "aril.cli.validate",
    "aril.cli.tune",
)
"""Modules with a ``register(subparsers)`` function; each adds its sub-commands."""


def non_negative_int(text: str) -> int:
    """argparse type: an integer >= 0, with an error that names the bad value."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v}")
    return v


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1, with an error that names the bad value."""
    v = non_negative_int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def task_name(text: str) -> str:
    """argparse type: a known task name."""
    try:
        return get_task(text).name
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def gate_spec(text: str) -> Gate:
    """argparse type: a gate ``ESTIMATOR[:k=v,...]/RULE[:k=v,...]``
    (:func:`aril.settings.parse_gate`)."""
    try:
        return parse_gate(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def print_json(obj: Any) -> None:
    """Print one JSON object on stdout."""
    json.dump(obj, sys.stdout, indent=None, sort_keys=False, default=_json_default)
    sys.stdout.write("\n")
    sys.stdout.flush()


def _json_default(o: Any) -> Any:
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o)}")


def build_parser() -> argparse.ArgumentParser:
    """The full ``aril`` parser."""
    parser = argparse.ArgumentParser(
        prog="aril",
        description="Active Robot Imitation Learning on real MuJoCo Fetch tasks.",
    )
    mode = "deterministic kernels" if kernels.active() else "default kernels"
    parser.add_argument("--version", action="version", version=f"aril {__version__} ({mode})")
    parser.add_argument(
        "--deterministic",
        action="store_true",
        help=f"fixed numeric kernels, the same results on any x86-64 CPU (the same as "
        f"{kernels.DETERMINISTIC_ENV}=1; slower, see aril bench)",
    )
    parser.add_argument(
        "--plugin",
        action="append",
        default=[],
        metavar="FILE",
        help="a Python file that registers a task (repeatable; before the command). "
        f"The {PLUGINS_ENV} environment variable, a path list, does the same",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name == name:  # a command group not written yet
                continue
            raise
        module.register(sub)
    return parser


def _load_plugins(argv: Sequence[str]) -> None:
    # Plug-ins register tasks that the sub-commands' arguments are checked against
    # (--task push), so they load before the full parse.
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--plugin", action="append", default=[])
    known, _ = pre.parse_known_args(argv)
    for path in known.plugin:
        add_plugin(path)


def _deterministic_requested(argv: Sequence[str]) -> bool:
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--deterministic", action="store_true")
    known, _ = pre.parse_known_args(argv)
    return bool(known.deterministic)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``aril`` console script."""
    from_command_line = argv is None
    argv = list(sys.argv[1:] if argv is None else argv)
    if kernels.startup_error is not None:
        print(f"aril: error: {kernels.startup_error}", file=sys.stderr)
        return 2
    if _deterministic_requested(argv) and not kernels.active():
        # numpy and torch are loaded by now, with their kernels chosen: start again with the
        # mode in the environment, so that it is set before they load.
        if not from_command_line:
            print(
                f"aril: error: --deterministic must be given on the command line, or "
                f"{kernels.DETERMINISTIC_ENV}=1 set before Python starts",
                file=sys.stderr,
            )
            return 2
        env = {**os.environ, kernels.DETERMINISTIC_ENV: "1"}
        os.execve(sys.executable, [sys.executable, "-m", "aril", *argv], env)
    try:
        _load_plugins(argv)
    except ValueError as e:
        print(f"aril: error: {e}", file=sys.stderr)
        return 2
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Callable[[argparse.Namespace], int | None] = args.handler
    try:
        return int(handler(args) or 0)
    except KeyboardInterrupt:
        print("aril: interrupted", file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError, FileExistsError, RuntimeError) as e:
        # One line naming the bad value; the library's errors are written to be read as is.
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        print(f"aril {args.command}: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
