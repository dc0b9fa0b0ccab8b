"""``aril render``: a video of monitored rollouts, and a picture strip of a caught failure."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from aril.cli import non_negative_int, positive_int, print_json, task_name
from aril.cli.gates import fraction as _fraction
from aril.cli.gates import positive_float as _positive_float


def _even_size(text: str) -> int:
    v = positive_int(text)
    if v < 64 or v % 2:
        raise argparse.ArgumentTypeError(f"must be an even number of pixels >= 64, got {v}")
    return v


def _fps(text: str) -> float:
    v = _positive_float(text)
    if v > 60:
        raise argparse.ArgumentTypeError(f"must be at most 60 frames per second, got {text}")
    return v


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``render``."""
    p = sub.add_parser(
        "render",
        help="video of monitored rollouts with the uncertainty trace and expert takeovers",
        description="Run the policy under the monitor on test instances and render it: "
        "each frame shows the uncertainty trace so far and the threshold; after an alarm "
        "the scripted expert finishes the episode. Optionally also a PNG of a failure the "
        "monitor caught.",
    )
    p.add_argument("--model", required=True, help="model bundle directory")
    p.add_argument("--task", type=task_name, required=True)
    p.add_argument("--episodes", type=positive_int, default=3, help="episodes (default 3)")
    p.add_argument(
        "--seed",
        type=non_negative_int,
        default=0,
        help="test-set seed: 0 is the fixed held-out set (the instances of aril evaluate)",
    )
    p.add_argument("--out", help="video file: .mp4 (libx264) or .gif (written atomically)")
    p.add_argument(
        "--strip",
        metavar="FILE.png",
        help="also write a PNG of frames of a failure the monitor caught: the first test "
        "instance the policy fails alone on, with an alarm at step 1 or later (400x300 tiles)",
    )
    p.add_argument(
        "--strip-frames", type=positive_int, default=6, help="frames in the strip (default 6)"
    )
    p.add_argument(
        "--strip-search",
        type=positive_int,
        default=100,
        metavar="N",
        help="test instances to search for a caught failure (default 100)",
    )
    p.add_argument("--estimator", help="dae, dae_rollout (default), mc_dropout or ensemble")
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
        help="alarm above this multiple of the train-set mean score (default: the paper's "
        "Table 3 value, 6 for dae_rollout on 1 cube, 1.1 on 2 cubes)",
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
        "--width", type=_even_size, default=480, help="camera width of the video (default 480)"
    )
    p.add_argument(
        "--height",
        type=_even_size,
        default=360,
        help="camera height of the video (default 360; the trace panel adds a third)",
    )
    p.add_argument("--fps", type=_fps, default=10.0, help="video frames per second (default 10)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(handler=_render)


def _gate_from_args(
    args: argparse.Namespace,
) -> tuple[str, dict[str, Any], str, dict[str, Any]]:
    """``(estimator, params, rule, rule_params)`` from the flags, as ``aril evaluate`` reads
    them, with the default gate where a flag is absent."""
    from aril.render import DEFAULT_ESTIMATOR

    name = args.estimator or DEFAULT_ESTIMATOR
    params: dict[str, Any] = {}
    if args.horizon is not None or args.exclude_current:
        if name != "dae_rollout":
            raise ValueError(f"--horizon/--exclude-current apply to dae_rollout, not {name!r}")
        if args.horizon is not None:
            params["horizon"] = args.horizon
        if args.exclude_current:
            params["include_current"] = False
    if args.passes is not None:
        if name != "mc_dropout":
            raise ValueError(f"--passes applies to mc_dropout, not {name!r}")
        params["passes"] = args.passes
    if name == "mc_dropout":
        params["seed"] = args.seed
    if args.quantile is not None:
        return name, params, "quantile", {"alpha": args.quantile, "calib_demos": args.calib_demos}
    return name, params, "multiple", {"k": args.multiple}


def _render(args: argparse.Namespace) -> int:
    from aril.bundle import BASELINES, ModelBundle
    from aril.render import render_rollouts, resolve_gate, video_format, write_failure_strip

    if args.out is None and args.strip is None:
        raise ValueError("nothing to write: give --out FILE.mp4|FILE.gif, --strip FILE.png or both")
    if args.out is not None:
        video_format(args.out)  # an unknown extension fails before any work
    if args.strip is not None and not args.strip.lower().endswith(".png"):
        raise ValueError(f"{args.strip}: --strip writes a .png file")
    estimator, params, rule, rule_params = resolve_gate(args.task, *_gate_from_args(args))
    bundle = ModelBundle.load(args.model, task=args.task)
    if estimator in BASELINES and getattr(bundle, estimator) is None:
        print(
            f"aril render: the bundle has no {estimator} network; training it now",
            file=sys.stderr,
        )
    gate = {
        "estimator": estimator,
        "estimator_params": params,
        "rule": rule,
        "rule_params": rule_params,
    }
    progress = not args.no_progress and not args.json and sys.stderr.isatty()
    video = strip = None
    if args.out is not None:
        video = render_rollouts(
            bundle,
            args.out,
            episodes=args.episodes,
            seed=args.seed,
            width=args.width,
            height=args.height,
            fps=args.fps,
            progress=progress,
            **gate,
        )
    if args.strip is not None:
        strip = write_failure_strip(
            bundle,
            args.strip,
            seed=args.seed,
            search=args.strip_search,
            n_frames=args.strip_frames,
            **gate,
        )
    if args.json:
        print_json({"video": video, "strip": strip})
        return 0
    if video is not None:
        eps = video["episodes"]
        by_policy = sum(e["solved_by"] == "policy" for e in eps)
        alarms = [e for e in eps if e["alarm_step"] is not None]
        caught = sum(e["policy_alone_solved"] is False for e in alarms)
        print(
            f"wrote {_count(len(eps), 'episode')} to {video['out']} ({video['frames']} "
            f"frames, {video['duration_s']:.1f} s at {video['fps']:g} fps) in "
            f"{video['seconds']['total']:.1f} s ({video['frames_per_s']:.1f} frames/s): the "
            f"policy solved {by_policy}; the monitor alarmed in {len(alarms)} (the policy "
            f"alone would have failed in {caught}) and the expert then solved "
            f"{sum(e['solved_by'] == 'expert' for e in eps)}"
        )
    if strip is not None:
        print(
            f"wrote a failure strip to {strip['out']}: test instance {strip['instance_seed']}, "
            f"alarm at step {strip['alarm_step']}, the policy alone failed in "
            f"{strip['steps']} steps"
        )
    return 0
