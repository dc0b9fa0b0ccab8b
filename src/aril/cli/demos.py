"""``aril expert-check`` and ``aril collect``."""

from __future__ import annotations

import argparse
import sys

from aril.cli import non_negative_int, positive_int, print_json, task_name


def register(sub: argparse._SubParsersAction) -> None:
    """Add the demonstration commands."""
    p = sub.add_parser("expert-check", help="measure the scripted expert of a task")
    p.add_argument("--task", type=task_name, required=True, help="pick_and_place or stack2")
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
    p.add_argument("--task", type=task_name, required=True)
    p.add_argument("--episodes", type=positive_int, required=True)
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--out", required=True, help="output .npz file (written atomically)")
    p.add_argument(
        "--no-randomize-gripper",
        action="store_true",
        help="start the gripper at its fixed point instead of after 20 random actions",
    )
    p.set_defaults(handler=_collect)


def _expert_check(args: argparse.Namespace) -> int:
    from aril.data import expert_check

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
    from aril.data import collect

    ds = collect(
        args.task,
        args.episodes,
        args.seed,
        randomize_gripper=not args.no_randomize_gripper,
        progress=True,
    )
    path = ds.save(args.out)
    print(
        f"wrote {len(ds)} demonstrations ({ds.n_transitions} transitions, "
        f"{ds.metadata['failed_demos']} failed and redrawn) to {path}"
    )
    return 0
