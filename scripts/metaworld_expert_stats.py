"""How well, and in how many steps, Meta-World's scripted experts solve aril's six tasks.

Per task:

- **From reset**: the expert on instances of seeds ``0 .. episodes-1``, each until solved or
  Meta-World's horizon (500 steps): success rate, mean / 95th percentile / max steps to
  success, and the step budget the rule of :mod:`aril.tasks.metaworld.specs` gives
  (``ceil(1.25 * max / 10) * 10``).
- **After a takeover**: on instances of other seeds, optionally some expert steps first, then
  5-30 disturbed steps, either uniform random actions or the expert's action plus
  N(0, 0.5) noise (alternating), then the expert with the task's full budget: success rate
  and mean expert steps, per kind of disturbance. Episodes solved before the takeover are
  counted apart (there is nothing to demonstrate).

The experts are :func:`aril.tasks.metaworld.experts.make_expert`'s, with their takeover
recoveries unless ``--no-recover``.

Run: ``MUJOCO_GL=egl .venv/bin/python scripts/metaworld_expert_stats.py [TASK ...]``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Sequence

import numpy as np

from aril.tasks.metaworld.env import MetaWorldEnv
from aril.tasks.metaworld.experts import make_expert
from aril.tasks.metaworld.specs import SPECS, get_spec

HORIZON = 500
"""Meta-World's ``max_path_length``: the longest an expert runs from reset here."""

BUDGET_MARGIN = 1.25
"""The step budget is the largest step count from reset times this, rounded up to 10."""


def budget_rule(max_steps: int) -> int:
    """The spec's step budget for an expert whose longest success took ``max_steps``."""
    return int(math.ceil(BUDGET_MARGIN * max_steps / 10.0) * 10)


def run_expert(env: MetaWorldEnv, expert, state: np.ndarray, budget: int) -> tuple[bool, int]:
    """The expert from the env's current state, for at most ``budget`` steps.

    Returns:
        ``(solved, steps taken)``.
    """
    for t in range(1, budget + 1):
        state, solved, _ = env.advance(expert(state))
        if solved:
            return True, t
    return False, budget


def from_reset(task: str, episodes: int, recover: bool = True) -> dict[str, float]:
    """The expert from reset on seeds ``0 .. episodes-1``."""
    env = MetaWorldEnv(task, max_steps=HORIZON)
    expert = make_expert(task, recover=recover)
    steps, solved = [], 0
    for seed in range(episodes):
        s, _ = env.reset(seed=seed)
        ok, t = run_expert(env, expert, s, HORIZON)
        solved += ok
        if ok:
            steps.append(t)
    env.close()
    arr = np.array(steps if steps else [0])
    return {
        "success": solved / episodes,
        "mean": float(arr.mean()),
        "p95": float(np.percentile(arr, 95)),
        "max": int(arr.max()),
    }


def after_takeover(
    task: str,
    episodes: int,
    budget: int,
    first_seed: int,
    prefix_max: int,
    disturb: tuple[int, int],
    noise_std: float,
    recover: bool = True,
) -> dict[str, dict[str, float]]:
    """The expert after a disturbance (see the module docstring), per kind of disturbance."""
    env = MetaWorldEnv(task, max_steps=HORIZON)
    expert = make_expert(task, recover=recover)
    rng = np.random.default_rng(first_seed)
    out: dict[str, dict[str, list]] = {
        k: {"solved": [], "steps": [], "pre_solved": []} for k in ("uniform", "noisy")
    }
    for i in range(episodes):
        kind = "uniform" if i % 2 == 0 else "noisy"
        s, _ = env.reset(seed=first_seed + i)
        pre_solved = False
        for _ in range(int(rng.integers(0, prefix_max + 1))):
            s, pre_solved, _ = env.advance(expert(s))
            if pre_solved:
                break
        if not pre_solved:
            for _ in range(int(rng.integers(disturb[0], disturb[1] + 1))):
                if kind == "uniform":
                    a = rng.uniform(-1.0, 1.0, 4)
                else:
                    a = np.clip(expert(s) + rng.normal(0.0, noise_std, 4), -1.0, 1.0)
                s, pre_solved, _ = env.advance(a)
                if pre_solved:
                    break
        if pre_solved:
            out[kind]["pre_solved"].append(1)
            continue
        ok, t = run_expert(env, expert, s, budget)
        out[kind]["solved"].append(ok)
        if ok:
            out[kind]["steps"].append(t)
    env.close()
    result = {}
    for kind, r in out.items():
        n = len(r["solved"])
        result[kind] = {
            "episodes": n,
            "success": float(np.mean(r["solved"])) if n else float("nan"),
            "mean_steps": float(np.mean(r["steps"])) if r["steps"] else float("nan"),
            "max_steps": int(max(r["steps"])) if r["steps"] else 0,
            "pre_solved": len(r["pre_solved"]),
        }
    return result


def main(argv: Sequence[str] | None = None) -> int:
    """Print the statistics; the exit status is 1 if a task misses its targets."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("tasks", nargs="*", default=list(SPECS), help="task names (default: all)")
    p.add_argument("--episodes", type=int, default=200, help="episodes from reset")
    p.add_argument("--takeovers", type=int, default=200, help="episodes with a takeover")
    p.add_argument(
        "--takeover-seed", type=int, default=100_000, help="first instance seed of takeovers"
    )
    p.add_argument(
        "--budget", type=int, default=None, help="expert budget after a takeover (default: spec)"
    )
    p.add_argument(
        "--prefix-max", type=int, default=0, help="at most this many expert steps before disturbing"
    )
    p.add_argument("--disturb-min", type=int, default=5)
    p.add_argument("--disturb-max", type=int, default=30)
    p.add_argument("--noise-std", type=float, default=0.5)
    p.add_argument(
        "--no-recover", action="store_true", help="Meta-World's policies alone (no recoveries)"
    )
    args = p.parse_args(argv)
    recover = not args.no_recover

    missed = False
    for task in args.tasks:
        spec = get_spec(task)
        t0 = time.perf_counter()
        r = from_reset(spec.name, args.episodes, recover)
        budget = spec.max_steps if args.budget is None else args.budget
        k = after_takeover(
            spec.name,
            args.takeovers,
            budget,
            args.takeover_seed,
            args.prefix_max,
            (args.disturb_min, args.disturb_max),
            args.noise_std,
            recover,
        )
        target = 0.90 if spec.name == "mw_door_open" else 0.95
        print(
            f"{spec.name} ({spec.env_name}): from reset, {args.episodes} episodes: success "
            f"{r['success']:.3f} (target {target:.2f}), steps to success mean {r['mean']:.1f}, "
            f"p95 {r['p95']:.0f}, max {r['max']} -> budget rule {budget_rule(r['max'])} "
            f"(spec: {spec.max_steps})"
        )
        for kind, v in k.items():
            print(
                f"    after takeover ({kind}, budget {budget}): {v['episodes']} episodes, "
                f"success {v['success']:.3f} (target 0.90), expert steps mean "
                f"{v['mean_steps']:.1f}, max {v['max_steps']}; {v['pre_solved']} solved before "
                "the takeover"
            )
            missed |= not v["success"] >= 0.90
        missed |= not r["success"] >= target
        print(f"    ({time.perf_counter() - t0:.1f} s)")
        sys.stdout.flush()
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
