"""``aril render``: a video of monitored rollouts, and a picture strip of a caught failure."""

from __future__ import annotations

import argparse
import sys

from aril.cli import non_negative_int, positive_int, print_json, task_name
from aril.cli.gates import add_gate_arguments, build_cli_gate, gate_from_args, positive_float
from aril.gate.monitor import Monitor
from aril.tasks import get_task


def _even_size(text: str) -> int:
    v = positive_int(text)
    if v < 64 or v % 2:
        raise argparse.ArgumentTypeError(f"must be an even number of pixels >= 64, got {v}")
    return v


def _fps(text: str) -> float:
    v = positive_float(text)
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
    add_gate_arguments(
        p,
        "the task's Table 1 5-step gate: dae_rollout:horizon=5/multiple:k=6 on "
        "pick_and_place, k=1.1 on stack2",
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


def _render(args: argparse.Namespace) -> int:
    # Lazy: aril.learn.bundle loads torch (through aril.learn.nets); the command line starts without
    # it.
    from aril.learn.bundle import ModelBundle

    # Lazy: aril.render loads matplotlib, Pillow, imageio and the MuJoCo envs, which only
    # this command needs, not every start of the command line.
    from aril.render import check_writable, render_rollouts, video_format, write_failure_strip

    if args.out is None and args.strip is None:
        raise ValueError("nothing to write: give --out FILE.mp4|FILE.gif, --strip FILE.png or both")
    if args.out is not None:
        video_format(args.out)  # an unknown extension fails before any work
    if args.strip is not None and not args.strip.lower().endswith(".png"):
        raise ValueError(f"{args.strip}: --strip writes a .png file")
    name, params, gate = gate_from_args(args, default=get_task(args.task).default_gate())
    bundle = ModelBundle.load(args.model, task=args.task)
    for path in (args.out, args.strip):  # an unwritable path fails before any training
        if path is not None:
            check_writable(path)
    if gate is None:
        print(
            f"aril render: no threshold rule for {name} (--multiple K, --quantile ALPHA or "
            "--gate SPEC): the trace has no threshold and never alarms",
            file=sys.stderr,
        )

    def monitor() -> Monitor:
        # A fresh monitor per output, so that the strip does not depend on what the video
        # scored (a stochastic estimator's draws); only the first call trains a baseline.
        nonlocal bundle
        bundle, estimator, threshold = build_cli_gate(
            bundle, args.task, name, params, gate, args.seed, args.calib_demos, "aril render"
        )
        return Monitor.from_parts(bundle, estimator, threshold)

    progress = not args.no_progress and not args.json and sys.stderr.isatty()
    video = strip = None
    if args.out is not None:
        m = monitor()
        video = render_rollouts(
            bundle,
            args.out,
            episodes=args.episodes,
            seed=args.seed,
            monitor=m,
            width=args.width,
            height=args.height,
            fps=args.fps,
            progress=progress,
        )
    if args.strip is not None:
        m = monitor()
        strip = write_failure_strip(
            bundle,
            args.strip,
            seed=args.seed,
            search=args.strip_search,
            n_frames=args.strip_frames,
            monitor=m,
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
