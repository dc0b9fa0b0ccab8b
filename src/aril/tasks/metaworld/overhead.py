"""What a control step costs beyond MuJoCo's own physics: ``env_overhead_ratio``.

``env_overhead_ratio`` = time of one control step / time of its physics alone (``mj_step``
x ``frame_skip``), measured on the same action sequences from the same instances: the lean
step (:meth:`~aril.tasks.metaworld.env.MetaWorldEnv.advance`), aril's gymnasium step with
Meta-World's reward (:meth:`~aril.tasks.metaworld.env.MetaWorldEnv.step`) and Meta-World's
own ``step``. Run ``python -m aril.tasks.metaworld.overhead`` (``--help`` for options).
"""

from __future__ import annotations

import pickle
import time
from collections.abc import Sequence
from typing import Any

import metaworld
import mujoco
import numpy as np
from metaworld.env_dict import ALL_V3_ENVIRONMENTS

from aril.tasks.metaworld.env import MetaWorldEnv, MetaWorldInstance, sample_instance
from aril.tasks.metaworld.experts import make_expert
from aril.tasks.metaworld.specs import SPECS, get_spec
from aril.tasks.step_timer import overhead_main


def _raw_env(task: str, inst: MetaWorldInstance) -> Any:
    """A plain Meta-World env holding ``inst`` (MT1's way: set_task, then reset)."""
    spec = get_spec(task)
    cls = ALL_V3_ENVIRONMENTS[spec.env_name]
    raw = cls()
    data = {"env_cls": cls, "rand_vec": np.array(inst.rand_vec), "partially_observable": False}
    raw.set_task(metaworld.Task(env_name=spec.env_name, data=pickle.dumps(data)))
    return raw


def _episode_actions(
    env: MetaWorldEnv, inst: MetaWorldInstance, steps: int, noise: float, rng: np.random.Generator
) -> list[np.ndarray]:
    """The expert's actions plus N(0, noise) (clipped), for ``steps`` steps from ``inst``."""
    expert = make_expert(env.task_name)
    s, _ = env.reset(options={"instance": inst})
    actions = []
    for _ in range(steps):
        a = np.clip(expert(s) + rng.normal(0.0, noise, 4), -1.0, 1.0)
        actions.append(a)
        s, _, _ = env.advance(a)
    return actions


def measure(
    task: str,
    episodes: int = 4,
    steps: int | None = None,
    repeats: int = 5,
    noise: float = 0.3,
    seeds: Sequence[int] | None = None,
) -> dict[str, float]:
    """Seconds per control step of each method and the ratios to the physics alone.

    Args:
        task: aril or Meta-World task name.
        episodes: instances (seeds 0, 1, ...), one action sequence each.
        steps: steps per episode (default the task's ``max_steps``).
        repeats: each step's time is the fastest of this many runs.
        noise: standard deviation of the Gaussian noise on the expert's actions.
        seeds: the instances' seeds instead (``episodes`` is then their number).

    Returns:
        ``physics_s``, ``lean_s``, ``step_s``, ``metaworld_s`` (seconds per step) and
        ``lean_ratio``, ``step_ratio``, ``metaworld_ratio`` (each over ``physics_s``).
    """
    spec = get_spec(task)
    n = spec.max_steps if steps is None else int(steps)
    lean_env, gym_env = MetaWorldEnv(spec.name), MetaWorldEnv(spec.name)
    rng = np.random.default_rng(0)
    perf = time.perf_counter
    keys = ("physics_s", "lean_s", "step_s", "metaworld_s")
    total = dict.fromkeys(keys, 0.0)
    seeds = list(range(episodes)) if seeds is None else [int(x) for x in seeds]
    episodes = len(seeds)
    for seed in seeds:
        inst = sample_instance(spec.name, seed)
        actions = _episode_actions(lean_env, inst, n, noise, rng)
        mw_env, phys_env = _raw_env(spec.name, inst), _raw_env(spec.name, inst)
        # times[r, k, i]: repeat r, method k, step i. The four envs follow the same
        # trajectory, one step each in turn, so that load from elsewhere on the machine hits
        # all four alike; each step's fastest repeat is kept (noise only slows).
        times = np.empty((repeats, 4, n))
        for r in range(repeats):
            lean_env.reset(options={"instance": inst})
            gym_env.reset(options={"instance": inst})
            mw_env.reset()
            phys_env.reset()
            m, d, k = phys_env.model, phys_env.data, phys_env.frame_skip
            for i, a in enumerate(actions):
                # Physics alone: Meta-World's own actuation, then only mj_step is timed.
                phys_env.set_xyz_action(a[:3])
                d.ctrl[:] = (a[3], -a[3])
                t0 = perf()
                mujoco.mj_step(m, d, nstep=k)
                t1 = perf()
                lean_env.advance(a)
                t2 = perf()
                gym_env.step(a)
                t3 = perf()
                mw_env.step(a)
                t4 = perf()
                times[r, :, i] = (t1 - t0, t2 - t1, t3 - t2, t4 - t3)
        best = times.min(axis=0).sum(axis=1)
        for key, t in zip(keys, best, strict=True):
            total[key] += float(t)
        mw_env.close()
        phys_env.close()
    lean_env.close()
    gym_env.close()
    out = {key: t / (episodes * n) for key, t in total.items()}
    for key in ("lean", "step", "metaworld"):
        out[f"{key}_ratio"] = out[f"{key}_s"] / out["physics_s"]
    return out


class MetaWorldStepTimer:
    """``aril bench``'s step timer for a Meta-World task (:meth:`aril.tasks.Task.step_timer`):
    one episode of :func:`measure` per trial, Meta-World's own ``step`` as the env step."""

    def __init__(self, task: str, steps: int, clock: Any = time.perf_counter) -> None:
        # measure() keeps each step's fastest of its repeats; with one repeat a trial is one
        # pass, as the Fetch timer's (the clock argument is accepted for the interface).
        self.task, self.steps = task, min(int(steps), get_spec(task).max_steps)

    def trial(self, seed: int) -> tuple[float, float, float]:
        """Microseconds per step of Meta-World's ``step``, the physics alone, the lean step."""
        r = measure(self.task, steps=self.steps, repeats=1, seeds=[seed])
        return r["metaworld_s"] * 1e6, r["physics_s"] * 1e6, r["lean_s"] * 1e6


def main(argv: Sequence[str] | None = None) -> None:
    """Print the overhead table for the given (default: all six) tasks."""
    overhead_main(
        argv,
        __doc__.split("\n\n")[0],
        SPECS,
        measure,
        (("lean", "lean"), ("step", "step"), ("MW", "metaworld")),
        episodes=4,
        repeats=5,
        canonical=lambda t: get_spec(t).name,
    )


if __name__ == "__main__":
    main()
