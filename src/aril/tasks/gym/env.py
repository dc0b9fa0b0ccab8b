""":class:`GymEnv`: any gymnasium MuJoCo env with aril's env protocol.

The wrapped env is the *unwrapped* gymnasium env (no ``TimeLimit``, no checker): aril counts
the steps and ends an episode at the first solved step or at ``max_steps``. What it adds:

- **Instances.** ``reset(seed=s)`` starts the instance drawn through the env's own
  ``reset(seed=s)``; ``reset(options={"instance": inst})`` starts a stored
  :class:`~aril.tasks.gym.instances.GymInstance`: the env's own reset with its seed, then
  the stored start state written back (a no-op where the same gymnasium drew it).
- **A lean step.** :meth:`advance` runs the env's own ``do_simulation`` and ``_get_obs``,
  which is what Gymnasium's MuJoCo envs' ``step`` does beside computing the reward; a task
  with ``lean_step=False`` (or success read from ``info``) runs the env's own ``step``.
- **Exact state.** :meth:`snapshot` / :meth:`restore` through
  :class:`aril.tasks.snapshot.PhysicsState` plus the task's declared Python attributes.
- **Flat state.** The env's observation with the goal entries moved last
  (:attr:`aril.tasks.gym.task.GymTask.observation_order`).
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from aril.tasks.gym.instances import GymInstance, GymSnapshot
from aril.tasks.reset import InstanceSeeds, check_instance, split_options
from aril.tasks.snapshot import PhysicsState, copy_attributes, set_attributes


def make_unwrapped(gym_id: str, kwargs: dict[str, Any], **render: Any) -> Any:
    """``gymnasium.make(gym_id, **kwargs, **render).unwrapped``, checked to be a MuJoCo env.

    Raises:
        ValueError: the id is unknown to gymnasium, making it fails, or its unwrapped env has
            no ``model`` and ``data`` (not MuJoCo); one line naming the id.
    """
    try:
        env = gym.make(gym_id, disable_env_checker=True, **kwargs, **render)
    except gym.error.Error as e:
        raise ValueError(f"gymnasium id {gym_id!r}: {type(e).__name__}: {e}") from None
    except Exception as e:  # a missing dependency, a bad kwarg
        raise ValueError(
            f"gymnasium id {gym_id!r} failed to make: {type(e).__name__}: {e}"
        ) from None
    u = env.unwrapped
    if not isinstance(getattr(u, "model", None), mujoco.MjModel) or not isinstance(
        getattr(u, "data", None), mujoco.MjData
    ):
        env.close()
        raise ValueError(
            f"gymnasium id {gym_id!r} is not a MuJoCo env: its unwrapped env "
            f"{type(u).__name__} has no mujoco model and data"
        )
    return u


class GymEnv:
    """A gymnasium MuJoCo env wrapped for aril (see the module docstring).

    Args:
        task: the :class:`~aril.tasks.gym.task.GymTask`.
        max_steps: control steps in an episode (default ``task.max_steps``).
        render_mode: ``None`` or ``"rgb_array"``.
        width: render width (pixels).
        height: render height (pixels).
    """

    def __init__(
        self,
        task: Any,
        max_steps: int | None = None,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        render = {} if render_mode is None else {"render_mode": render_mode}
        if render_mode is not None:
            render.update(width=width, height=height)
        self.task = task
        self.max_steps = task.max_steps if max_steps is None else int(max_steps)
        if self.max_steps <= 0:
            raise ValueError(f"max_steps must be positive, got {max_steps}")
        self.render_mode = render_mode
        self.unwrapped = make_unwrapped(task.gym_id, dict(task.gym_kwargs), **render)
        """The gymnasium env itself."""
        u = self.unwrapped
        self._physics = PhysicsState(u.model, u.data)
        self._order = np.asarray(task.observation_order, dtype=np.intp)
        self.frame_skip = int(getattr(u, "frame_skip", 1))
        """``mj_step`` calls in one control step (the env's own; the step timer reads it)."""
        self._lean = bool(task.lean_step) and task.success_info is None
        if self._lean and not (hasattr(u, "do_simulation") and hasattr(u, "_get_obs")):
            self._lean = False  # not a gymnasium MujocoEnv: its own step it is
        self.steps = 0
        """Control steps taken in the current episode."""
        self.physics_steps = 0
        """Control steps simulated since construction."""
        self.instance: GymInstance | None = None
        self._seeds = InstanceSeeds()
        self._state = np.zeros(task.state_dim)
        self._solved = False

    # --- gymnasium API --------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode (``options={"instance": inst}``, or ``seed``, or the next seed).

        Returns the env's own observation (its order) and ``{"instance": inst}``.
        """
        inst, _ = split_options(options)
        if inst is None:
            inst_seed = self._seeds.next(seed)
            obs, info = self._reset_seed(inst_seed)
            inst = GymInstance(self.task.name, inst_seed, self._physics.get())
        else:
            check_instance(inst, GymInstance, self.task.name)
            obs, info = self._reset_seed(inst.seed)
            if not np.array_equal(self._physics.get(), inst.physics):
                # Another gymnasium drew another start from this seed: the stored one wins.
                self._physics.set(inst.physics)
                obs = np.asarray(self.unwrapped._get_obs(), dtype=np.float64)
        self.instance = inst
        self.steps = 0
        self._observe(obs, info)
        return obs.copy(), {"instance": inst}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """The env's own ``step`` on the checked, clipped action; terminated means solved,
        truncated means out of time. Returns the env's own observation and info."""
        a = self._clip(action)
        obs, reward, _, _, info = self.unwrapped.step(a)
        obs = np.asarray(obs, dtype=np.float64)
        self.steps += 1
        self.physics_steps += 1
        self._observe(obs, info)
        info = dict(info, is_success=self._solved)
        out_of_time = self.steps >= self.max_steps
        return obs, float(reward), self._solved, out_of_time and not self._solved, info

    def render(self) -> np.ndarray:
        """An RGB frame (``render_mode="rgb_array"``)."""
        if self.render_mode != "rgb_array":
            raise RuntimeError("construct the env with render_mode='rgb_array' to render")
        return self.unwrapped.render()

    def configure_camera(self, cam: dict[str, Any]) -> None:
        """Render from the free camera ``cam`` (read by gymnasium's renderer when it builds
        its viewer, on the first render)."""
        renderer = getattr(self.unwrapped, "mujoco_renderer", None)
        if renderer is not None:
            renderer.default_cam_config = {k: v for k, v in cam.items()}
            renderer.camera_id, renderer.camera_name = None, None

    def close(self) -> None:
        """Close the gymnasium env."""
        self.unwrapped.close()

    # --- the render surface ---------------------------------------------------------------

    @property
    def model(self) -> Any:
        """The scene's ``MjModel`` (the env's own: read it, do not change it)."""
        return self.unwrapped.model

    @property
    def data(self) -> Any:
        """The scene's ``MjData`` (the env's own: read it, do not change it)."""
        return self.unwrapped.data

    def prepare_render(self) -> None:
        """Nothing to place: a gymnasium MuJoCo env's goal (Reacher's target, Pusher's goal)
        is a body of its scene, moved by the reset itself."""

    # --- aril additions -------------------------------------------------------------------

    def advance(self, action: Any) -> tuple[np.ndarray, bool, bool]:
        """The lean step: ``(flat state, solved, out of time)``, the env's own numbers."""
        if not self._lean:
            self.step(action)
            return self._state.copy(), self._solved, self.steps >= self.max_steps
        u = self.unwrapped
        u.do_simulation(self._clip(action), self.frame_skip)
        self.steps += 1
        self.physics_steps += 1
        self._observe(np.asarray(u._get_obs(), dtype=np.float64), None)
        return self._state.copy(), self._solved, self.steps >= self.max_steps

    def flat_state(self) -> np.ndarray:
        """The observation with the goal entries last, float64 ``(task.state_dim,)``."""
        return self._state.copy()

    def is_success(self) -> bool:
        """Whether the current state solves the task (the task's success test)."""
        return self._solved

    def snapshot(self) -> GymSnapshot:
        """The integration state, the declared attributes, the step and the flat state."""
        if self.instance is None:
            raise ValueError("snapshot before reset: the env holds no instance")
        return GymSnapshot(
            task=self.task.name,
            instance=self.instance,
            physics=self._physics.get(),
            attributes=copy_attributes(self.unwrapped, self.task.snapshot_attributes),
            step=self.steps,
            state=self._state.copy(),
            solved=self._solved,
        )

    def restore(self, snap: GymSnapshot) -> None:
        """Return exactly to a :meth:`snapshot` of an env of the same task."""
        if not isinstance(snap, GymSnapshot):
            raise TypeError(f"restore needs a GymSnapshot, got {type(snap).__name__}")
        if snap.task != self.task.name:
            raise ValueError(f"snapshot is for task {snap.task!r}, not {self.task.name!r}")
        self._physics.set(snap.physics)
        set_attributes(self.unwrapped, snap.attributes)
        self.instance = snap.instance
        self.steps = snap.step
        self._state = snap.state.copy()
        self._solved = snap.solved

    # --- internals ------------------------------------------------------------------------

    def _reset_seed(self, seed: int) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.unwrapped.reset(seed=int(seed))
        return np.asarray(obs, dtype=np.float64), dict(info)

    def _observe(self, obs: np.ndarray, info: dict[str, Any] | None) -> None:
        if obs.shape != (self._order.size,):
            raise ValueError(
                f"task {self.task.name!r}: {self.task.gym_id} observed shape {obs.shape}, "
                f"expected ({self._order.size},)"
            )
        self._state = obs[self._order]
        task = self.task
        if task.success_info is not None:
            self._solved = bool(task.success_info(info or {}))
        else:
            self._solved = bool(task.success(self._state))

    def _clip(self, action: Any) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64)
        task = self.task
        if a.shape != (task.action_dim,):
            raise ValueError(f"action must have shape ({task.action_dim},), got {a.shape}")
        if not all(map(math.isfinite, a.tolist())):
            raise ValueError(f"action has non-finite values: {a.tolist()}")
        return np.clip(a, task.action_low, task.action_high)
