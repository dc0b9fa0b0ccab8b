"""``MetaWorldEnv``: one Meta-World v3 task with aril's env protocol.

The protocol is :class:`aril.tasks.protocol.TaskEnv`: seeded instances, a lean step
(:meth:`MetaWorldEnv.advance`), exact snapshots and a flat float64 state. The numbers are
Meta-World's own, bit for bit: the lean step moves the mocap and the fingers with the same
float operations as ``SawyerXYZEnv.step`` and reads the observation and the success straight
from MuJoCo's arrays, skipping what only the reward needs (the contact loops of
``touching_object``, scipy's ``Rotation`` object, ``mj_forward``).
"""

from __future__ import annotations

import math
import pickle
from collections.abc import Callable
from typing import Any, ClassVar

import gymnasium as gym
import metaworld
import mujoco
import numpy as np
from gymnasium import spaces
from metaworld.env_dict import ALL_V3_ENVIRONMENTS
from metaworld.sawyer_xyz_env import SawyerXYZEnv

from aril.tasks.metaworld.instances import MetaWorldInstance, MetaWorldSnapshot, sample_instance
from aril.tasks.metaworld.rotation import quat_from_matrix
from aril.tasks.metaworld.specs import FRAME_DIM, STATE_DIM, MetaWorldSpec, get_spec
from aril.tasks.reset import InstanceSeeds, check_instance, split_options
from aril.tasks.snapshot import PhysicsState

_GOAL = STATE_DIM - 3  # the goal's index in the flat state


# --- the env -----------------------------------------------------------------------------------

# Where each task's observation takes the object from (Meta-World's `_get_pos_objects` and
# `_get_quat_objects`): ("body" | "geom", name, offset added to the position or None), then
# the quaternion as ("geom", name) = scipy's Rotation.from_matrix(geom_xmat).as_quat()
# (x, y, z, w) or ("body", name) = MuJoCo's body xquat (w, x, y, z), as Meta-World has it.
_OBJ_SOURCE: dict[str, tuple[str, str, tuple[float, float, float] | None, tuple[str, str]]] = {
    "reach-v3": ("body", "obj", None, ("geom", "objGeom")),
    "push-v3": ("body", "obj", None, ("geom", "objGeom")),
    "pick-place-v3": ("body", "obj", None, ("geom", "objGeom")),
    "drawer-open-v3": ("body", "drawer_link", (0.0, -0.16, 0.0), ("body", "drawer_link")),
    "door-open-v3": ("geom", "handle", None, ("geom", "handle")),
    "button-press-topdown-v3": ("body", "button", (0.0, 0.0, 0.193), ("body", "button")),
}

# Each task's success test in `evaluate_state`: ("tcp", r) fingertip centre within r of the
# target; ("dist", r) object within r of the target; ("x", r) / ("z", r) object within r of
# the target along one axis.
_SUCCESS: dict[str, tuple[str, float]] = {
    "reach-v3": ("tcp", 0.05),
    "push-v3": ("dist", 0.05),
    "pick-place-v3": ("dist", 0.07),
    "drawer-open-v3": ("dist", 0.03),
    "door-open-v3": ("x", 0.08),
    "button-press-topdown-v3": ("z", 0.024),
}


