"""Gymnasium's ``Pusher-v5`` (a 7-joint arm pushes a cylinder to a goal) as an aril task.

The generic family (:mod:`aril.tasks.gym`) supplies the env wrapper, instances from the
env's own ``reset(seed=...)``, exact snapshots, the step timer and a camera; this file
states the expert, the success test, the goal entries and the sizes. The flat state is the
observation itself (its goal is already last): ``qpos[:7], qvel[:7]``, the wrist
(``tips_arm``), the object and the goal positions. Actions are joint torques in [-2, 2]^7.

Success: gymnasium states none. The object's centre within 5 cm of the goal's in the table
plane (xy): 5 cm is half the object's diameter, so the object covers the goal; xy, because
the goal body sits 4.8 cm below the object's centre, so a 3-D test under 5 cm would hardly
ever pass.

The expert pushes the object inside the gripper's U (the crossbar ``tips_arm`` and its two
0.1 m fingers). Each step, from the state alone: if the object sits in the U, drive the
seat point (against the crossbar, shifted toward the finger on the side the push turns to)
4 cm past the object toward the goal; if it is in the U's mouth, slide in; otherwise orbit
the object at table height until the wrist is 0.2 m behind it. The wrist's Cartesian
velocity (with soft heading and tilt limits and a weak posture) is solved by least squares
over the Jacobian of the expert's own copy of the model, dropping joints pushed into a
limit, and tracked by a computed-torque velocity loop (Pusher has no gravity). Run it::

    aril --plugin examples/pusher_task.py expert-check --task gym_pusher --episodes 200 --json
"""

import os

import gymnasium
import mujoco
import numpy as np

from aril.tasks import register_task
from aril.tasks.gym import gym_task
from aril.tasks.sizes import standard_presets

# The expert's own copy of the scene, for kinematics (it reads nothing of the env's data).
_M = mujoco.MjModel.from_xml_path(
    os.path.join(os.path.dirname(gymnasium.__file__), "envs/mujoco/assets/pusher_v5.xml")
)
_D = mujoco.MjData(_M)
_TIP = _M.body("tips_arm").id
_LO, _HI = _M.jnt_range[:7, 0], _M.jnt_range[:7, 1]
_SHOULDER = np.array([0.0, -0.6])  # shoulder pan axis in the table plane
Z_PUSH = -0.28  # wrist height: crossbar at the object's mid-height, clear of the table
P = dict(
    kp=5.0,
    kr=3.0,
    wmax=1.0,
    kv=12.0,
    vmax=0.5,
    press=0.04,
    band=0.8,
    cone=1.4,
    mouth=0.2,
    orbit_r=0.2,
    orbit_ok=0.3,
    orbit_step=0.6,
    up_ok=0.9,
    dn_ok=0.1,
    roll_ok=0.25,
    wpost=0.03,
    q_nom=(0.0, 0.8, 0.0, -1.0, 0.0, 0.0, 0.0),
    w_home=3.0,
)


def _wrap(a):
    return np.arctan2(np.sin(a), np.cos(a))


def _plan(tip, R, obj, goal):
    """Seat offset from the wrist, that point's target, and the heading error."""
    u = (goal[:2] - obj[:2]) / (np.linalg.norm(goal[:2] - obj[:2]) + 1e-9)
    hx = np.arctan2(R[1, 0], R[0, 0])  # heading of the U's opening
    H = np.array([[np.cos(hx), -np.sin(hx)], [np.sin(hx), np.cos(hx)]])
    a = _wrap(np.arctan2(u[1], u[0]) - hx)  # push direction relative to that heading
    # Heading: near radial (what the arm reaches best) but with u inside the pushing cone.
    r = _wrap(np.arctan2(*(obj[:2] - _SHOULDER)[::-1]) - hx)
    lo, hi = max(r - P["band"], a - P["cone"]), min(r + P["band"], a + P["cone"])
    yaw = np.clip(0.0, lo, hi) if lo <= hi else np.clip(0.0, a - P["cone"], a + P["cone"])
    sy = -0.03 * np.clip(a / 0.5, -1.0, 1.0)  # seat toward the finger the push turns to
    seat, mouth = H @ np.array([0.07, sy]), H @ np.array([P["mouth"], sy])
    c = obj[:2] - tip[:2]
    cl = H.T @ c  # object centre in the U's frame
    if 0.04 < cl[0] < 0.12 and abs(cl[1]) < 0.07:  # seated: push past the object
        return seat, np.append(obj[:2] + P["press"] * u, Z_PUSH), yaw
    if 0.12 <= cl[0] < P["mouth"] + 0.05 and abs(cl[1] - sy) < 0.04:  # in the mouth
        return seat, np.append(obj[:2], Z_PUSH), yaw
    # Orbit (radius shrinking to the mouth distance) until behind, then go to the mouth.
    phi = _wrap(np.arctan2(-mouth[1], -mouth[0]) - np.arctan2(-c[1], -c[0]))
    if abs(phi) < P["orbit_ok"]:
        return np.zeros(2), np.append(obj[:2] - mouth, Z_PUSH), yaw
    dm = np.linalg.norm(mouth)
    rho = dm + (P["orbit_r"] - dm) * min(1.0, abs(phi) / 0.8)
    ang = np.arctan2(-c[1], -c[0]) + np.clip(phi, -P["orbit_step"], P["orbit_step"])
    step = obj[:2] + rho * np.array([np.cos(ang), np.sin(ang)])
    return np.zeros(2), np.append(step, Z_PUSH), yaw


