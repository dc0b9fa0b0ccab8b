"""``aril expert-check`` and ``aril collect`` (from the expert, or from a Minari dataset)."""

from __future__ import annotations

import argparse
import sys

from aril.cli import non_negative_int, positive_int, print_json, task_name
from aril.data.demos import collect, expert_check
from aril.data.minari import load_minari


def register(sub: argparse._SubParsersAction) -> None:
    """Add the demonstration commands."""
    p = sub.add_parser("expert-check", help="measure the scripted expert of a task")
    p.add_argument(
        "--task",
        type=task_name,
        required=True,
        help="a registered task: pick_and_place, mw_reach, rs_lift, or a plug-in's",
    )
    p.add_argument("--episodes", type=positive_int, default=100)
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument(
        "--takeover",
        action="store_true",
        help="disturb 5-30 steps first, then let the expert take over",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(handler=_expert_check)

    p = sub.add_parser("collect", help="collect expert demonstrations into a dataset file")
    # --task and --episodes are required unless --from-minari reads the demonstrations
    # instead; argparse cannot say "required unless", so _collect checks (with p.error, to
    # fail exactly as a missing required argument does).
    p.add_argument("--task", type=task_name, help="required unless --from-minari")
    p.add_argument("--episodes", type=positive_int, help="required unless --from-minari")
    p.add_argument("--seed", type=non_negative_int, default=None, help="default 0")
    p.add_argument("--out", required=True, help="output .npz file (written atomically)")
    p.add_argument(
        "--no-randomize-gripper",
        action="store_true",
        help="start the gripper at its fixed point instead of after 20 random actions",
    )
    p.add_argument(
        "--from-minari",
        metavar="NAME",
        help="read the demonstrations from the local Minari dataset NAME (written by `aril "
        "export`) instead of collecting them; with --task, the task it must be for",
    )
    p.set_defaults(handler=_collect, collect_parser=p)


def _expert_check(args: argparse.Namespace) -> int:
    res = expert_check(
        args.task,
        args.episodes,
        seed=args.seed,
        takeover=args.takeover,
        progress=sys.stderr.isatty(),
    )
    if args.json:
        print_json(res)
    else:
        mode = "after takeover" if args.takeover else "from reset"
        print(
            f"{res['task']}: expert success {res['success_rate']:.3f} over "
            f"{res['episodes']} episodes {mode}; mean {res['mean_steps']:.1f} steps "
            f"(max {res['max_steps']}, budget {res['expert_budget']})"
        )
    return 0


def _collect(args: argparse.Namespace) -> int:
    parser: argparse.ArgumentParser = args.collect_parser
    if args.from_minari is not None:
        given = [
            opt
            for opt, present in (
                ("--episodes", args.episodes is not None),
                ("--seed", args.seed is not None),
                ("--no-randomize-gripper", args.no_randomize_gripper),
            )
            if present
        ]
        if given:  # collection options would be silently ignored: refuse them
            parser.error(f"{', '.join(given)}: not allowed with --from-minari")
        return _collect_from_minari(args)
    missing = [opt for opt in ("--task", "--episodes") if getattr(args, opt[2:]) is None]
    if missing:
        parser.error(
            f"the following arguments are required: {', '.join(missing)} (or --from-minari NAME)"
        )

    ds = collect(
        args.task,
        args.episodes,
        0 if args.seed is None else args.seed,
        randomize_gripper=not args.no_randomize_gripper,
        progress=True,
    )
    path = ds.save(args.out)
    print(
        f"wrote {len(ds)} demonstrations ({ds.n_transitions} transitions, "
        f"{ds.metadata['failed_demos']} failed and redrawn) to {path}"
    )
    return 0


def _collect_from_minari(args: argparse.Namespace) -> int:
    ds = load_minari(args.from_minari, task=args.task)
    path = ds.save(args.out)
    print(
        f"wrote {len(ds)} {ds.task} demonstrations ({ds.n_transitions} transitions) "
        f"from Minari dataset {args.from_minari} to {path}"
    )
    return 0