class MetaWorldEnv(gym.Env):
    """A Meta-World v3 env (MT1 style: the goal in the observation), wrapped for aril.

    What it adds to Meta-World's env (the unwrapped class, no ``TimeLimit``):

    - **Instances.** ``reset(seed=s)`` starts :func:`sample_instance` ``(task, s)``;
      ``reset(options={"instance": inst})`` starts a given :class:`MetaWorldInstance`; a plain
      ``reset()`` draws the next instance seed from the last seed given. Task sampling on
      reset is off: the instance's vector is set with Meta-World's ``set_task`` and frozen.
    - **Episode rules.** An episode *terminates* at the first solved step (Meta-World's
      ``info["success"]``) and is *truncated* after ``max_steps`` control steps.
    - **Lean step.** :meth:`advance` gives Meta-World's observation and success, bit for bit,
      without its reward; :meth:`step` adds the reward (Meta-World's ``evaluate_state``).
    - **Exact state.** :meth:`snapshot` / :meth:`restore` capture and restore everything the
      future depends on; a restored env replays actions into bit-identical observations.

    Args:
        task: aril name (``mw_push``) or Meta-World name (``push-v3``).
        max_steps: control steps in an episode; default the spec's budget.
        render_mode: ``None`` or ``"rgb_array"``.
        width: render width (pixels).
        height: render height (pixels).
        camera_name: a camera of Meta-World's scene (``corner``, ``corner2``, ``corner3``,
            ``corner4``, ``topview``, ``behindGripper``, ``gripperPOV``).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 80}

    _MOCAP_QUAT = np.array([1.0, 0.0, 1.0, 0.0])
    """The hand orientation Meta-World's step sets every time."""

    def __init__(
        self,
        task: str,
        max_steps: int | None = None,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
        camera_name: str = "corner",
    ) -> None:
        spec = get_spec(task)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.task_spec: MetaWorldSpec = spec
        self.task_name = spec.name
        """aril task name."""
        self.env_name = spec.env_name
        """Meta-World env name."""
        self.max_steps = spec.max_steps if max_steps is None else int(max_steps)
        if self.max_steps <= 0:
            raise ValueError(f"max_steps must be positive, got {max_steps}")
        self.render_mode = render_mode
        self._cls = ALL_V3_ENVIRONMENTS[spec.env_name]
        self.mw: SawyerXYZEnv = self._cls(
            render_mode=render_mode, width=width, height=height, camera_name=camera_name
        )
        """The Meta-World env (unwrapped)."""
        u = self.mw
        self._m, self._d = u.model, u.data
        self.steps = 0
        """Control steps taken in the current episode."""
        self.physics_steps = 0
        """Control steps simulated by :meth:`physics_step` since construction (a reset's
        hand-settling steps are not counted)."""
        self.instance: MetaWorldInstance | None = None
        self._seeds = InstanceSeeds()
        self._physics = PhysicsState(self._m, self._d)
        # One set_task before any reset switches the goal into the observation; it also
        # rebuilds Meta-World's `sawyer_observation_space`, whose bounds its step clips to.
        self._set_task(sample_instance(spec.name, 0).rand_vec)
        self._build_readers(camera_name)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float64)
        self.observation_space = self._make_observation_space()
        self._state = np.zeros(STATE_DIM)
        self._prev_clipped: list[float] = [0.0] * FRAME_DIM
        self._solved = False

    # --- gymnasium API ------------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; see the class docstring for how the instance is chosen.

        Options: ``instance`` (a :class:`MetaWorldInstance`).
        """
        inst, _ = split_options(options)
        if inst is None:
            inst = sample_instance(self.task_name, self._seeds.next(seed))
        else:
            self._check_instance(inst)
        self._apply(inst)
        return self.flat_state(), {"instance": inst}

    def step(self, action) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply one control action; terminated means solved, truncated means out of time.

        The reward and ``info`` are Meta-World's ``evaluate_state`` (plus ``is_success``).
        """
        a = self._clipped(action)
        state, success, out_of_time = self.advance(a)
        u = self.mw
        if u._did_see_sim_exception:
            reward, info = 0.0, {"success": False}
        else:
            # The reward reads contacts and constraint forces (touching_object), which the lean
            # step does not compute; mj_forward does not change the integration state.
            mujoco.mj_forward(self._m, self._d)
            reward, info = u.evaluate_state(u._last_stable_obs, np.array(a))
        info = dict(info, is_success=success)
        return state, float(reward), success, out_of_time and not success, info

    def render(self) -> np.ndarray:
        """An RGB frame (``render_mode="rgb_array"``), upright.

        Meta-World's corner cameras look at the scene upside down (its frames were flipped
        by mujoco-py); such a camera's frame is turned by 180 degrees here.
        """
        if self.render_mode != "rgb_array":
            raise RuntimeError("construct the env with render_mode='rgb_array' to render")
        # Cameras and lights are placed by mj_forward's camlight stage, which the lean step
        # skips; it does not change the integration state.
        mujoco.mj_forward(self._m, self._d)
        frame = self.mw.render()
        return np.ascontiguousarray(frame[::-1, ::-1]) if self._camera_upside_down() else frame

    def close(self) -> None:
        self.mw.close()

    def configure_camera(self, cam: dict[str, Any]) -> None:
        """Accepted for the env protocol: frames come from Meta-World's own ``corner``
        camera (the constructor's ``camera_name``), which frames the Sawyer's table."""

    # --- the render surface (what aril serve's camera reads) ----------------------------------

    @property
    def model(self) -> mujoco.MjModel:
        """The scene's ``MjModel`` (Meta-World's own: read it, do not change it)."""
        return self._m

    @property
    def data(self) -> mujoco.MjData:
        """The scene's ``MjData`` (Meta-World's own: read it, do not change it)."""
        return self._d

    def prepare_render(self) -> None:
        """Put into :attr:`model` what a picture shows and the physics does not: nothing to
        do here. Meta-World's ``reset_model`` itself moves the goal marker (site ``goal``)
        and the drawer, door or button box (:attr:`MetaWorldSpec.moved_body`) in the model;
        its step's re-placing of target sites writes ``site_xpos``, which every
        ``mj_forward`` recomputes from the model, so a picture owes it nothing."""

    # --- aril additions -------------------------------------------------------------------------

    def advance(self, action) -> tuple[np.ndarray, bool, bool]:
        """The lean step aril's loops use: ``(flat state, solved, out of time)``."""
        self.physics_step(action)
        self.steps += 1
        return self._state.copy(), self._solved, self.steps >= self.max_steps

    def physics_step(self, action) -> None:
        """Run one control step (``frame_skip`` physics substeps) without touching
        :attr:`steps`; Meta-World's own ``curr_path_length`` counts it, as its step would.

        The action is checked (shape ``(4,)``, finite) and clipped to [-1, 1].
        """
        ax, ay, az, g = self._clipped(action)
        u, m, d = self.mw, self._m, self._d
        # Meta-World's set_xyz_action: mocap += clip(a) * action_scale, clipped to the mocap
        # box; the quaternion is set to [1, 0, 1, 0]; the fingers get (g, -g). Python floats
        # are the same doubles; the arrays are views into MjData, looked up once.
        mocap = self._mocap_pos
        mx, my, mz = mocap.tolist()
        s = self._action_scale
        lx, ly, lz, hx, hy, hz = self._mocap_box
        mocap[0] = min(max(mx + ax * s, lx), hx)
        mocap[1] = min(max(my + ay * s, ly), hy)
        mocap[2] = min(max(mz + az * s, lz), hz)
        self._mocap_quat[:] = self._MOCAP_QUAT
        ctrl = self._ctrl
        ctrl[0] = g
        ctrl[1] = -g
        mujoco.mj_step(m, d, nstep=self._frame_skip)
        # Meta-World then runs mj_rnePostConstraint and mj_forward; neither changes the
        # integration state, and the observation and success need only the kinematics.
        mujoco.mj_kinematics(m, d)
        u.curr_path_length += 1
        self.physics_steps += 1
        if u._did_see_sim_exception:
            # Meta-World's step returns the last stable observation, unsuccessful.
            last = u._last_stable_obs
            self._state = np.array(last if last is not None else self._state, dtype=np.float64)
            self._solved = False
            return
        self._observe()

    def flat_state(self) -> np.ndarray:
        """The current 39-number observation (this frame, the previous one, the goal), float64.

        Meta-World's own observation, bit for bit (see :meth:`reference_step`).
        """
        return self._state.copy()

    def is_success(self) -> bool:
        """Whether the current simulator state solves the task (Meta-World's rule, exact)."""
        return self._solved

    def snapshot(self) -> MetaWorldSnapshot:
        """Capture the full simulator state, the Python state and the step count."""
        if self.instance is None:
            raise ValueError("snapshot before reset: the env holds no instance")
        u = self.mw
        last = u._last_stable_obs
        return MetaWorldSnapshot(
            task=self.task_name,
            instance=self.instance,
            physics=self._physics.get(),
            step=self.steps,
            path_length=int(u.curr_path_length),
            prev_obs=np.array(u._prev_obs, dtype=np.float64),
            last_stable_obs=None if last is None else np.array(last, dtype=np.float64),
            did_see_sim_exception=bool(u._did_see_sim_exception),
            state=self._state.copy(),
        )

    def restore(self, snap: MetaWorldSnapshot) -> None:
        """Return exactly to a :meth:`snapshot` of an env of the same task and instance.

        The env must hold the snapshot's instance (``reset(options={"instance":
        snap.instance})`` first): a reset also places the drawer, door or button in the
        model, which no snapshot of the state holds.
        """
        if snap.task != self.task_name:
            raise ValueError(f"snapshot is for task {snap.task!r}, not {self.task_name!r}")
        if self.instance is None or snap.instance != self.instance:
            raise ValueError(
                f"snapshot is of instance {snap.instance.rand_vec.tolist()}, but the env holds "
                f"{None if self.instance is None else self.instance.rand_vec.tolist()}; "
                "reset(options={'instance': snap.instance}) first"
            )
        u = self.mw
        self._physics.set(snap.physics)
        u.curr_path_length = snap.path_length
        u._prev_obs = snap.prev_obs.copy()
        u._last_stable_obs = None if snap.last_stable_obs is None else snap.last_stable_obs.copy()
        u._did_see_sim_exception = snap.did_see_sim_exception
        self.steps = snap.step
        self._state = snap.state.copy()
        self._prev_clipped = self._clip_frame(snap.prev_obs.tolist())
        self._solved = self._success(self._state[4:7].tolist()) and not snap.did_see_sim_exception

    def sample_instance(self, seed: int) -> MetaWorldInstance:
        """:func:`sample_instance` for this env's task."""
        return sample_instance(self.task_name, seed)

    def reference_step(self, action) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Meta-World's own ``step`` on the checked, clipped action (for tests and timing).

        Keeps this env's counters and state in line, so lean steps may follow. Meta-World
        refuses to step past its ``max_path_length`` (500).
        """
        a = np.array(self._clipped(action))
        obs, reward, terminated, truncated, info = self.mw.step(a)
        self.steps += 1
        self.physics_steps += 1
        self._state = np.array(obs, dtype=np.float64)
        self._prev_clipped = self._clip_frame(self.mw._prev_obs.tolist())
        self._solved = bool(info["success"])
        return obs, float(reward), terminated, truncated, info

    def reference_reset(self, inst: MetaWorldInstance) -> np.ndarray:
        """Start ``inst`` through Meta-World's own ``set_task`` and ``reset`` (for tests)."""
        self._check_instance(inst)
        self._set_task(inst.rand_vec)
        obs, _ = self.mw.reset()
        self._start(inst, obs)
        return self.flat_state()

    # --- internals --------------------------------------------------------------------------------

    def _check_instance(self, inst: object) -> None:
        check_instance(inst, MetaWorldInstance, self.task_name)

    def _set_task(self, rand_vec: np.ndarray) -> None:
        # MT1's task data: the env class, the vector, the goal visible. set_task freezes the
        # vector (no task sampling on reset). The env gets its own writable copy: some
        # reset_model methods keep views into it.
        data = {
            "env_cls": self._cls,
            "rand_vec": np.array(rand_vec, dtype=np.float64),
            "partially_observable": False,
        }
        self.mw.set_task(metaworld.Task(env_name=self.env_name, data=pickle.dumps(data)))
        if self.mw._partially_observable:
            raise RuntimeError("Meta-World env still hides the goal after set_task")

    def _apply(self, inst: MetaWorldInstance) -> None:
        """Start ``inst``: Meta-World's reset at half its cost, with the same result.

        Meta-World's ``reset`` runs ``reset_model`` twice: once from wherever the last
        episode ended, then again after ``mj_resetData``. Only the second determines the
        episode; the first matters only through what it writes into the model (the drawer,
        door or button box position), which this sets directly before the second.
        ``tests/test_metaworld_env.py`` checks the result against Meta-World's own reset.
        """
        u, m, d = self.mw, self._m, self._d
        self._set_task(inst.rand_vec)
        if self.task_spec.moved_body is not None:
            m.body(self.task_spec.moved_body).pos = inst.rand_vec
        u.curr_path_length = 0
        mujoco.mj_resetData(m, d)
        obs = u.reset_model()
        # Meta-World's reset: frame stacking starts with the first frame twice.
        u._prev_obs = obs[:FRAME_DIM].copy()
        obs[FRAME_DIM : 2 * FRAME_DIM] = u._prev_obs
        self._start(inst, obs.astype(np.float64))

    def _start(self, inst: MetaWorldInstance, obs: np.ndarray) -> None:
        u = self.mw
        target = np.asarray(u._target_pos, dtype=np.float64)
        self._target = target.tolist()
        # Meta-World clips the whole observation on every step, the goal too.
        lo, hi = self._clip_lo[_GOAL:], self._clip_hi[_GOAL:]
        self._goal_clipped = [
            min(max(v, a), b) for v, a, b in zip(self._target, lo, hi, strict=True)
        ]
        self._state = np.array(obs, dtype=np.float64)
        self._prev_clipped = self._clip_frame(u._prev_obs.tolist())
        self._solved = self._success(self._state[4:7].tolist())
        self.steps = 0
        self.instance = inst

    def _clipped(self, action) -> tuple[float, float, float, float]:
        if type(action) is np.ndarray and action.dtype == np.float64:
            a = action  # the common case, without np.asarray's overhead
        else:
            a = np.asarray(action, dtype=np.float64)
        if a.shape != (4,):
            raise ValueError(f"action must have shape (4,), got {a.shape}: {a.tolist()}")
        ax, ay, az, g = values = a.tolist()
        if not (math.isfinite(ax) and math.isfinite(ay) and math.isfinite(az) and math.isfinite(g)):
            raise ValueError(f"action has non-finite values: {values}")
        # np.clip(a, -1, 1) in scalar form: the same numbers.
        return (
            min(max(ax, -1.0), 1.0),
            min(max(ay, -1.0), 1.0),
            min(max(az, -1.0), 1.0),
            min(max(g, -1.0), 1.0),
        )

    def _build_readers(self, camera_name: str) -> None:
        """Look up once what each step reads, so the step itself does no name lookups."""
        u, m = self.mw, self._m
        self._frame_skip = int(u.frame_skip)
        self._action_scale = float(u.action_scale)
        self._mocap_box = tuple(
            np.asarray(u.mocap_low, dtype=np.float64).tolist()
            + np.asarray(u.mocap_high, dtype=np.float64).tolist()
        )
        if m.nmocap != 1 or m.nu != 2:
            raise RuntimeError(f"{self.env_name}: expected one mocap body and two actuators")
        # Views into MjData's buffers, valid as long as the MjData is (Meta-World keeps one).
        self._mocap_pos = self._d.mocap_pos[0]
        self._mocap_quat = self._d.mocap_quat
        self._ctrl = self._d.ctrl
        space = u.sawyer_observation_space
        self._clip_lo = space.low.astype(np.float64).tolist()
        self._clip_hi = space.high.astype(np.float64).tolist()
        if (
            self._clip_lo[:FRAME_DIM] != self._clip_lo[FRAME_DIM : 2 * FRAME_DIM]
            or self._clip_hi[:FRAME_DIM] != self._clip_hi[FRAME_DIM : 2 * FRAME_DIM]
        ):
            raise RuntimeError("both frames of the observation must have the same bounds")
        # Only the finitely bounded indices of a frame need clipping (hand, gripper).
        self._clip_idx = [
            (i, self._clip_lo[i], self._clip_hi[i])
            for i in range(FRAME_DIM)
            if math.isfinite(self._clip_lo[i]) or math.isfinite(self._clip_hi[i])
        ]

        def body(name: str) -> int:
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)

        def geom(name: str) -> int:
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)

        def site(name: str) -> int:
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name)

        d = self._d
        hand, rclaw, lclaw = body("hand"), body("rightclaw"), body("leftclaw")
        spec = self.task_spec
        table = _OBJ_SOURCE.get(self.env_name)
        if (spec.obj_source is None or spec.obj_quat is None) and table is None:
            raise ValueError(
                f"Meta-World task {spec.name!r} ({self.env_name}) states no obj_source and "
                "obj_quat, and is not one of aril's six"
            )
        kind, name, offset = spec.obj_source or table[:3]  # type: ignore[index]
        qkind, qname = spec.obj_quat or table[3]  # type: ignore[index]
        rows = {"body": (d.xpos, body), "geom": (d.geom_xpos, geom), "site": (d.site_xpos, site)}
        if kind not in rows or qkind not in ("body", "geom", "zeros"):
            raise ValueError(f"{spec.name}: unknown object source {kind!r} / {qkind!r}")
        pos_rows, find = rows[kind]
        pos_id = find(name)
        quat_id = body(qname) if qkind == "body" else geom(qname) if qkind == "geom" else 0
        for what, i in (("object", pos_id), ("quaternion", quat_id)):
            if i < 0:
                raise ValueError(f"{spec.name}: the scene has no {what} source {name!r}")
        xpos, xquat, geom_xmat = d.xpos, d.xquat, d.geom_xmat
        zeros = [0.0] * (FRAME_DIM - 11)

        def read_frame() -> list[float]:
            # Meta-World's _get_curr_obs_combined_no_goal: hand position, the finger
            # distance / 0.1 clipped to [0, 1], object position and quaternion, zeros.
            hx, hy, hz = xpos[hand].tolist()
            rx, ry, rz = xpos[rclaw].tolist()
            lx, ly, lz = xpos[lclaw].tolist()
            dx, dy, dz = rx - lx, ry - ly, rz - lz
            # np.linalg.norm of 3 numbers sums the squares left to right: the same float.
            grip = min(max(math.sqrt(dx * dx + dy * dy + dz * dz) / 0.1, 0.0), 1.0)
            ox, oy, oz = pos_rows[pos_id].tolist()
            if offset is not None:
                ox, oy, oz = ox + offset[0], oy + offset[1], oz + offset[2]
            if qkind == "body":
                quat = xquat[quat_id].tolist()
            elif qkind == "geom":
                quat = quat_from_matrix(geom_xmat[quat_id].tolist())
            else:  # the task's observation holds no rotation (window-open's handle)
                quat = [0.0, 0.0, 0.0, 0.0]
            return [hx, hy, hz, grip, ox, oy, oz, *quat, *zeros]

        self._read_frame: Callable[[], list[float]] = read_frame
        test = spec.success_test or _SUCCESS.get(self.env_name)
        if test is None:
            raise ValueError(f"Meta-World task {spec.name!r} states no success_test")
        skind, self._radius = test
        self._success_kind = skind
        self._tcp_sites = (site("rightEndEffector"), site("leftEndEffector"))
        self._camera_id = (
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, camera_name) if camera_name else -1
        )
        if camera_name and self._camera_id < 0:
            raise ValueError(f"{self.env_name} has no camera {camera_name!r}")

    def _clip_frame(self, frame: list[float]) -> list[float]:
        out = list(frame)
        for i, lo, hi in self._clip_idx:
            out[i] = min(max(out[i], lo), hi)
        return out

    def _observe(self) -> None:
        """Meta-World's ``_get_obs`` + clip, and its success test, from the kinematics."""
        frame = self._read_frame()
        clipped = frame.copy()
        for i, lo, hi in self._clip_idx:
            clipped[i] = min(max(clipped[i], lo), hi)
        state = np.array(clipped + self._prev_clipped + self._goal_clipped)
        u = self.mw
        # Meta-World's frame stacking keeps the unclipped frame; its step keeps the
        # clipped observation as the last stable one.
        u._prev_obs = np.array(frame)
        u._last_stable_obs = state
        self._prev_clipped = clipped
        self._state = state
        self._solved = self._success(clipped[4:7])

    def _success(self, obj: list[float]) -> bool:
        """Meta-World's ``info["success"]``, given the observation's object position."""
        kind, r = self._success_kind, self._radius
        tx, ty, tz = self._target
        if kind == "tcp":
            # reach: the fingertip centre (the mean of the two end-effector sites).
            sx = self._d.site_xpos
            ax, ay, az = sx[self._tcp_sites[0]].tolist()
            bx, by, bz = sx[self._tcp_sites[1]].tolist()
            px, py, pz = (ax + bx) / 2.0, (ay + by) / 2.0, (az + bz) / 2.0
        else:
            px, py, pz = obj
        if kind == "x":
            return abs(px - tx) <= r
        if kind == "z":
            return abs(tz - pz) <= r
        dx, dy, dz = px - tx, py - ty, pz - tz
        return math.sqrt(dx * dx + dy * dy + dz * dz) <= r

    def _make_observation_space(self) -> spaces.Box:
        """A box holding every state: Meta-World's clip bounds for the hand and the goal,
        [0, 1] for the gripper, [-1, 1] for the quaternion, 0 for the padding; the object
        position is unbounded (objects can be pushed off the table)."""
        lo = np.array(self._clip_lo, dtype=np.float64)
        hi = np.array(self._clip_hi, dtype=np.float64)
        for base in (0, FRAME_DIM):
            lo[base + 3], hi[base + 3] = 0.0, 1.0
            lo[base + 7 : base + 11], hi[base + 7 : base + 11] = -1.0, 1.0
            lo[base + 11 : base + FRAME_DIM], hi[base + 11 : base + FRAME_DIM] = 0.0, 0.0
        return spaces.Box(lo, hi, dtype=np.float64)

    def _camera_upside_down(self) -> bool:
        if self._camera_id < 0:
            return False
        # The camera's image "up" is the second column of its frame; pointing below the
        # horizon, the frame is upside down.
        return float(self._d.cam_xmat[self._camera_id].reshape(3, 3)[2, 1]) < 0.0
