"""``aril train`` and ``aril evaluate``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from aril.cli import non_negative_int, positive_int, print_json, task_name
from aril.cli.gates import add_gate_arguments, build_cli_gate, gate_from_args
from aril.data.demos import DemoDataset, collect
from aril.learn.config import TrainConfig, parse_override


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
    add_gate_arguments(p, "no estimator")
    p.add_argument("--envs", type=positive_int, default=8, help="envs stepped in lockstep")
    p.add_argument("--traces", action="store_true", help="include per-step traces in --json")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(handler=_evaluate)


def _train(args: argparse.Namespace) -> int:
    from aril.gate.fitting import fit  # lazy: torch loads only for the commands that train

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
    from aril.learn.train import dynamics_error  # lazy: loads torch

    held = collect(bundle.task, n, seed, stream=DYNAMICS_CHECK_STREAM)
    return {str(k): v for k, v in dynamics_error(bundle, held).items()}


def _evaluate(args: argparse.Namespace) -> int:
    from aril.learn.bundle import ModelBundle  # lazy: loads torch
    from aril.loop.evaluate import evaluate_policy  # lazy: with the bundle

    bundle = ModelBundle.load(args.model, task=args.task)
    name, params, gate = gate_from_args(args)
    bundle, estimator, threshold = build_cli_gate(
        bundle, args.task, name, params, gate, args.seed, args.calib_demos, "aril evaluate"
    )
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
