"""What a robosuite control step costs beyond MuJoCo's own physics: ``env_overhead_ratio``.

``env_overhead_ratio`` = time of one control step / time of its physics alone (``mj_step`` x
25 substeps), measured on the same action sequences from the same instances, one step of each
method in turn: robosuite's own ``env.step``; aril's lean step with robosuite's controllers
(:class:`~aril.tasks.robosuite.env.RobosuiteEnv` with ``lean_control=False``: robosuite's
substep loop, without the reward and the observation dict); and aril's lean step with
:class:`~aril.tasks.robosuite.lean_control.LeanControl` (the default). The physics alone is
``mj_step(nstep=25)`` on a copy of each step's start state. Run
``python -m aril.tasks.robosuite.overhead`` (``--help`` for options).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np

from aril.tasks.robosuite.env import RobosuiteEnv
from aril.tasks.robosuite.experts import make_expert
from aril.tasks.robosuite.instances import RobosuiteInstance
from aril.tasks.robosuite.specs import ACTION_DIM, SPECS, get_spec
from aril.tasks.step_timer import overhead_main

_STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


def _episode_actions(
    env: RobosuiteEnv, inst: RobosuiteInstance, steps: int, noise: float, rng: np.random.Generator
) -> list[np.ndarray]:
    """The expert's actions plus N(0, noise) (clipped), for ``steps`` steps from ``inst``."""
    expert = make_expert(env.task_name)
    s, _ = env.reset(options={"instance": inst})
    actions = []
    for _ in range(steps):
        a = np.clip(expert(s) + rng.normal(0.0, noise, ACTION_DIM), -1.0, 1.0)
        actions.append(a)
        s, _, _ = env.advance(a)
    return actions


class _Timer:
    """The envs of a measurement, built once: the lean step (LeanControl), optionally the lean
    step with robosuite's controllers, and robosuite's own step; and a scratch ``MjData``
    for the physics alone."""

    METHODS = ("physics_s", "lean_s", "lean_rs_s", "robosuite_s")

    def __init__(self, task: str, steps: int, with_lean_rs: bool = True) -> None:
        spec = get_spec(task)
        self.task, self.steps = spec.name, int(steps)
        horizon = self.steps + 1
        self.lean = RobosuiteEnv(spec.name, max_steps=horizon)
        self.lean_rs = (
            RobosuiteEnv(spec.name, max_steps=horizon, lean_control=False) if with_lean_rs else None
        )
        self.ref = RobosuiteEnv(spec.name, max_steps=horizon)

    def close(self) -> None:
        for e in (self.lean, self.lean_rs, self.ref):
            if e is not None:
                e.close()

    def episode(
        self, seed: int, repeats: int, noise: float, rng: np.random.Generator
    ) -> np.ndarray:
        """Seconds per method (:data:`METHODS`) summed over one episode's steps, each step's
        fastest of ``repeats``."""
        inst = RobosuiteInstance(task=self.task, seed=seed)
        actions = _episode_actions(self.lean, inst, self.steps, noise, rng)
        envs = [e for e in (self.lean, self.lean_rs, self.ref) if e is not None]
        perf = time.perf_counter
        # times[r, k, i]: repeat r, method k, step i; the envs follow the same trajectory one
        # step each in turn, so that load from elsewhere on the machine hits all alike; each
        # step's fastest repeat is kept (noise only slows).
        times = np.zeros((repeats, 4, len(actions)))
        lean, lean_rs, ref = self.lean, self.lean_rs, self.ref
        for r in range(repeats):
            for e in envs:
                e.reset(options={"instance": inst})
            m = lean.model
            scratch = mujoco.MjData(m)
            buf = np.empty(mujoco.mj_stateSize(m, _STATE_SPEC))
            for i, a in enumerate(actions):
                # Physics alone: the step's start state (ctrl included) on a scratch MjData.
                mujoco.mj_getState(m, lean.data, buf, _STATE_SPEC)
                mujoco.mj_setState(m, scratch, buf, _STATE_SPEC)
                t0 = perf()
                mujoco.mj_step(m, scratch, nstep=lean._substeps)
                t1 = perf()
                lean.advance(a)
                t2 = perf()
                if lean_rs is not None:
                    lean_rs.advance(a)
                t3 = perf()
                ref.rs.step(a)
                t4 = perf()
                times[r, :, i] = (t1 - t0, t2 - t1, t3 - t2, t4 - t3)
        return times.min(axis=0).sum(axis=1)


def measure(
    task: str,
    episodes: int = 2,
    steps: int | None = None,
    repeats: int = 3,
    noise: float = 0.3,
    seeds: Sequence[int] | None = None,
) -> dict[str, float]:
    """Seconds per control step of each method and the ratios to the physics alone.

    Args:
        task: aril or robosuite task name.
        episodes: instances (seeds 0, 1, ...), one action sequence each.
        steps: steps per episode (default the task's ``max_steps``).
        repeats: each step's time is the fastest of this many runs.
        noise: standard deviation of the Gaussian noise on the expert's actions.
        seeds: the instances' seeds instead (``episodes`` is then their number).

    Returns:
        ``physics_s``, ``lean_s`` (LeanControl), ``lean_rs_s`` (robosuite's controllers),
        ``robosuite_s`` (``env.step``), seconds per step, and ``lean_ratio``,
        ``lean_rs_ratio``, ``robosuite_ratio`` (each over ``physics_s``).
    """
    spec = get_spec(task)
    n = spec.max_steps if steps is None else int(steps)
    timer = _Timer(spec.name, n)
    rng = np.random.default_rng(0)
    seeds = list(range(episodes)) if seeds is None else [int(x) for x in seeds]
    try:
        total = sum(timer.episode(seed, repeats, noise, rng) for seed in seeds)
    finally:
        timer.close()
    out = {key: float(t) / (len(seeds) * n) for key, t in zip(_Timer.METHODS, total, strict=True)}
    for key in ("lean", "lean_rs", "robosuite"):
        out[f"{key}_ratio"] = out[f"{key}_s"] / out["physics_s"]
    return out


class RobosuiteStepTimer:
    """``aril bench``'s step timer for a robosuite task (:meth:`aril.tasks.Task.step_timer`):
    one episode per trial (the expert's actions with noise, from the instance of the trial's
    seed), robosuite's own ``step`` as the env step. Its envs are built once."""

    def __init__(self, task: str, steps: int, clock: Any = time.perf_counter) -> None:
        # Each step's time is one pass (as the Meta-World timer's with one repeat); the
        # clock argument is accepted for the interface.
        self._timer = _Timer(task, min(int(steps), get_spec(task).max_steps), with_lean_rs=False)
        self._rng = np.random.default_rng(0)

    def trial(self, seed: int) -> tuple[float, float, float]:
        """Microseconds per step of robosuite's ``step``, the physics alone, the lean step."""
        t = self._timer.episode(seed, 1, 0.3, self._rng) / self._timer.steps
        return float(t[3] * 1e6), float(t[0] * 1e6), float(t[1] * 1e6)


def main(argv: Sequence[str] | None = None) -> None:
    """Print the overhead table for the given (default: all three) tasks."""
    overhead_main(
        argv,
        __doc__.split("\n\n")[0],
        SPECS,
        measure,
        (("lean", "lean"), ("lean(rs)", "lean_rs"), ("rs", "robosuite")),
        episodes=2,
        repeats=3,
        canonical=lambda t: get_spec(t).name,
    )


if __name__ == "__main__":
    main()
