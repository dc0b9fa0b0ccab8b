"""``RobosuiteEnv``: one robosuite 1.5.2 Panda task with aril's env protocol.

Seeded instances, a lean step (:meth:`RobosuiteEnv.advance`), exact snapshots and a flat
float64 state. The numbers are robosuite's own, bit for bit: the lean step runs robosuite's
25 substeps with the same controller calls and observable updates as ``MujocoEnv.step``, and
reads the observation and ``_check_success()`` straight from robosuite's objects, skipping
what only the reward, the ``OrderedDict`` observation and robosuite's proprioceptive history
buffers (read by no Lift, Stack or PickPlaceCan observable) need.
``tests/test_robosuite.py`` checks both against robosuite's own ``step``.
"""

from __future__ import annotations

import logging
import math
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from aril.tasks.reset import InstanceSeeds, check_instance, split_options
from aril.tasks.robosuite.instances import RobosuiteInstance, RobosuiteSnapshot
from aril.tasks.robosuite.specs import (
    ACTION_DIM,
    LIFT_MARGIN,
    PROPRIO_DIM,
    RobosuiteSpec,
    get_spec,
)
from aril.tasks.snapshot import PhysicsState

HORIZON = 1_000_000
"""robosuite's horizon. aril ends episodes itself (first success or ``max_steps``, and a
takeover restarts the expert's budget), so robosuite's own end, which raises on the next step,
must never come; ``ignore_done`` is set too."""

_LOGGER = "robosuite_logs"


def _quiet_robosuite() -> None:
    # robosuite logs five warnings on import and on every model load (no private macro file,
    # no robosuite_models, no mink, ...), none of which concern these tasks. A filter on its
    # logger survives the handlers and level robosuite sets on it at import.
    logger = logging.getLogger(_LOGGER)
    if not any(getattr(f, "_aril", False) for f in logger.filters):

        def keep(record: logging.LogRecord) -> bool:
            return record.levelno >= logging.ERROR

        keep._aril = True  # type: ignore[attr-defined]
        logger.addFilter(keep)


_quiet_robosuite()

import robosuite  # noqa: E402  (after the log filter)

from aril.tasks.robosuite.lean_control import LeanControl  # noqa: E402

_CONTROLLER_CACHE = (
    "ref_pos",
    "ref_ori_mat",
    "ref_pos_vel",
    "ref_ori_vel",
    "J_pos",
    "J_ori",
    "J_full",
    "mass_matrix",
    "joint_pos",
    "joint_vel",
)
"""What a robosuite part controller's ``update()`` caches (the gripper's: the joints only)."""


def _cached(controller: Any) -> list[str]:
    return [k for k in _CONTROLLER_CACHE if getattr(controller, k, None) is not None]


