"""``TaskEnv``: a Fetch env with task instances, exact snapshots and aril's episode rules."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from aril.envs import TaskSpec
from aril.envs.instances import Snapshot, TaskInstance, sample_instance

_STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


class TaskEnv(gym.Wrapper):
    """A gymnasium-robotics Fetch env, wrapped for aril.

    What it adds to the underlying env (``FetchPickAndPlace-v4`` or ``aril/FetchStack2-v0``):

    - **Instances.** ``reset(seed=s)`` starts :func:`sample_instance` ``(task, s)``;
      ``reset(options={"instance": inst})`` starts a given :class:`TaskInstance`; a plain
      ``reset()`` draws the next instance seed from the last seed given.
    - **Episode rules.** An episode *terminates* at the first step where the task is solved
      (the paper's "task finished"), and is *truncated* after ``max_steps`` control steps.
    - **Exact state.** :meth:`snapshot` / :meth:`restore` capture and restore everything
      ``mj_step`` reads. Kinematics are recomputed (``mj_forward``) after every step, so the
      observation and the next step depend on that state alone: a restored env replays the
      same actions into bit-identical observations.
    - **Flat state.** :meth:`flat_state` is observation + achieved goal + desired goal as one
      float64 vector, in the order of ``spec.state_layout``.

    The randomising gripper actions of an instance run before step 0 and do not count as steps.
    """

    def __init__(
        self,
        spec: TaskSpec,
        randomize_gripper: bool = True,
        render_mode: str | None = None,
        max_steps: int | None = None,
        width: int = 480,
        height: int = 480,
    ) -> None:
        inner = gym.make(
            spec.gym_id, render_mode=render_mode, width=width, height=height,
            disable_env_checker=True,
        ).unwrapped
        super().__init__(inner)
        self.task = spec
        self.randomize_gripper = randomize_gripper
        self.max_steps = spec.max_steps if max_steps is None else int(max_steps)
        if self.max_steps <= 0:
            raise ValueError(f"max_steps must be positive, got {max_steps}")
        self.steps = 0
        self.instance: TaskInstance | None = None
        self._seed_rng = np.random.default_rng()
        u = self.env.unwrapped
        self._m, self._d = u.model, u.data
        self._cube_qpos_adr = [
            int(self._m.jnt_qposadr[mujoco.mj_name2id(self._m, mujoco.mjtObj.mjOBJ_JOINT,
                                                      f"object{k}:joint")])
            for k in range(spec.n_cubes)
        ]
        self._state_buf = np.empty(mujoco.mj_stateSize(self._m, _STATE_SPEC))

    # --- gymnasium API ------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode; see the class docstring for how the instance is chosen.

        Options: ``instance`` (a :class:`TaskInstance`), ``randomize_gripper`` (bool, for a
        sampled instance).
        """
        options = dict(options or {})
        inst = options.pop("instance", None)
        randomize = bool(options.pop("randomize_gripper", self.randomize_gripper))
        if options:
            raise ValueError(f"unknown reset options: {sorted(options)}")
        if inst is None:
            if seed is not None:
                self._seed_rng = np.random.default_rng(seed)
                inst_seed = int(seed)
            else:
                inst_seed = int(self._seed_rng.integers(0, 2**31 - 1))
            inst = sample_instance(self.task.name, inst_seed, randomize_gripper=randomize)
        elif not isinstance(inst, TaskInstance):
            raise TypeError(f"options['instance'] must be a TaskInstance, got {type(inst)}")
        elif inst.task != self.task.name:
            raise ValueError(
                f"instance is for task {inst.task!r}, but this env runs {self.task.name!r}"
            )
        self._apply(inst)
        return self.env.unwrapped._get_obs(), {"instance": inst}

    def step(self, action):
        """Apply one control action; terminated means solved, truncated means out of time."""
        self.physics_step(action)
        self.steps += 1
        u = self.env.unwrapped
        obs = u._get_obs()
        success = bool(u._is_success(obs["achieved_goal"], u.goal))
        reward = float(u.compute_reward(obs["achieved_goal"], u.goal, None))
        truncated = self.steps >= self.max_steps and not success
        if self.render_mode == "human":
            self.render()
        return obs, reward, success, truncated, {"is_success": success}

    def render(self):
        return self.env.unwrapped.render()

    # --- aril additions --------------------------------------------------------------------------

    def physics_step(self, action) -> None:
        """Run one control step (20 physics substeps) without touching the step counter."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (4,):
            raise ValueError(f"action must have shape (4,), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action has non-finite values: {a.tolist()}")
        u = self.env.unwrapped
        u._set_action(np.clip(a, -1.0, 1.0))
        mujoco.mj_step(self._m, self._d, nstep=u.n_substeps)
        u._step_callback()
        mujoco.mj_forward(self._m, self._d)

    def flat_state(self) -> np.ndarray:
        """Observation + achieved goal + desired goal, float64, ``(spec.state_dim,)``."""
        obs = self.env.unwrapped._get_obs()
        return np.concatenate([obs["observation"], obs["achieved_goal"], obs["desired_goal"]])

    def is_success(self) -> bool:
        """Whether the current simulator state solves the task."""
        u = self.env.unwrapped
        return bool(u._is_success(u._get_obs()["achieved_goal"], u.goal))

    @property
    def done(self) -> bool:
        """The episode is over: solved or out of time."""
        return self.steps >= self.max_steps or self.is_success()

    def snapshot(self) -> Snapshot:
        """Capture the full simulator state, goal and step count."""
        mujoco.mj_getState(self._m, self._d, self._state_buf, _STATE_SPEC)
        return Snapshot(
            task=self.task.name,
            physics=self._state_buf.copy(),
            goal=np.array(self.env.unwrapped.goal, dtype=np.float64),
            step=self.steps,
        )

    def restore(self, snap: Snapshot) -> None:
        """Return exactly to a :meth:`snapshot` of an env of the same task."""
        if snap.task != self.task.name:
            raise ValueError(f"snapshot is for task {snap.task!r}, not {self.task.name!r}")
        if snap.physics.shape != self._state_buf.shape:
            raise ValueError(
                f"snapshot physics has shape {snap.physics.shape}, expected "
                f"{self._state_buf.shape}"
            )
        mujoco.mj_setState(self._m, self._d, snap.physics, _STATE_SPEC)
        self.env.unwrapped.goal = snap.goal.copy()
        self.steps = snap.step
        mujoco.mj_forward(self._m, self._d)

    def _apply(self, inst: TaskInstance) -> None:
        u = self.env.unwrapped
        m, d = self._m, self._d
        mujoco.mj_resetData(m, d)
        d.time = u.initial_time
        d.qpos[:] = u.initial_qpos
        d.qvel[:] = u.initial_qvel
        for adr, xy in zip(self._cube_qpos_adr, inst.cube_xy, strict=True):
            d.qpos[adr : adr + 2] = xy
        u.goal = inst.goal.copy()
        mujoco.mj_forward(m, d)
        for a in inst.gripper_actions:
            self.physics_step(a)
        self.steps = 0
        self.instance = inst
