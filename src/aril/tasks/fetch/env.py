"""``TaskEnv``: a Fetch env with task instances, exact snapshots and aril's episode rules."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Protocol

import gymnasium as gym
import mujoco
import numpy as np

from aril.tasks.fetch import robotics as _robotics  # noqa: F401  (registers the Fetch envs)
from aril.tasks.fetch.instances import Snapshot, TaskInstance, sample_instance
from aril.tasks.reset import InstanceSeeds, check_instance, split_options


class FetchSpec(Protocol):
    """What a :class:`TaskEnv` reads of its task: a protocol, not
    :class:`aril.tasks.fetch.task.FetchTask` itself, since that class builds this env
    (:meth:`~aril.tasks.fetch.task.FetchTask.make_env`) and imports this module."""

    name: str
    gym_id: str
    max_steps: int
    n_cubes: int
    state_dim: int
    obs_dim: int
    achieved_dim: int
    success: Callable[[np.ndarray], bool]


_STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


class TaskEnv(gym.Wrapper):
    """A gymnasium-robotics Fetch env, wrapped for aril.

    What it adds to the underlying env (the task's ``gym_id``, e.g. ``FetchPickAndPlace-v4``):

    - **Instances.** ``reset(seed=s)`` starts :func:`sample_instance` ``(task, s)``;
      ``reset(options={"instance": inst})`` starts a given :class:`TaskInstance`; a plain
      ``reset()`` draws the next instance seed from the last seed given.
    - **Episode rules.** An episode *terminates* at the first step where the task is solved
      (the paper's "task finished"), and is *truncated* after ``max_steps`` control steps.
    - **Exact state.** :meth:`snapshot` / :meth:`restore` capture and restore everything
      ``mj_step`` reads. The kinematics are recomputed after every step, so the observation
      and the next step depend on that state alone: a restored env replays the same actions
      into bit-identical observations.
    - **A lean step.** After ``mj_step`` aril's loops need only positions, orientations and
      site Jacobians (the observation, the actuation of the next step), so
      :meth:`physics_step` runs ``mj_kinematics`` and ``mj_comPos`` (~3 us), the stages of
      ``mj_forward`` (~32 us, 5% of a control step) that compute them, with the same
      numbers. The next ``mj_step`` recomputes everything from the integration state, so
      the trajectory is the same bit for bit. :meth:`step` (gymnasium's API) and
      :meth:`render` still run the whole ``mj_forward``, for callers that read contacts,
      forces, cameras or lights.
    - **Flat state.** :meth:`flat_state` is observation + achieved goal + desired goal as one
      float64 vector, in the order of ``spec.state_layout``.

    The randomising gripper actions of an instance run before step 0 and do not count as steps.
    """

    def __init__(
        self,
        spec: FetchSpec,
        randomize_gripper: bool = True,
        render_mode: str | None = None,
        max_steps: int | None = None,
        width: int = 480,
        height: int = 480,
    ) -> None:
        inner = gym.make(
            spec.gym_id,
            render_mode=render_mode,
            width=width,
            height=height,
            disable_env_checker=True,
        ).unwrapped
        super().__init__(inner)
        self.task = spec
        self.randomize_gripper = randomize_gripper
        self.max_steps = spec.max_steps if max_steps is None else int(max_steps)
        if self.max_steps <= 0:
            raise ValueError(f"max_steps must be positive, got {max_steps}")
        self.steps = 0
        self.physics_steps = 0
        """Control steps simulated since construction (gripper randomisation included)."""
        self.instance: TaskInstance | None = None
        self._seeds = InstanceSeeds()
        u = self.env.unwrapped
        self._m, self._d = u.model, u.data
        self._cube_qpos_adr = [
            int(self._m.jnt_qposadr[mj_id(self._m, mujoco.mjtObj.mjOBJ_JOINT, f"object{k}:joint")])
            for k in range(spec.n_cubes)
        ]
        self._state_buf = np.empty(mujoco.mj_stateSize(self._m, _STATE_SPEC))
        self._obs = _ObsIndex(self._m, spec.n_cubes, u.n_substeps)
        if self._obs.dim != spec.state_dim:
            raise ValueError(
                f"task {spec.name!r} declares a {spec.state_dim}-number state, but its scene "
                f"{spec.gym_id!r} with {spec.n_cubes} cube(s) gives {self._obs.dim}"
            )
        self._act = _Actuation(self._m, blocked=bool(getattr(u, "block_gripper", False)))

    # --- gymnasium API ------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode; see the class docstring for how the instance is chosen.

        Options: ``instance`` (a :class:`TaskInstance`), ``randomize_gripper`` (bool, for a
        sampled instance).
        """
        inst, rest = split_options(options, allowed=("randomize_gripper",))
        randomize = bool(rest.get("randomize_gripper", self.randomize_gripper))
        if inst is None:
            inst = sample_instance(self.task, self._seeds.next(seed), randomize_gripper=randomize)
        else:
            check_instance(inst, TaskInstance, self.task.name)
        self._apply(inst)
        return self._split(self.flat_state()), {"instance": inst}

    def step(self, action):
        """Apply one control action; terminated means solved, truncated means out of time."""
        state, success, out_of_time = self.advance(action)
        # The rest of MjData (contacts, forces, cameras, lights), as gymnasium-robotics'
        # own step leaves it; it does not change the integration state.
        mujoco.mj_forward(self._m, self._d)
        obs = self._split(state)
        reward = float(
            self.env.unwrapped.compute_reward(obs["achieved_goal"], obs["desired_goal"], None)
        )
        if self.render_mode == "human":
            self.render()
        return obs, reward, success, out_of_time and not success, {"is_success": success}

    def advance(self, action) -> tuple[np.ndarray, bool, bool]:
        """The lean step aril's loops use: ``(flat state, solved, out of time)``."""
        self.physics_step(action)
        self.steps += 1
        state = self.flat_state()
        return state, self.solved(state), self.steps >= self.max_steps

    def render(self):
        # Cameras and lights are placed by mj_forward's camlight stage, which the lean step
        # skips; it does not change the integration state.
        mujoco.mj_forward(self._m, self._d)
        return self.env.unwrapped.render()

    def configure_camera(self, cam: dict[str, Any]) -> None:
        """Render from the free camera ``cam`` (``distance``, ``azimuth``, ``elevation``,
        ``lookat``); read by the renderer when it builds its viewer, on the first render."""
        self.env.unwrapped.mujoco_renderer.default_cam_config = cam

    # --- the render surface (what aril serve's camera reads) ----------------------------------

    @property
    def model(self) -> mujoco.MjModel:
        """The scene's ``MjModel`` (the simulator's own: read it, do not change it)."""
        return self._m

    @property
    def data(self) -> mujoco.MjData:
        """The scene's ``MjData`` (the simulator's own: read it, do not change it)."""
        return self._d

    def prepare_render(self) -> None:
        """Put into :attr:`model` what a picture shows and the physics does not: the goal
        marker (site ``target0``), which gymnasium-robotics places in its pre-render hook
        ``_render_callback``. Call it after a reset; it changes no simulator state."""
        self.env.unwrapped._render_callback()

    # --- aril additions --------------------------------------------------------------------------

    def physics_step(self, action) -> None:
        """Run one control step (20 physics substeps) without touching the step counter."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (4,):
            raise ValueError(f"action must have shape (4,), got {a.shape}")
        values = a.tolist()
        if not all(map(math.isfinite, values)):
            raise ValueError(f"action has non-finite values: {values}")
        u = self.env.unwrapped
        # np.clip(a, -1, 1) in scalar form: the same numbers, without its ~2 us of overhead.
        self._act.apply(self._d, [min(max(v, -1.0), 1.0) for v in values])
        mujoco.mj_step(self._m, self._d, nstep=u.n_substeps)
        self.physics_steps += 1
        u._step_callback()
        # What the observation and the next actuation read: body and site poses (kinematics)
        # and the Jacobians' centres of mass (comPos), as mj_forward computes them.
        mujoco.mj_kinematics(self._m, self._d)
        mujoco.mj_comPos(self._m, self._d)

    def flat_state(self) -> np.ndarray:
        """Observation + achieved goal + desired goal, float64, ``(spec.state_dim,)``.

        The same numbers as gymnasium-robotics' ``_get_obs`` (see
        :meth:`reference_flat_state`), read straight from MuJoCo's arrays without building
        the observation dict: ~9 us instead of ~210 us (``pick_and_place``).
        """
        return self._obs.read(self._d, self.env.unwrapped.goal)

    def reference_flat_state(self) -> np.ndarray:
        """:meth:`flat_state` computed through gymnasium-robotics' own ``_get_obs``."""
        obs = self.env.unwrapped._get_obs()
        return np.concatenate([obs["observation"], obs["achieved_goal"], obs["desired_goal"]])

    def solved(self, state: np.ndarray) -> bool:
        """Whether a flat state of this task solves it (the task's success rule)."""
        return self.task.success(state)

    def is_success(self) -> bool:
        """Whether the current simulator state solves the task."""
        return self.solved(self.flat_state())

    def _split(self, state: np.ndarray) -> dict[str, np.ndarray]:
        o, a = self.task.obs_dim, self.task.achieved_dim
        return {
            "observation": state[:o].copy(),
            "achieved_goal": state[o : o + a].copy(),
            "desired_goal": state[o + a :].copy(),
        }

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
                f"snapshot physics has shape {snap.physics.shape}, expected {self._state_buf.shape}"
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


def mj_id(m: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
    """The id of MuJoCo object ``name``.

    Raises:
        ValueError: the scene has no such object (``mj_name2id``'s -1 would otherwise index
            the last joint or site without a word).
    """
    i = mujoco.mj_name2id(m, kind, name)
    if i < 0:
        what = str(kind).rsplit(".", 1)[-1].removeprefix("mjOBJ_").lower()
        raise ValueError(f"the Fetch scene has no {what} named {name!r}")
    return int(i)


class _Actuation:
    """gymnasium-robotics' ``MujocoFetchEnv._set_action`` with its lookups done once.

    Same float64 operations in the same order (mocap moved to the gripper body, plus
    ``0.05 * action`` in position and the fixed ``[1, 0, 1, 0]`` quaternion increment; finger
    position targets relative to the current finger positions), so the simulator state is
    bit-identical; it only skips the per-step Python loops over equality constraints, and
    does its dozen multiplications and additions on Python floats (the same IEEE doubles)
    instead of tiny numpy arrays.
    """

    _QUAT_DELTA = (1.0, 0.0, 1.0, 0.0)

    def __init__(self, m: mujoco.MjModel, blocked: bool = False) -> None:
        self.blocked = blocked
        """The env blocks the gripper (``FetchPush``): the finger command is replaced by 0."""
        welds = [i for i in range(m.neq) if m.eq_type[i] == mujoco.mjtEq.mjEQ_WELD]
        if len(welds) != 1 or m.nmocap != 1:
            raise ValueError("expected one mocap weld, as in the Fetch scenes")
        b1, b2 = int(m.eq_obj1id[welds[0]]), int(m.eq_obj2id[welds[0]])
        self.mocap, self.body = (
            (int(m.body_mocapid[b1]), b2)
            if m.body_mocapid[b1] != -1
            else (int(m.body_mocapid[b2]), b1)
        )
        self.relative = [bool(m.actuator_biastype[i] != 0) for i in range(m.nu)]
        self.qpos_adr = [int(m.jnt_qposadr[m.actuator_trnid[i, 0]]) for i in range(m.nu)]

    def apply(self, d: mujoco.MjData, action) -> None:
        """Set mocap and finger controls for an action in [-1, 1] (4 numbers)."""
        ax, ay, az, g = action.tolist() if isinstance(action, np.ndarray) else action
        if self.blocked:
            g = 0.0
        px, py, pz = d.xpos[self.body].tolist()
        d.mocap_pos[self.mocap] = (px + ax * 0.05, py + ay * 0.05, pz + az * 0.05)
        q0, q1, q2, q3 = d.xquat[self.body].tolist()
        e0, e1, e2, e3 = self._QUAT_DELTA
        d.mocap_quat[self.mocap] = (q0 + e0, q1 + e1, q2 + e2, q3 + e3)
        qpos, ctrl = d.qpos, d.ctrl
        for i, (rel, adr) in enumerate(zip(self.relative, self.qpos_adr, strict=True)):
            ctrl[i] = float(qpos[adr]) + g if rel else g


class _ObsIndex:
    """Precomputed addresses for reading the Fetch observation straight from ``MjData``.

    It follows gymnasium-robotics' ``MujocoFetchEnv.generate_mujoco_observations``
    operation for operation (site Jacobians times qvel for velocities, the same Euler
    formula), so the numbers are identical, only without name lookups and dicts.
    """

    def __init__(self, m: mujoco.MjModel, n_cubes: int, n_substeps: int) -> None:
        def site(name: str) -> int:
            return mj_id(m, mujoco.mjtObj.mjOBJ_SITE, name)

        def joint(name: str) -> int:
            return mj_id(m, mujoco.mjtObj.mjOBJ_JOINT, name)

        self.n = n_cubes
        self.m = m
        self.dt = n_substeps * m.opt.timestep
        self.grip = site("robot0:grip")
        self.cubes = [site(f"object{k}") for k in range(n_cubes)]
        # gymnasium-robotics takes the last two robot joints: the fingers, right then left.
        fingers = [joint("robot0:r_gripper_finger_joint"), joint("robot0:l_gripper_finger_joint")]
        self.finger_qpos = np.array([m.jnt_qposadr[j] for j in fingers])
        self.finger_qvel = np.array([m.jnt_dofadr[j] for j in fingers])
        self.jacp = np.zeros((3, m.nv))
        self.jacr = np.zeros((3, m.nv))
        self.obs_dim = 3 + 15 * n_cubes + 7
        self.dim = self.obs_dim + 3 * n_cubes + 3

    def read(self, d: mujoco.MjData, goal: np.ndarray) -> np.ndarray:
        """The flat state: observation, achieved goal, desired goal.

        Velocities are site Jacobians times ``qvel`` as numpy matrix products, exactly as
        gymnasium-robotics computes them; the rest (scaling by dt, differences, the Euler
        angles) is elementwise, done on Python floats, which round the same as numpy's
        float64 ufuncs. The whole vector is then built in one go.
        """
        m, dt, qvel = self.m, self.dt, d.qvel
        jacp, jacr = self.jacp, self.jacr
        gx, gy, gz = d.site_xpos[self.grip].tolist()
        mujoco.mj_jacSite(m, d, jacp, None, self.grip)
        vx, vy, vz = (jacp @ qvel).tolist()
        gvx, gvy, gvz = vx * dt, vy * dt, vz * dt
        pos: list[float] = []
        rel: list[float] = []
        rot: list[float] = []
        velp: list[float] = []
        velr: list[float] = []
        for sid in self.cubes:
            px, py, pz = d.site_xpos[sid].tolist()
            pos += (px, py, pz)
            rel += (px - gx, py - gy, pz - gz)
            rot += _mat2euler(d.site_xmat[sid])
            mujoco.mj_jacSite(m, d, jacp, jacr, sid)
            ox, oy, oz = (jacp @ qvel).tolist()
            velp += (ox * dt - gvx, oy * dt - gvy, oz * dt - gvz)
            wx, wy, wz = (jacr @ qvel).tolist()
            velr += (wx * dt, wy * dt, wz * dt)
        fr, fl = d.qpos[self.finger_qpos].tolist()
        fvr, fvl = d.qvel[self.finger_qvel].tolist()
        return np.array(
            [
                gx,
                gy,
                gz,
                *pos,
                *rel,
                fr,
                fl,
                *rot,
                *velp,
                *velr,
                gvx,
                gvy,
                gvz,
                fvr * dt,
                fvl * dt,
                *pos,
                *goal.tolist(),
            ]
        )


_EPS4 = np.finfo(np.float64).eps * 4.0


def _mat2euler(flat_mat: np.ndarray) -> tuple[float, float, float]:
    # gymnasium-robotics' rotations.mat2euler for one matrix, in scalar math (same libm calls).
    m00, m01, m02, m10, m11, m12, _, _, m22 = flat_mat.tolist()
    cy = math.sqrt(m22 * m22 + m12 * m12)
    if cy > _EPS4:
        return (-math.atan2(m12, m22), -math.atan2(-m02, cy), -math.atan2(m01, m00))
    return (0.0, -math.atan2(-m02, cy), -math.atan2(-m10, m11))
