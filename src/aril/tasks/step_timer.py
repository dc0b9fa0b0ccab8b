"""``aril bench``'s step timer for any family: the env's ``step``, its physics alone and
aril's lean step, timed on the same states through the family interface alone.

Each control step of an expert episode is run three times from one snapshot: the lean step
(:meth:`~aril.tasks.protocol.TaskEnv.advance`), which shows what actuation it wrote
(``ctrl`` and the mocap pose); then the env's gymnasium ``step``; then that actuation and
``mj_step`` x the env's ``frame_skip`` alone (only the ``mj_step`` is timed). The lean step
is then run once more, untimed, to leave the state the next step starts from.
"""

from __future__ import annotations

import time
from collections.abc import Callable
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


__all__ = ["DefaultStepTimer"]
