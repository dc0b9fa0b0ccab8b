"""The gate flags every command that runs a monitor shares: ``aril evaluate``, ``aril render``
and ``aril serve``.

A gate is given whole (``--gate dae_rollout:horizon=5/multiple:k=6``) or by parts
(``--estimator dae_rollout --horizon 5 --multiple 6``). :func:`gate_from_args` reads either,
and :func:`build_cli_gate` builds it on a bundle the way a command line user expects: a
baseline network the bundle lacks is trained first, and a calibrated rule collects its
held-out expert demonstrations.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from typing import Any

from aril.cli import gate_spec, non_negative_int, positive_int
from aril.data.demos import CALIBRATION_STREAM, collect
from aril.gate.uncertainty import (
    CALIBRATED_RULES,
    Calibration,
    Estimator,
    Threshold,
    build_gate,
    make_estimator,
    missing_networks,
)
from aril.settings import Gate


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not v > 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return v


def fraction(text: str) -> float:
    """argparse type: a number in (0, 1)."""
    v = positive_float(text)
    if not v < 1:
        raise argparse.ArgumentTypeError(f"must be in (0, 1), got {text}")
    return v


def add_gate_arguments(p: argparse.ArgumentParser, default: str) -> None:
    """Add ``--gate`` and the by-parts flags; ``default`` says what happens without them."""
    p.add_argument(
        "--gate",
        type=gate_spec,
        metavar="SPEC",
        help="estimator and threshold rule as ESTIMATOR[:k=v,...]/RULE[:k=v,...], e.g. "
        f"dae_rollout:horizon=5/multiple:k=6 (default: {default})",
    )
    p.add_argument("--estimator", help="dae, dae_rollout, mc_dropout or ensemble")
    p.add_argument(
        "--horizon", type=non_negative_int, help="imagined steps of dae_rollout (default 5)"
    )
    p.add_argument(
        "--exclude-current",
        action="store_true",
        help="dae_rollout: average only the imagined states",
    )
    p.add_argument("--passes", type=positive_int, help="mc_dropout passes K (default config)")
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--multiple",
        type=positive_float,
        help="alarm above this multiple of the train-set mean score",
    )
    g.add_argument(
        "--quantile",
        type=fraction,
        metavar="ALPHA",
        help="alarm threshold calibrated so that ALPHA of held-out expert states alarm",
    )
    p.add_argument(
        "--calib-demos",
        type=positive_int,
        default=30,
        help="held-out expert demos for a calibrated rule (default 30)",
    )


def gate_from_args(
    args: argparse.Namespace, default: Gate | None = None
) -> tuple[str | None, dict[str, Any], Gate | None]:
    """What the gate flags ask for: ``(estimator name, its params, the gate)``.

    The gate is ``None`` when only an estimator is named (scores, no alarms). With no flag
    at all the result is ``default`` (``(None, {}, None)`` without one). An estimator named
    without a rule takes ``default``'s rule when it is ``default``'s estimator.

    Raises:
        ValueError: flags that contradict each other (the message names them).
    """
    if args.gate is not None:
        given = [f for f in ("estimator", "multiple", "quantile") if getattr(args, f) is not None]
        if given:
            raise ValueError(f"--gate replaces --{given[0]}")
        gate = args.gate
        if gate.estimator == "mc_dropout" and "seed" not in gate.params:
            # As by parts: the masks follow --seed unless the spec names its own.
            gate = dataclasses.replace(gate, params={**gate.params, "seed": args.seed})
        return gate.estimator, dict(gate.params), gate
    if args.estimator is None:
        for flag, given in (
            ("--horizon", args.horizon is not None),
            ("--exclude-current", args.exclude_current),
            ("--passes", args.passes is not None),
            ("--multiple", args.multiple is not None),
            ("--quantile", args.quantile is not None),
        ):
            if given:
                raise ValueError(f"{flag} needs --estimator")
        if default is None:
            return None, {}, None
        return default.estimator, dict(default.params), default
    params: dict[str, Any] = {}
    if args.horizon is not None or args.exclude_current:
        if args.estimator != "dae_rollout":
            raise ValueError(
                f"--horizon/--exclude-current apply to dae_rollout, not {args.estimator!r}"
            )
        if args.horizon is not None:
            params["horizon"] = args.horizon
        if args.exclude_current:
            params["include_current"] = False
    if args.passes is not None:
        if args.estimator != "mc_dropout":
            raise ValueError(f"--passes applies to mc_dropout, not {args.estimator!r}")
        params["passes"] = args.passes
    if args.estimator == "mc_dropout":
        params["seed"] = args.seed
    if args.multiple is not None:
        return (
            args.estimator,
            params,
            Gate(args.estimator, params, "multiple", {"k": args.multiple}),
        )
    if args.quantile is not None:
        gate = Gate(args.estimator, params, "quantile", {"alpha": args.quantile})
        return args.estimator, params, gate
    if default is not None and default.estimator == args.estimator:
        params = {**default.params, **params}
        return (
            args.estimator,
            params,
            Gate(args.estimator, params, default.rule, default.rule_params),
        )
    return args.estimator, params, None


def build_cli_gate(
    bundle: Any,
    task: str,
    name: str | None,
    params: dict[str, Any],
    gate: Gate | None,
    seed: int = 0,
    calib_demos: int = 30,
    command: str = "aril",
) -> tuple[Any, Estimator | None, Threshold | None]:
    """``(bundle, estimator, threshold)`` for what :func:`gate_from_args` returned.

    A baseline network the gate needs and the bundle lacks is trained first (the returned
    bundle has it); a calibrated rule collects ``calib_demos`` held-out expert
    demonstrations at ``seed``.
    """
    # Training a missing baseline loads torch; only the commands that need it pay for it.
    from aril.gate.fitting import train_baselines

    if name is None:
        return bundle, None, None
    missing = missing_networks(Gate(name, params), bundle)
    if missing:
        print(
            f"{command}: the bundle has no {', '.join(missing)} network; training it now",
            file=sys.stderr,
        )
        bundle = train_baselines(bundle, missing)
    if gate is None:
        return bundle, make_estimator(name, bundle, **params), None
    calib = None
    if gate.rule in CALIBRATED_RULES:
        demos = collect(task, calib_demos, seed, stream=CALIBRATION_STREAM)
        calib = Calibration.from_dataset(demos)
    est, thr = build_gate(gate, bundle, calib)
    return bundle, est, thr
