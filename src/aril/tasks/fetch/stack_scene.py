"""Two-cube stacking on the Fetch table: ``aril/FetchStack2-v0``.

A thin subclass of gymnasium-robotics' :class:`MujocoFetchEnv`: same robot, same table, same
5 cm cubes, same 20-substep control at 25 Hz. Only the scene (two cubes), the goal and the
success test differ from ``FetchPickAndPlace-v4``.
"""

from __future__ import annotations

import os
from importlib import resources

# First, so that gymnasium-robotics is imported quietly (its notice kept off stderr).
from aril.tasks.fetch.robotics import gymnasium_robotics

# isort: split
import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.utils.ezpickle import EzPickle
from gymnasium_robotics.envs.fetch import MujocoFetchEnv
from gymnasium_robotics.utils import rotations

CUBE_HALF = 0.025
"""Half the cube edge (m): the cubes are 5 cm, as in FetchPickAndPlace."""

GOAL_TOL = 0.05
"""Bottom cube: largest 3-D distance (m) from the goal that counts as placed."""

STACK_XY_TOL = 0.03
"""Top cube: largest horizontal offset (m) from the bottom cube that counts as stacked."""

STACK_Z_TOL = 0.012
"""Top cube: largest deviation (m) of its height above the bottom cube from one cube edge."""

OBJ_RANGE = 0.15
"""Cube start positions are the gripper's start (x, y) plus U(-OBJ_RANGE, OBJ_RANGE) (m)."""

TARGET_RANGE = 0.15
"""The goal is the gripper's start (x, y) plus U(-TARGET_RANGE, TARGET_RANGE) (m), on the table."""

MIN_GRIPPER_DIST = 0.1
"""Cubes start at least this far (m, horizontally) from the gripper, as in FetchPickAndPlace."""

MIN_CUBE_DIST = 0.1
"""The two cubes start at least this far apart (m, horizontally)."""

MIN_GOAL_DIST = 0.08
"""The goal is at least this far (m, horizontally) from both cube starts, so that no cube
starts on the spot where the stack has to be built."""


def stack_success(achieved_goal: np.ndarray, desired_goal: np.ndarray) -> np.ndarray:
    """Whether one cube is at the goal and the other sits on top of it.

    Either cube may be the bottom one. Works on single goals of shape ``(6,)``/``(3,)`` or on
    batches ``(..., 6)``/``(..., 3)``.

    Args:
        achieved_goal: both cube centres, ``[x0, y0, z0, x1, y1, z1]``.
        desired_goal: the goal ``[x, y, z]`` for the bottom cube's centre.

    Returns:
        A float array (1.0 for success), with the batch shape of the inputs.
    """
    ag = np.asarray(achieved_goal, dtype=np.float64)
    g = np.asarray(desired_goal, dtype=np.float64)
    c0, c1 = ag[..., 0:3], ag[..., 3:6]

    def on_goal_with_top(bottom: np.ndarray, top: np.ndarray) -> np.ndarray:
        placed = np.linalg.norm(bottom - g, axis=-1) < GOAL_TOL
        dxy = np.linalg.norm(top[..., :2] - bottom[..., :2], axis=-1)
        dz = top[..., 2] - bottom[..., 2]
        stacked = (dxy < STACK_XY_TOL) & (np.abs(dz - 2 * CUBE_HALF) < STACK_Z_TOL)
        return placed & stacked

    return (on_goal_with_top(c0, c1) | on_goal_with_top(c1, c0)).astype(np.float64)


def _scene_xml() -> str:
    assets = os.path.join(os.path.dirname(gymnasium_robotics.__file__), "envs", "assets")
    text = resources.files("aril.tasks.fetch").joinpath("assets/stack2.xml").read_text()
    return text.replace("{ASSETS}", assets)


