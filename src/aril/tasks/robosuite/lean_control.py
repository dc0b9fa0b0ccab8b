"""robosuite's Panda control substep (OSC_POSE arm, GRIP gripper) with its Python overhead
taken off and its numbers unchanged, bit for bit.

robosuite runs its controllers in every one of a control step's 25 physics substeps, through
``FixedBaseRobot.control`` -> ``CompositeController.run_controller`` ->
``OperationalSpaceController.run_controller`` and ``SimpleGripController.run_controller``.
About three quarters of a step's time is that Python. :class:`LeanControl` does the same float
operations on the same arrays, in the same order, calling robosuite's own numba kernels
(``opspace_matrices``, ``nullspace_torques``), and leaves out what
changes no number the simulation or the observation reads:

- the action-width check, which rebuilds the action limits three times a substep;
- the composite controller's second, identical ``update_state`` in each substep;
- name lookups (``site_name2id``), done once here instead of five times a substep;
- six ``mj_jacSite`` calls a substep (each wanting only half its output): two here, one per
  site, each giving the position and rotation Jacobians that the six gave;
- the gripper's constant ``bias`` and ``weight``, computed once (the same two expressions);
- numpy's ``cross`` (three calls a substep, slow for 3-vectors) in ``orientation_error``,
  ``vstack`` and ``clip``: the same float operations in scalar form or straight ufuncs;
- the proprioceptive history (``recent_qpos``, ``recent_ee_acc``, ...) pushed at each policy
  step, which only Wipe's reward reads.

The policy step's goal setting is robosuite's own ``set_goal`` (once a step, cheap). The
result is checked against robosuite's ``env.step`` in ``tests/test_robosuite.py``.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
from robosuite.utils.control_utils import nullspace_torques, opspace_matrices


def _orientation_error(desired: np.ndarray, current: np.ndarray) -> np.ndarray:
    """robosuite's ``orientation_error`` in scalar arithmetic, the same float operations:
    ``0.5 * (cross(rc1, rd1) + cross(rc2, rd2) + cross(rc3, rd3))`` over the matrices'
    columns, each cross product's component one product minus another (numpy's ``cross``
    rounds each product, as Python does), the sums left to right."""
    (c11, c12, c13), (c21, c22, c23), (c31, c32, c33) = current.tolist()
    (d11, d12, d13), (d21, d22, d23), (d31, d32, d33) = desired.tolist()
    out = []
    for k in range(3):
        # column k of each: current (a1, a2, a3) = (c1k, c2k, c3k), desired likewise.
        a1, a2, a3 = (c11, c21, c31) if k == 0 else (c12, c22, c32) if k == 1 else (c13, c23, c33)
        b1, b2, b3 = (d11, d21, d31) if k == 0 else (d12, d22, d32) if k == 1 else (d13, d23, d33)
        out.append((a2 * b3 - a3 * b2, a3 * b1 - a1 * b3, a1 * b2 - a2 * b1))
    (x0, y0, z0), (x1, y1, z1), (x2, y2, z2) = out
    return np.array([0.5 * (x0 + x1 + x2), 0.5 * (y0 + y1 + y2), 0.5 * (z0 + z1 + z2)])


class LeanControl:
    """The control substep of one robosuite single-arm robot with a BASIC composite
    controller (one OSC arm, one GRIP gripper): ``control(action, policy_step)``.

    Built after every (hard) reset: it holds the robot's controllers and the sim's arrays.

    Raises:
        ValueError: the robot's controllers are not what this reproduces (then use robosuite's
            own ``robot.control``).
    """

    def __init__(self, robot: Any) -> None:
        comp = robot.composite_controller
        arm = robot.part_controllers.get("right")
        grip = robot.part_controllers.get("right_gripper")
        parts = list(robot.part_controllers)
        ok = (
            type(robot).__name__ == "FixedBaseRobot"
            and parts == ["right", "right_gripper"]
            and type(arm).__name__ == "OperationalSpaceController"
            and type(grip).__name__ == "SimpleGripController"
            and arm.input_ref_frame == "base"
            and arm.interpolator_pos is None
            and arm.interpolator_ori is None
            and arm.uncoupling
            and arm.num_ref_sites == 1
            and arm.lite_physics
            and grip.interpolator is None
            and grip.use_action_scaling
            and all(robot._enabled_parts.get(p, False) for p in parts)
            and list(comp.arms) == ["right"]
        )
        if not ok:
            raise ValueError("LeanControl reproduces only a BASIC OSC_POSE + GRIP single arm")
        sim = robot.sim
        self._robot, self._comp, self._arm, self._grip = robot, comp, arm, grip
        self._m, self._d = sim.model._model, sim.data._data
        d = self._d
        self._qpos, self._qvel = d.qpos, d.qvel
        self._site_xpos, self._site_xmat = d.site_xpos, d.site_xmat
        self._qfrc_bias, self._ctrl = d.qfrc_bias, d.ctrl
        self._ref_id = sim.model.site_name2id(arm.ref_name)
        self._base_id = sim.model.site_name2id(f"{arm.naming_prefix}{arm.part_name}_center")
        self._qvel_index = arm.qvel_index
        self._qpos_index = arm.qpos_index
        self._nv = self._m.nv
        ctrlrange = sim.model.actuator_ctrlrange
        arm_act = robot._ref_actuators_indexes_dict["right"]
        grip_act = robot._ref_actuators_indexes_dict["right_gripper"]
        self._arm_act, self._grip_act = arm_act, grip_act
        # FixedBaseRobot.control's clip bounds, read from the model as it reads them.
        self._arm_lo, self._arm_hi = ctrlrange[arm_act, 0], ctrlrange[arm_act, 1]
        self._grip_lo, self._grip_hi = ctrlrange[grip_act, 0], ctrlrange[grip_act, 1]
        # SimpleGripController.run_controller's action scaling: constants of the actuator.
        ctrl_range = np.stack([grip.actuator_min, grip.actuator_max], axis=-1)
        self._grip_bias = 0.5 * (ctrl_range[:, 1] + ctrl_range[:, 0])
        self._grip_weight = 0.5 * (ctrl_range[:, 1] - ctrl_range[:, 0])
        self._grip_qpos_index, self._grip_qvel_index = grip.qpos_index, grip.qvel_index

    def control(self, action: np.ndarray, policy_step: bool) -> None:
        """One substep of ``FixedBaseRobot.control(action, policy_step)``'s numbers."""
        arm, grip = self._arm, self._grip
        # CompositeController.update_state: the arm's origin is its base site's pose.
        arm.update_origin(
            np.array(self._site_xpos[self._base_id]),
            np.array(self._site_xmat[self._base_id].reshape([3, 3])),
        )
        if policy_step:
            self._comp.set_goal(action)
        torques = self._arm_torques(arm)
        vels = self._grip_vels(grip)
        # np.clip(x, lo, hi) is minimum(maximum(x, lo), hi) (NaN propagates in both).
        self._ctrl[self._arm_act] = np.minimum(np.maximum(torques, self._arm_lo), self._arm_hi)
        self._ctrl[self._grip_act] = np.minimum(np.maximum(vels, self._grip_lo), self._grip_hi)

    # --- the OSC -------------------------------------------------------------------------------

    def _update_arm(self, arm: Any) -> None:
        """``Controller.update()`` with ``lite_physics`` (no forward), one reference site."""
        m, d, nv, idx = self._m, self._d, self._nv, self._qvel_index
        ref = self._ref_id
        arm.ref_pos[:] = np.array(self._site_xpos[ref])
        arm.ref_ori_mat[:, :] = np.array(self._site_xmat[ref].reshape([3, 3]))
        jacp = np.zeros((3, nv))
        jacr = np.zeros((3, nv))
        mujoco.mj_jacSite(m, d, jacp, jacr, ref)
        qvel = self._qvel
        arm.ref_pos_vel[:] = np.array(np.dot(jacp, qvel))
        arm.ref_ori_vel[:] = np.array(np.dot(jacr, qvel))
        arm.J_pos[:, :] = np.array(jacp.reshape((3, -1))[:, idx])
        arm.J_ori[:, :] = np.array(jacr.reshape((3, -1))[:, idx])
        arm.J_full[:3, :] = arm.J_pos  # np.vstack's values, without building a new array
        arm.J_full[3:, :] = arm.J_ori
        arm.joint_pos = np.array(self._qpos[self._qpos_index])
        arm.joint_vel = np.array(qvel[idx])
        mass_matrix = np.ndarray(shape=(nv, nv), dtype=np.float64, order="C")
        mujoco.mj_fullM(m, mass_matrix, d.qM)
        mass_matrix = np.reshape(mass_matrix, (len(qvel), len(qvel)))
        arm.mass_matrix = mass_matrix[idx, :][:, idx]
        arm.new_update = False

    def _arm_torques(self, arm: Any) -> np.ndarray:
        """``OperationalSpaceController.run_controller()`` (base frame, no interpolators,
        uncoupled position and orientation)."""
        if arm.new_update:
            self._update_arm(arm)
        desired_world_pos = arm.origin_pos + np.dot(arm.origin_ori, arm.goal_pos)
        desired_world_ori = np.dot(arm.origin_ori, arm.goal_ori)
        ori_error = _orientation_error(desired_world_ori, arm.ref_ori_mat)
        position_error = desired_world_pos - arm.ref_pos
        # The base site's velocities (zero on a fixed base, computed as robosuite does).
        jacp = np.zeros((3, self._nv))
        jacr = np.zeros((3, self._nv))
        mujoco.mj_jacSite(self._m, self._d, jacp, jacr, self._base_id)
        base_pos_vel = np.array(np.dot(jacp, self._qvel))
        vel_pos_error = -(arm.ref_pos_vel - base_pos_vel)
        kp, kd = arm.kp, arm.kd
        desired_force = np.multiply(np.array(position_error), np.array(kp[0:3])) + np.multiply(
            vel_pos_error, kd[0:3]
        )
        base_ori_vel = np.array(np.dot(jacr, self._qvel))
        vel_ori_error = -(arm.ref_ori_vel - base_ori_vel)
        desired_torque = np.multiply(np.array(ori_error), np.array(kp[3:6])) + np.multiply(
            vel_ori_error, kd[3:6]
        )
        _lambda_full, lambda_pos, lambda_ori, nullspace_matrix = opspace_matrices(
            arm.mass_matrix, arm.J_full, arm.J_pos, arm.J_ori
        )
        decoupled_force = np.dot(lambda_pos, desired_force)
        decoupled_torque = np.dot(lambda_ori, desired_torque)
        decoupled_wrench = np.concatenate([decoupled_force, decoupled_torque])
        torques = np.dot(arm.J_full.T, decoupled_wrench) + self._qfrc_bias[self._qvel_index]
        torques += nullspace_torques(
            arm.mass_matrix, nullspace_matrix, arm.initial_joint, arm.joint_pos, arm.joint_vel
        )
        arm.torques = torques
        arm.new_update = True
        return torques

    # --- the gripper -----------------------------------------------------------------------------

    def _grip_vels(self, grip: Any) -> np.ndarray:
        """``SimpleGripController.run_controller()`` (no interpolator, action scaling)."""
        if grip.new_update:
            # GripperController.update(): the joints, which robosuite caches (unused here).
            grip.joint_pos = np.array(self._qpos[self._grip_qpos_index])
            grip.joint_vel = np.array(self._qvel[self._grip_qvel_index])
            grip.new_update = False
        desired_qvel = np.array(grip.goal_qvel)
        grip.vels = self._grip_bias + self._grip_weight * desired_qvel
        grip.new_update = True
        return grip.vels
