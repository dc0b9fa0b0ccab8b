"""``aril bench``'s step timer for any family: the env's ``step``, its physics alone and
aril's lean step, timed on the same states through the family interface alone.

Each control step of an expert episode is run three times from one snapshot: the lean step
(:meth:`~aril.tasks.protocol.TaskEnv.advance`), which shows what actuation it wrote
(``ctrl`` and the mocap pose); then the env's gymnasium ``step``; then that actuation and
``mj_step`` x the env's ``frame_skip`` alone (only the ``mj_step`` is timed). The lean step
is then run once more, untimed, to leave the state the next step starts from.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import mujoco


class DefaultStepTimer:
    """Times one task's steps (see the module docstring); ``trial(seed)`` runs one episode.

    Args:
        task: the :class:`aril.tasks.Task`.
        steps: at most this many expert steps an episode.
        clock: the timer.
    """

    def __init__(self, task: Any, steps: int, clock: Callable[[], float] = time.perf_counter):
        self.task, self.steps, self.clock = task, int(steps), clock
        self.env = task.make_env()
        self.substeps = int(getattr(self.env, "frame_skip", 1))
        """``mj_step`` calls of one control step (the env's ``frame_skip``, else 1)."""

    def trial(self, seed: int) -> tuple[float, float, float]:
        """One episode: mean microseconds per step of ``step()``, ``mj_step``, ``advance``."""
        env, task, clock = self.env, self.task, self.clock
        env.reset(options={"instance": task.sample_instance(int(seed))})
        m, d = env.model, env.data
        t_env = t_phys = t_lean = 0.0
        n = 0
        solved = False
        while n < self.steps and not solved:
            a = task.clip_action(task.expert(env.flat_state()))
            snap = env.snapshot()
            t = clock()
            env.advance(a)
            t_lean += clock() - t
            ctrl, mocap_pos, mocap_quat = d.ctrl.copy(), d.mocap_pos.copy(), d.mocap_quat.copy()
            env.restore(snap)
            t = clock()
            env.step(a)
            t_env += clock() - t
            env.restore(snap)
            d.ctrl[:], d.mocap_pos[:], d.mocap_quat[:] = ctrl, mocap_pos, mocap_quat
            t = clock()
            mujoco.mj_step(m, d, nstep=self.substeps)
            t_phys += clock() - t
            env.restore(snap)
            _, solved, _ = env.advance(a)
            n += 1
        if n == 0:
            raise ValueError(f"task {task.name!r}: the step timer ran no step (steps={self.steps})")
        return t_env / n * 1e6, t_phys / n * 1e6, t_lean / n * 1e6


def overhead_main(
    argv: Sequence[str] | None,
    description: str,
    tasks: Iterable[str],
    measure: Callable[..., dict[str, float]],
    steps: Sequence[tuple[str, str]],
    *,
    episodes: int,
    repeats: int,
    canonical: Callable[[str], str] = str,
) -> None:
    """A family's overhead command: parse ``tasks --episodes --steps --repeats``, run
    ``measure(task, episodes=, steps=, repeats=)`` on each task and print one row a task.

    ``steps`` are the ``(label, key)`` pairs of the steps ``measure`` timed beside the physics:
    a row gives ``physics_s`` and each ``<key>_s`` in milliseconds, then each
    ``<key>_ratio`` (over the physics). ``canonical`` gives the name a row prints for a task
    name (an alias's own name)."""
    tasks = list(tasks)
    p = argparse.ArgumentParser(description=description)
    p.add_argument("tasks", nargs="*", default=tasks, help="task names (default: all)")
    p.add_argument("--episodes", type=int, default=episodes)
    p.add_argument("--steps", type=int, default=None, help="default: the task's max_steps")
    p.add_argument("--repeats", type=int, default=repeats)
    args = p.parse_args(argv)
    first = max(len("task"), *(len(canonical(t)) for t in args.tasks)) + 2
    columns = [("physics ms", "physics_s")] + [(f"{h} ms", f"{k}_s") for h, k in steps]
    columns += [(f"{h}/phys", f"{k}_ratio") for h, k in steps]
    cols = [(h, k, max(len(h) + 2, 9)) for h, k in columns]
    print(f"{'task':<{first}}" + "".join(f"{h:>{w}}" for h, _, w in cols))
    for task in args.tasks:
        r = measure(task, episodes=args.episodes, steps=args.steps, repeats=args.repeats)
        cells = (
            f"{r[k] * 1e3:>{w}.3f}" if k.endswith("_s") else f"{r[k]:>{w}.2f}" for _, k, w in cols
        )
        print(f"{canonical(task):<{first}}" + "".join(cells))


__all__ = ["DefaultStepTimer", "overhead_main"]