class FetchStack2Env(MujocoFetchEnv, EzPickle):
    """Stack two 5 cm cubes on a goal spot on the Fetch table.

    **Task.** The goal is a spot on the table. The episode succeeds when one cube rests at the
    goal and the other sits on top of it (either cube may be the bottom one):

    - bottom cube centre within ``GOAL_TOL`` = 0.05 m (3-D) of the goal;
    - top cube centre within ``STACK_XY_TOL`` = 0.03 m horizontally of the bottom cube's, and its
      height above the bottom cube within ``STACK_Z_TOL`` = 0.012 m of one cube edge (0.05 m).

    The goal is at table height (the bottom cube's centre), sampled like FetchPickAndPlace's
    table goals: gripper start (x, y) + U(-0.15, 0.15). Cubes start at table height, each at
    least 0.1 m from the gripper and from each other, and the goal at least 0.08 m from both.

    **Action.** ``Box(-1, 1, (4,))``: end-effector displacement (x 0.05 m per step) and gripper,
    exactly as in FetchPickAndPlace.

    **Observation** (the Fetch layout, with 15 numbers per cube; velocities are per control
    step, i.e. multiplied by dt = 0.04 s, as in gymnasium-robotics):

    ======  ==========================================================  =========
    index   quantity                                                    unit
    ======  ==========================================================  =========
    0-2     gripper (``robot0:grip``) position x, y, z                  m
    3-5     cube 0 position x, y, z                                     m
    6-8     cube 1 position x, y, z                                     m
    9-11    cube 0 position relative to the gripper                     m
    12-14   cube 1 position relative to the gripper                     m
    15-16   right, left finger joint positions                          m
    17-19   cube 0 rotation (XYZ Euler angles)                          rad
    20-22   cube 1 rotation (XYZ Euler angles)                          rad
    23-25   cube 0 linear velocity relative to the gripper              m/step
    26-28   cube 1 linear velocity relative to the gripper              m/step
    29-31   cube 0 angular velocity                                     rad/step
    32-34   cube 1 angular velocity                                     rad/step
    35-37   gripper linear velocity                                     m/step
    38-39   right, left finger joint velocities                         m/step
    ======  ==========================================================  =========

    ``achieved_goal`` (6) is both cube positions ``[x0, y0, z0, x1, y1, z1]``; ``desired_goal``
    (3) is the goal spot. aril's flat learner state is observation (40) + achieved goal (6) +
    desired goal (3) = 49 numbers, the paper's 2-cube state size.

    **Reward.** Sparse: 0 on success, -1 otherwise (``reward_type="dense"``: minus the bottom
    cube's distance to the goal plus the top cube's distance to its spot on the bottom cube,
    taking the better of the two orders).

    **Episode end.** Registered with ``max_episode_steps=100``. Two picks and two places take
    the scripted expert 39 steps on average and at most 52 over 200 instances from reset
    (``aril expert-check --task stack2 --episodes 200``), so 100 leaves a learner room for a
    regrasp or two; 100 is also the authors' cut-off for a valid expert demonstration.
    """

    def __init__(self, reward_type: str = "sparse", **kwargs):
        initial_qpos = {
            "robot0:slide0": 0.405,
            "robot0:slide1": 0.48,
            "robot0:slide2": 0.0,
            "object0:joint": [1.25, 0.53, 0.4, 1.0, 0.0, 0.0, 0.0],
            "object1:joint": [1.25, 0.93, 0.4, 1.0, 0.0, 0.0, 0.0],
        }
        MujocoFetchEnv.__init__(
            self,
            # The base class only checks that this path exists; the scene itself is built in
            # _initialize_simulation from our XML with the gymnasium-robotics assets filled in.
            model_path=str(resources.files("aril.tasks.fetch").joinpath("assets/stack2.xml")),
            has_object=True,
            block_gripper=False,
            n_substeps=20,
            gripper_extra_height=0.2,
            target_in_the_air=False,
            target_offset=0.0,
            obj_range=OBJ_RANGE,
            target_range=TARGET_RANGE,
            distance_threshold=GOAL_TOL,
            initial_qpos=initial_qpos,
            reward_type=reward_type,
            **kwargs,
        )
        # The base class sizes desired_goal like achieved_goal (6); here the goal is one spot (3).
        self.observation_space["desired_goal"] = spaces.Box(-np.inf, np.inf, (3,), np.float64)
        EzPickle.__init__(self, reward_type=reward_type, **kwargs)

    # --- simulation -------------------------------------------------------------------------

    def _initialize_simulation(self):
        self.model = mujoco.MjModel.from_xml_string(_scene_xml())
        self.data = mujoco.MjData(self.model)
        self._model_names = self._utils.MujocoModelNames(self.model)
        self.model.vis.global_.offwidth = self.width
        self.model.vis.global_.offheight = self.height
        self._env_setup(initial_qpos=self.initial_qpos)
        self.initial_time = self.data.time
        self.initial_qpos = np.copy(self.data.qpos)
        self.initial_qvel = np.copy(self.data.qvel)

    def _reset_sim(self):
        mujoco.mj_resetData(self.model, self.data)
        self.data.time = self.initial_time
        self.data.qpos[:] = self.initial_qpos
        self.data.qvel[:] = self.initial_qvel
        grip_xy = self.initial_gripper_xpos[:2]
        placed: list[np.ndarray] = []
        for k in range(2):
            while True:
                xy = grip_xy + self.np_random.uniform(-self.obj_range, self.obj_range, size=2)
                if np.linalg.norm(xy - grip_xy) < MIN_GRIPPER_DIST:
                    continue
                if any(np.linalg.norm(xy - p) < MIN_CUBE_DIST for p in placed):
                    continue
                break
            placed.append(xy)
            qpos = self._utils.get_joint_qpos(self.model, self.data, f"object{k}:joint")
            qpos[:2] = xy
            self._utils.set_joint_qpos(self.model, self.data, f"object{k}:joint", qpos)
        self._cube_starts = np.array(placed)
        mujoco.mj_forward(self.model, self.data)
        return True

    def _sample_goal(self):
        grip_xy = self.initial_gripper_xpos[:2]
        starts = getattr(self, "_cube_starts", np.zeros((0, 2)))
        while True:
            xy = grip_xy + self.np_random.uniform(-self.target_range, self.target_range, size=2)
            if all(np.linalg.norm(xy - s) >= MIN_GOAL_DIST for s in starts):
                return np.array([xy[0], xy[1], self.height_offset])

    # --- observation, reward, success ----------------------------------------------------------

    def generate_mujoco_observations(self):
        m, d, u = self.model, self.data, self._utils
        dt = self.n_substeps * m.opt.timestep
        grip_pos = u.get_site_xpos(m, d, "robot0:grip")
        grip_velp = u.get_site_xvelp(m, d, "robot0:grip") * dt
        robot_qpos, robot_qvel = u.robot_get_obs(m, d, self._model_names.joint_names)
        pos, rel, rot, velp, velr = [], [], [], [], []
        for k in range(2):
            p = u.get_site_xpos(m, d, f"object{k}")
            pos.append(p)
            rel.append(p - grip_pos)
            rot.append(rotations.mat2euler(u.get_site_xmat(m, d, f"object{k}")))
            velp.append(u.get_site_xvelp(m, d, f"object{k}") * dt - grip_velp)
            velr.append(u.get_site_xvelr(m, d, f"object{k}") * dt)
        return (
            grip_pos,
            np.concatenate(pos),
            np.concatenate(rel),
            robot_qpos[-2:],
            np.concatenate(rot),
            np.concatenate(velp),
            np.concatenate(velr),
            grip_velp,
            robot_qvel[-2:] * dt,
        )

    def _is_success(self, achieved_goal, desired_goal):
        return stack_success(achieved_goal, desired_goal)

    def compute_reward(self, achieved_goal, goal, info):
        if self.reward_type == "sparse":
            return stack_success(achieved_goal, goal) - 1.0
        ag = np.asarray(achieved_goal)
        c0, c1 = ag[..., 0:3], ag[..., 3:6]
        top = np.array([0.0, 0.0, 2 * CUBE_HALF])

        def cost(bottom, upper):
            return np.linalg.norm(bottom - goal, axis=-1) + np.linalg.norm(
                upper - (bottom + top), axis=-1
            )

        return -np.minimum(cost(c0, c1), cost(c1, c0))

    def _render_callback(self):
        sites_offset = (self.data.site_xpos - self.model.site_pos).copy()
        site_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "target0")
        # Draw the goal pad on the table surface rather than at the cube centre.
        self.model.site_pos[site_id] = self.goal - sites_offset[0] - np.array([0, 0, CUBE_HALF])
        mujoco.mj_forward(self.model, self.data)
