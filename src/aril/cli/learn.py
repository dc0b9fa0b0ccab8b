"""``aril train`` and ``aril evaluate``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from aril.cli import gate_spec, non_negative_int, positive_int, print_json, task_name
from aril.settings import Gate
from aril.uncertainty import CALIBRATED_RULES, Calibration, build_gate, make_estimator


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not v > 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return v


def _fraction(text: str) -> float:
    v = _positive_float(text)
    if not v < 1:
        raise argparse.ArgumentTypeError(f"must be in (0, 1), got {text}")
    return v


def register(sub: argparse._SubParsersAction) -> None:
    """Add the learning commands."""
    p = sub.add_parser("train", help="train policy, dynamics and DAE on a demonstration file")
    p.add_argument("--demos", required=True, help="dataset .npz written by `aril collect`")
    p.add_argument("--out", required=True, help="model bundle directory (written atomically)")
    p.add_argument("--config", help="JSON file of TrainConfig fields (over the task defaults)")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one config field (value read as JSON), repeatable",
    )
    p.add_argument("--seed", type=non_negative_int, help="training seed (overrides the config)")
    p.add_argument(
        "--dynamics-check",
        type=non_negative_int,
        default=10,
        metavar="N",
        help="report the dynamics model's k-step open-loop error on N fresh expert "
        "demonstrations, never trained on (default 10; 0 skips it)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(handler=_train)

    p = sub.add_parser("evaluate", help="success rate and uncertainty on held-out test instances")
    p.add_argument("--model", required=True, help="model bundle directory")
    p.add_argument("--task", type=task_name, required=True)
    p.add_argument("--episodes", type=positive_int, default=50)
    p.add_argument(
        "--seed",
        type=non_negative_int,
        default=0,
        help="test-set seed: 0 is the fixed held-out set",
    )
    p.add_argument(
        "--gate",
        type=gate_spec,
        metavar="SPEC",
        help="estimator and threshold rule as ESTIMATOR[:k=v,...]/RULE[:k=v,...], e.g. "
        "dae_rollout:horizon=5/multiple:k=6 (instead of --estimator and a rule flag)",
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
        type=_positive_float,
        help="alarm above this multiple of the train-set mean score",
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
    p.add_argument("--envs", type=positive_int, default=8, help="envs stepped in lockstep")
    p.add_argument("--traces", action="store_true", help="include per-step traces in --json")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(handler=_evaluate)


def _train(args: argparse.Namespace) -> int:
    from aril.config import TrainConfig, parse_override
    from aril.data import DemoDataset
    from aril.train import fit

    ds = DemoDataset.load(args.demos)
    changes: dict = {}
    if args.config:
        cpath = Path(args.config)
        if not cpath.is_file():
            raise FileNotFoundError(f"{cpath}: no such config file")
        try:
            loaded = json.loads(cpath.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{cpath}: not valid JSON ({e})") from None
        if not isinstance(loaded, dict):
            raise ValueError(f"{cpath}: a config file must hold a JSON object")
        changes.update(loaded)
    changes.update(parse_override(item) for item in args.overrides)
    if args.seed is not None:
        changes["seed"] = args.seed
    config = TrainConfig.for_task(ds.task, **changes)
    bundle = fit(ds, config, progress=not args.no_progress)
    if args.dynamics_check:
        bundle.info["dynamics_error"] = _dynamics_check(bundle, args.dynamics_check, config.seed)
    path = bundle.save(args.out)
    info = bundle.info
    if args.json:
        print_json(
            {
                "out": str(path),
                "task": bundle.task,
                "config": config.to_dict(),
                "transitions": info["transitions"],
                "trajectories": info["trajectories"],
                "losses": info["losses"],
                "seconds": info["seconds"],
                "score_stats": bundle.score_stats,
                "dynamics_error": info.get("dynamics_error"),
            }
        )
    else:
        print(
            f"wrote a {bundle.task} model bundle to {path}: {info['trajectories']} "
            f"trajectories, {info['transitions']} transitions, trained in "
            f"{info['seconds']['total']:.1f} s (policy loss "
            f"{info['losses']['policy']['final_loss']:.4g})"
        )
        if "dynamics_error" in info:
            print("dynamics k-step open-loop error on held-out demonstrations (normalised MSE):")
            for k, e in info["dynamics_error"].items():
                print(
                    f"  k={k:>2}: model {e['model_mse']:.4g}, no change "
                    f"{e['no_change_mse']:.4g} (ratio {e['ratio']:.3f}, {e['starts']} starts)"
                )
    return 0


DYNAMICS_CHECK_STREAM = "dynamics-check"
"""Instance stream of the held-out demonstrations of ``aril train --dynamics-check``."""


def _dynamics_check(bundle, n: int, seed: int) -> dict[str, dict[str, float]]:
    from aril.data import collect
    from aril.train import dynamics_error

    held = collect(bundle.task, n, seed, stream=DYNAMICS_CHECK_STREAM)
    return {str(k): v for k, v in dynamics_error(bundle, held).items()}


def _evaluate_gate(args: argparse.Namespace) -> tuple[str | None, dict, Gate | None]:
    """What the evaluate flags ask for: an estimator name and params, and a gate when a
    threshold rule is given too."""
    if args.gate is not None:
        if args.estimator is not None or args.multiple is not None or args.quantile is not None:
            raise ValueError("--gate replaces --estimator, --multiple and --quantile")
        return args.gate.estimator, dict(args.gate.params), args.gate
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
        return None, {}, None
    params: dict = {}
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
    gate = None
    if args.multiple is not None:
        gate = Gate(args.estimator, params, "multiple", {"k": args.multiple})
    elif args.quantile is not None:
        gate = Gate(args.estimator, params, "quantile", {"alpha": args.quantile})
    return args.estimator, params, gate


def _evaluate(args: argparse.Namespace) -> int:
    from aril.bundle import ModelBundle
    from aril.data import collect
    from aril.evaluate import evaluate_policy
    from aril.train import train_baselines

    bundle = ModelBundle.load(args.model, task=args.task)
    name, params, gate = _evaluate_gate(args)
    estimator = threshold = None
    if name is not None:
        if name in ("mc_dropout", "ensemble") and getattr(bundle, name, True) is None:
            print(
                f"aril evaluate: the bundle has no {name} network; training it now",
                file=sys.stderr,
            )
            bundle = train_baselines(bundle, [name])
        if gate is None:
            estimator = make_estimator(name, bundle, **params)
        else:
            calib = None
            if gate.rule in CALIBRATED_RULES:
                demos = collect(args.task, args.calib_demos, args.seed, stream="calibration")
                calib = Calibration.from_dataset(demos)
            estimator, threshold = build_gate(gate, bundle, calib)
    res = evaluate_policy(
        bundle,
        args.task,
        args.episodes,
        seed=args.seed,
        estimator=estimator,
        threshold=threshold,
        n_envs=args.envs,
        progress=not args.json and sys.stderr.isatty(),
    )
    if args.json:
        print_json(res.to_dict(traces=args.traces))
        return 0
    print(
        f"{res.task}: success {res.success_rate:.3f} over {res.episodes} test instances "
        f"(seed {res.seed}) in {res.seconds:.1f} s"
    )
    if res.traces is not None:
        d = res.to_dict(traces=False)["uncertainty"]
        print(
            f"{res.estimator}: train-set mean {d['train_mean']:.4g}; mean peak on "
            f"successes {d['mean_peak_success']}, on failures {d['mean_peak_failure']}"
        )
        if threshold is not None:
            print(
                f"threshold {threshold.value:.4g} ({threshold.rule}): alarm in "
                f"{sum(d['alarmed'])} of {res.episodes} episodes"
            )
    return 0