def expert(flat: np.ndarray) -> np.ndarray:
    """Joint torques in [-2, 2]^7 from the current state (qpos, qvel, tip, object, goal)."""
    q, dq, obj, goal = flat[:7], flat[7:14], flat[17:20], flat[20:23]
    _D.qpos[:7], _D.qvel[:7] = q, dq
    mujoco.mj_forward(_M, _D)
    tip, R = _D.xpos[_TIP].copy(), _D.xmat[_TIP].reshape(3, 3).copy()
    off, target, yaw = _plan(tip, R, obj, goal)
    p = tip + np.append(off, 0.0)
    v = P["kp"] * (target - p)
    v[:2] *= min(1.0, P["vmax"] / (np.linalg.norm(v[:2]) + 1e-9))
    v[2] = np.clip(v[2], -P["vmax"], P["vmax"])
    # Fingers may pitch up (the arm cannot keep the U level near the shoulder), not down or
    # rolled into the table; large turns are made slowly.
    ex, ey = R[:, 0], R[:, 1]
    w = ey * (ex[2] - np.clip(ex[2], -np.sin(P["dn_ok"]), np.sin(P["up_ok"])))
    w -= ex * (ey[2] - np.clip(ey[2], -np.sin(P["roll_ok"]), np.sin(P["roll_ok"])))
    w = P["kr"] * (w + np.array([0.0, 0.0, yaw]))
    w *= min(1.0, P["wmax"] / (np.linalg.norm(w) + 1e-9))
    jp, jr = np.zeros((3, _M.nv)), np.zeros((3, _M.nv))
    mujoco.mj_jac(_M, _D, jp, jr, p, _TIP)
    q_nom = np.array(P["q_nom"])
    q_nom[0] = np.arctan2(target[1] - _SHOULDER[1], target[0] - _SHOULDER[0])
    # The posture term dominates while the wrist is high (as a disturbance leaves it).
    wp = P["wpost"] + P["w_home"] * np.clip((tip[2] + 0.2) / 0.1, 0.0, 1.0)
    J = np.vstack([jp[:, :7], jr[:, :7], wp * np.eye(7)])
    e = np.concatenate([v, w, wp * (q_nom - q)])
    free = np.ones(7)
    for _ in range(3):  # joints at a limit and driven into it are dropped, then re-solve
        dq_des = np.linalg.lstsq(J * free, e, rcond=None)[0] * free
        blocked = ((q < _LO + 0.02) & (dq_des < 0)) | ((q > _HI - 0.02) & (dq_des > 0))
        if not (blocked & (free > 0)).any():
            break
        free[blocked] = 0.0
    M = np.zeros((_M.nv, _M.nv))
    mujoco.mj_fullM(_M, M, _D.qM)
    tau = M[:7, :7] @ (P["kv"] * (dq_des - dq)) + _D.qfrc_bias[:7] + _M.dof_damping[:7] * dq
    return np.clip(tau, -2.0, 2.0)


def success(s: np.ndarray) -> bool:
    """The object's centre within 5 cm of the goal's, in the table plane."""
    return bool(np.hypot(s[17] - s[20], s[18] - s[21]) < 0.05)


TASK = register_task(
    gym_task(
        name="gym_pusher",
        gym_id="Pusher-v5",
        expert=expert,
        success=success,
        goal=(20, 21, 22),  # the goal's position, already the observation's last numbers
        # The expert from reset, 200 episodes: max 264 steps (mean 121.8) -> 264 * 1.25 =
        # 330 (gymnasium's own episodes are 100 steps, too short for a scripted push).
        max_steps=330,
        gripper_xyz=(14, 15, 16),  # the wrist, tips_arm
        objects=((17, 18, 19),),
        # PL's N on validation (scripts/task_sizes.py; 2 seeds x 50): 0.00 at every N from 1 to
        # 80, so the rule has no N to choose (it would pick N = 1, a tie at 0). BC does not
        # learn this 330-step push at these sizes; N = 40 leaves AL 20 active demonstrations.
        presets=standard_presets(40),
    ),
    replace=True,  # re-running the file (a worker, a test) registers the same task again
)