class RobosuiteEnv(gym.Env):
    """A robosuite Panda task (OSC_POSE arm, GRIP gripper), wrapped for aril.

    What it adds to robosuite's env:

    - **Instances.** ``reset(options={"instance": inst})`` sets ``env.rng`` to
      ``np.random.default_rng(inst.seed)``'s state and runs robosuite's (hard) reset, which
      draws the objects' placement, Lift's cube size and the joint noise from it: the same
      instance in every env object. ``reset(seed=s)`` starts the instance of seed ``s``.
    - **Episode rules.** An episode *terminates* at the first solved step (robosuite's
      ``_check_success()``) and is *truncated* after ``max_steps`` control steps.
    - **Lean step.** :meth:`advance` gives robosuite's observation and success, bit for bit,
      without its reward; :meth:`step` adds the reward (robosuite's ``reward()``).
    - **Exact state.** :meth:`snapshot` / :meth:`restore` capture and restore everything the
      future depends on, also into another env object holding the same instance.

    Args:
        task: aril name (``rs_lift``) or robosuite name (``Lift``).
        max_steps: control steps in an episode; default the spec's budget.
        render_mode: ``None`` or ``"rgb_array"``.
        width: render width (pixels).
        height: render height (pixels).
        camera_name: a camera of robosuite's scene (``frontview``, ``agentview``,
            ``birdview``, ``sideview``) for :meth:`render`, unless a free camera is set with
            :meth:`configure_camera`.
        lean_control: run each substep's controllers through
            :class:`~aril.tasks.robosuite.lean_control.LeanControl` (the same numbers, less
            Python); ``False``: through robosuite's own ``robot.control``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        task: str,
        max_steps: int | None = None,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
        camera_name: str = "frontview",
        lean_control: bool = True,
    ) -> None:
        spec = get_spec(task)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.task_spec: RobosuiteSpec = spec
        self.task_name = spec.name
        """aril task name."""
        self.task: Any = None
        """The :class:`~aril.tasks.robosuite.task.RobosuiteTask` (set by its ``make_env``)."""
        self.max_steps = spec.max_steps if max_steps is None else int(max_steps)
        if self.max_steps <= 0:
            raise ValueError(f"max_steps must be positive, got {max_steps}")
        self.render_mode = render_mode
        self.width, self.height, self.camera_name = int(width), int(height), camera_name
        self.lean_control = bool(lean_control)
        self.rs = robosuite.make(
            spec.env_name,
            robots="Panda",
            controller_configs=None,  # robosuite's BASIC: OSC_POSE arm, GRIP gripper
            has_renderer=False,
            # aril renders with its own mujoco.Renderer (a copy of the state, any camera)
            has_offscreen_renderer=False,
            use_camera_obs=False,
            use_object_obs=True,
            reward_shaping=False,
            horizon=HORIZON,
            ignore_done=True,
            hard_reset=True,
        )
        """The robosuite env."""
        if not self.rs.lite_physics:
            raise RuntimeError("the lean step assumes robosuite's lite_physics (its default)")
        self._substeps = int(self.rs.control_timestep / self.rs.model_timestep)
        self.steps = 0
        """Control steps taken in the current episode."""
        self.physics_steps = 0
        """Control steps simulated since construction."""
        self.instance: RobosuiteInstance | None = None
        self._seeds = InstanceSeeds()
        self._state = np.zeros(spec.state_dim)
        self._goal = np.zeros(3)
        self._solved = False
        self._free_camera: mujoco.MjvCamera | None = None
        self._renderer: Any = None
        self._render_key: Any = None
        self.action_space = spaces.Box(-1.0, 1.0, shape=(ACTION_DIM,), dtype=np.float64)
        self.observation_space = spaces.Box(-np.inf, np.inf, (spec.state_dim,), np.float64)
        self._bind()

    # --- gymnasium API ------------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; see the class docstring for how the instance is chosen.

        Options: ``instance`` (a :class:`RobosuiteInstance`).
        """
        inst, _ = split_options(options)
        if inst is None:
            inst = RobosuiteInstance(task=self.task_name, seed=self._seeds.next(seed))
        else:
            check_instance(inst, RobosuiteInstance, self.task_name)
        rs = self.rs
        # One generator feeds the placement sampler, the object sizes and the joint noise;
        # replacing env.rng does not reach the samplers that hold it, so its state is set.
        rs.rng.bit_generator.state = np.random.default_rng(inst.seed).bit_generator.state
        rs.reset()
        self._bind()
        start = self._start_vector()
        if inst.start is not None and not np.array_equal(inst.start, start):
            raise ValueError(
                f"{self.task_name} instance seed {inst.seed}: robosuite's reset gives another "
                "start than the instance records (another robosuite or MuJoCo version?)"
            )
        self.instance = inst if inst.start is not None else inst.with_start(start)
        self._goal = self._compute_goal()
        self.steps = 0
        self._read_state()
        return self._state.copy(), {"instance": self.instance}

    def step(self, action) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply one control action; terminated means solved, truncated means out of time.

        The reward is robosuite's ``reward()`` (sparse: 1 when solved; Lift and Stack scale
        theirs by ``reward_scale``), read after the step as robosuite's own step does.
        """
        a = self._checked(action)
        state, solved, out_of_time = self.advance(a)
        reward = float(self.rs.reward(a))
        info = {"is_success": solved}
        return state, reward, solved, out_of_time and not solved, info

    def render(self) -> np.ndarray:
        """An RGB frame (``render_mode="rgb_array"``) of the current state.

        Rendered from a copy of the state, so that the live ``MjData`` (whose poses robosuite
        reads one substep late) is not recomputed.
        """
        if self.render_mode != "rgb_array":
            raise RuntimeError("construct the env with render_mode='rgb_array' to render")
        m = self._m
        key = (id(m), self.width, self.height)
        if self._render_key != key:
            if self._renderer is not None:
                self._renderer.close()
            self._renderer = mujoco.Renderer(m, height=self.height, width=self.width)
            self._render_data = mujoco.MjData(m)
            self._render_key = key
        d2 = self._render_data
        PhysicsState(m, d2).set(self._physics.get())  # a copy to render: the env is untouched
        # robosuite's own renderer hides the collision geoms (group 0), showing the meshes.
        opt = mujoco.MjvOption()
        opt.geomgroup[0] = 0
        camera = self._free_camera if self._free_camera is not None else self.camera_name
        self._renderer.update_scene(d2, camera=camera, scene_option=opt)
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self.rs.close()

    def configure_camera(self, cam: dict[str, Any]) -> None:
        """Use a free camera (``distance``, ``azimuth``, ``elevation``, ``lookat``) for
        :meth:`render` instead of the named one."""
        c = mujoco.MjvCamera()
        c.type = mujoco.mjtCamera.mjCAMERA_FREE
        c.distance = float(cam.get("distance", 1.6))
        c.azimuth = float(cam.get("azimuth", 180.0))
        c.elevation = float(cam.get("elevation", -25.0))
        c.lookat[:] = np.asarray(cam.get("lookat", (0.0, 0.0, 0.9)), dtype=np.float64)
        self._free_camera = c

    # --- the render surface (what aril serve's camera reads) ----------------------------------

    @property
    def model(self) -> mujoco.MjModel:
        """The scene's ``MjModel`` (robosuite's; a reset builds a new one: read it afresh)."""
        return self._m

    @property
    def data(self) -> mujoco.MjData:
        """The scene's ``MjData`` (robosuite's: read it, do not change it)."""
        return self._d

    def prepare_render(self) -> None:
        """Nothing to do: robosuite keeps no picture state outside the model and data."""

    # --- aril additions -------------------------------------------------------------------------

    def advance(self, action) -> tuple[np.ndarray, bool, bool]:
        """The lean step aril's loops use: ``(flat state, solved, out of time)``."""
        self.physics_step(action)
        self.steps += 1
        return self._state.copy(), self._solved, self.steps >= self.max_steps

    def physics_step(self, action) -> None:
        """Run one control step (robosuite's 25 substeps) without touching :attr:`steps`.

        The action is checked (shape ``(7,)``, finite) and clipped to [-1, 1].
        """
        a = self._checked(action)
        if self.instance is None:
            raise ValueError("step before reset: the env holds no instance")
        rs = self.rs
        rs.timestep += 1
        m, d = self._m, self._d
        control, update, dt = self._control, self._observable_updates, self._dt
        cache = rs._obs_cache
        step1, step2 = mujoco.mj_step1, mujoco.mj_step2
        # MujocoEnv.step with lite_physics: step1, the controller, step2, the observables.
        for i in range(self._substeps):
            step1(m, d)
            control(a, i == 0)
            step2(m, d)
            for u in update:
                u(dt, cache)
        rs.cur_time += rs.control_timestep
        # ignore_done: robosuite's done stays False (its _post_action's rule, reward skipped).
        rs.done = (rs.timestep >= rs.horizon) and not rs.ignore_done
        self.physics_steps += 1
        self._read_state()

    def reference_step(self, action) -> tuple[dict[str, Any], float, bool, dict[str, Any]]:
        """robosuite's own ``step`` on the checked, clipped action (for tests and timing).

        Keeps this env's counters and state in line, so lean steps may follow.
        """
        a = self._checked(action)
        out = self.rs.step(a)
        self.steps += 1
        self.physics_steps += 1
        self._read_state()
        return out

    def flat_state(self) -> np.ndarray:
        """The current flat state (:mod:`~aril.tasks.robosuite.specs`), float64."""
        return self._state.copy()

    def is_success(self) -> bool:
        """Whether the current state solves the task (robosuite's ``_check_success()``)."""
        return self._solved

    def snapshot(self) -> RobosuiteSnapshot:
        """Capture the full simulator state, robosuite's Python state and the step count."""
        if self.instance is None:
            raise ValueError("snapshot before reset: the env holds no instance")
        rs = self.rs
        buf = self._physics.get()
        observables = {
            name: (
                o._time_since_last_sample,
                o._sampled,
                o._current_delay,
                np.array(o._current_observed_value, copy=True),
            )
            for name, o in rs._observables.items()
        }
        return RobosuiteSnapshot(
            task=self.task_name,
            instance=self.instance,
            physics=buf,
            step=self.steps,
            rs_timestep=int(rs.timestep),
            rs_cur_time=float(rs.cur_time),
            rs_done=bool(rs.done),
            gripper_action=np.array(self._gripper.current_action, dtype=np.float64),
            initial_joint=np.array(self._arm.initial_joint, dtype=np.float64),
            controllers={
                name: (
                    bool(c.new_update),
                    {}
                    if c.new_update
                    else {k: np.array(getattr(c, k), copy=True) for k in _cached(c)},
                )
                for name, c in self._robot.part_controllers.items()
            },
            obs_cache={k: np.array(v, copy=True) for k, v in rs._obs_cache.items()},
            observables=observables,
            state=self._state.copy(),
            solved=self._solved,
        )

    def restore(self, snap: RobosuiteSnapshot) -> None:
        """Return exactly to a :meth:`snapshot` of an env of the same task and instance.

        The env must hold the snapshot's instance (``reset(options={"instance":
        snap.instance})`` first): a hard reset builds the model (Lift's cube size), which no
        state vector holds. Neither ``mj_forward`` nor an observation refresh is run: robosuite
        reads poses computed before the last substep, and a refresh would move its
        observables' sampling clocks.
        """
        if snap.task != self.task_name:
            raise ValueError(f"snapshot is for task {snap.task!r}, not {self.task_name!r}")
        if self.instance is None or snap.instance != self.instance:
            raise ValueError(
                f"snapshot is of instance seed {snap.instance.seed}, but the env holds "
                f"{None if self.instance is None else self.instance.seed}; "
                "reset(options={'instance': snap.instance}) first"
            )
        rs = self.rs
        # No mj_forward: robosuite reads poses computed before a step's last substep.
        self._physics.set(snap.physics, forward=False)
        rs.timestep = snap.rs_timestep
        rs.cur_time = snap.rs_cur_time
        rs.done = snap.rs_done
        self._gripper.current_action = snap.gripper_action.copy()
        self._arm.initial_joint = snap.initial_joint.copy()
        for name, (new_update, cached) in snap.controllers.items():
            c = self._robot.part_controllers[name]
            c.new_update = new_update
            for k, v in cached.items():
                setattr(c, k, v.copy())
        rs._obs_cache = {k: v.copy() for k, v in snap.obs_cache.items()}
        for name, (since, sampled, delay, value) in snap.observables.items():
            o = rs._observables[name]
            o._time_since_last_sample = since
            o._sampled = sampled
            o._current_delay = delay
            # robosuite holds scalar observables as numpy scalars, the rest as arrays.
            o._current_observed_value = value.copy() if value.ndim else value[()]
        self.steps = snap.step
        self._state = snap.state.copy()
        self._solved = snap.solved
        self._bind_cache()

    # --- internals --------------------------------------------------------------------------------

    def _checked(self, action) -> np.ndarray:
        if type(action) is np.ndarray and action.dtype == np.float64:
            a = action  # the common case, without np.asarray's overhead
        else:
            a = np.asarray(action, dtype=np.float64)
        if a.shape != (ACTION_DIM,):
            raise ValueError(f"action must have shape ({ACTION_DIM},), got {a.shape}")
        values = a.tolist()
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"action has non-finite values: {values}")
        # A fresh array: robosuite keeps a reference to the action it is given.
        return np.array([min(max(v, -1.0), 1.0) for v in values])

    def _bind(self) -> None:
        """Look up what each step reads; a hard reset replaces the model, data and objects."""
        rs = self.rs
        self._m, self._d = rs.sim.model._model, rs.sim.data._data
        self._physics = PhysicsState(self._m, self._d)
        self._dt = rs.model_timestep
        robot = rs.robots[0]
        self._robot = robot
        self._arm = robot.part_controllers["right"]
        self._gripper = robot.gripper["right"]

        if self.lean_control:
            self._control = LeanControl(robot).control
        else:

            def control(action: np.ndarray, policy_step: bool) -> None:
                # robot_env._pre_action: one robot, the whole action is its action.
                robot.control(action, policy_step=policy_step)

            self._control = control
        self._bind_success()
        self._bind_cache()

    def _bind_success(self) -> None:
        """``_check_success()``, with an exact early ``False`` where robosuite's own test
        would spend its contact loops (Stack) or reach tests (PickPlaceCan) only to fail a
        condition it checks with the same comparison here first."""
        rs, name = self.rs, self.task_spec.env_name
        check = rs._check_success
        if name == "Stack":
            xpos, a_id = rs.sim.data.body_xpos, rs.cubeA_body_id

            def success() -> bool:
                # staged_rewards: r_stack > 0 needs r_lift > 0, i.e. cube A lifted, by this test.
                if not xpos[a_id][2] > rs.table_offset[2] + 0.04:
                    return False
                return bool(check())

        elif name == "PickPlaceCan":
            xpos = rs.sim.data.body_xpos
            bodies = [(rs.obj_body_id[obj.name], i) for i, obj in enumerate(rs.objects)]

            def success() -> bool:
                # An object outside its bin counts 0 whatever the reach test says; with every
                # object outside, robosuite's test is False.
                if all(rs.not_in_bin(xpos[b], i) for b, i in bodies):
                    return False
                return bool(check())

        else:

            def success() -> bool:
                return bool(check())

        self._success = success

    def _bind_cache(self) -> None:
        rs = self.rs
        obs = rs._observables
        self._observable_updates = [o.update for o in obs.values()]
        active = [o for o in obs.values() if o.is_enabled() and o.is_active()]
        proprio = [o for o in active if o.modality == "robot0_proprio"]
        objects = [o for o in active if o.modality == "object"]
        if (
            sum(o._data_shape[0] for o in proprio) != PROPRIO_DIM
            or sum(o._data_shape[0] for o in objects) != self.task_spec.object_dim
        ):
            raise RuntimeError(f"{self.task_name}: robosuite's observation is not the expected")
        self._proprio_obs = proprio
        self._object_obs = objects

    def _read_state(self) -> None:
        """robosuite's ``robot0_proprio-state`` and ``object-state`` (its own concatenation of
        its held observable values), the gripper ramp, the goal; and the success."""
        parts = [o._current_observed_value for o in self._proprio_obs]
        parts += [o._current_observed_value for o in self._object_obs]
        ramp = self._gripper.current_action
        parts.append(np.array([ramp[-1]], dtype=np.float64))
        parts.append(self._goal)
        self._state = np.concatenate(parts).astype(np.float64, copy=False)
        self._solved = self._success()

    def _start_vector(self) -> np.ndarray:
        rs = self.rs
        poses = [
            np.asarray(rs.sim.data.get_joint_qpos(obj.joints[0]), dtype=np.float64)
            for obj in rs.model.mujoco_objects
            if obj.name in self.task_spec.objects
        ]
        joints = np.asarray(rs.sim.data.qpos[self._arm.qpos_index], dtype=np.float64)
        return np.concatenate([*poses, joints])

    def _compute_goal(self) -> np.ndarray:
        rs, name = self.rs, self.task_spec.env_name
        d = rs.sim.data
        if name == "Lift":
            x, y, _ = d.body_xpos[rs.cube_body_id].tolist()
            return np.array([x, y, float(rs.model.mujoco_arena.table_offset[2]) + LIFT_MARGIN])
        if name == "Stack":
            x, y, z = d.body_xpos[rs.cubeB_body_id].tolist()
            rise = float(rs.cubeB.size[2]) + float(rs.cubeA.size[2])
            return np.array([x, y, z + rise])
        return np.array(rs.target_bin_placements[rs.object_id], dtype=np.float64)
