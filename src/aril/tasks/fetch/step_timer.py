"""The Fetch family's step timer: gymnasium-robotics' ``step()``, raw ``mj_step`` and aril's
lean step on the same states (``aril bench``'s ``env_step_us``, ``physics_step_us``,
``env_overhead_ratio``)."""

from __future__ import annotations

import time

import mujoco
import numpy as np

from aril.tasks.fetch.instances import TaskInstance
from aril.tasks.registry import get_task


class FetchStepTimer:
    """``step()`` of gymnasium-robotics, raw ``mj_step`` and aril's lean step on the same states.

    A trial is one episode as aril runs them: an instance's 20 gripper-randomising actions,
    then the expert until the task is solved (at most ``steps`` more steps), so that the
    physics is the usual mix of free motion and contact (grasp, carry, place). Each control
    step is run three times from one saved simulator state: gymnasium-robotics' ``step()``,
    then its ``_set_action`` + ``mj_step`` alone (only the ``mj_step`` is timed), then
    :meth:`aril.tasks.fetch.env.TaskEnv.advance`, which leaves the state the next step starts
    from. All three see identical physics.
    """

    def __init__(self, task: str, steps: int, clock=time.perf_counter) -> None:
        self.task, self.steps, self.clock = task, steps, clock
        spec = get_task(task)
        self.env = spec.make_env()
        self.expert = spec.expert
        u = self.env.unwrapped
        self.spec = mujoco.mjtState.mjSTATE_INTEGRATION
        self.snap = np.empty(mujoco.mj_stateSize(u.model, self.spec))

    def trial(self, seed: int) -> tuple[float, float, float]:
        """One episode: mean microseconds per step of ``step()``, ``mj_step``, ``advance``."""
        env, u = self.env, self.env.unwrapped
        m, d, snap, spec, nstep = u.model, u.data, self.snap, self.spec, u.n_substeps
        inst = get_task(self.task).sample_instance(seed)
        env.reset(options={"instance": TaskInstance(self.task, inst.cube_xy, inst.goal)})
        scripted = list(inst.gripper_actions)
        clock = self.clock
        t_env = t_phys = t_lean = 0.0
        n = 0
        solved = False
        while n < len(scripted) + self.steps and not solved:
            a = scripted[n] if n < len(scripted) else self.expert(env.flat_state())
            a = np.clip(np.asarray(a, dtype=np.float64), -1.0, 1.0)
            mujoco.mj_getState(m, d, snap, spec)
            t = clock()
            u.step(a)
            t_env += clock() - t
            # Back to the saved state, its kinematics recomputed (the actuation reads them).
            mujoco.mj_setState(m, d, snap, spec)
            mujoco.mj_forward(m, d)
            u._set_action(a)
            t = clock()
            mujoco.mj_step(m, d, nstep=nstep)
            t_phys += clock() - t
            mujoco.mj_setState(m, d, snap, spec)
            mujoco.mj_forward(m, d)
            t = clock()
            _, solved, _ = env.advance(a)
            t_lean += clock() - t
            solved = solved and n >= len(scripted)
            n += 1
        return t_env / n * 1e6, t_phys / n * 1e6, t_lean / n * 1e6
