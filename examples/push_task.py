"""A user's task, registered from outside the package: gymnasium-robotics' ``FetchPush-v4``.

A cube is pushed across the table to a goal on the table; the gripper is blocked closed, so
there is no grasp. This one file is everything aril needs: the instance sampler, the success
rule, a scripted state-feedback expert that can take over from any state, the training
defaults and the sizes of each experiment preset. Load it with ``aril --plugin``::

    aril --plugin examples/push_task.py expert-check --task push --episodes 200 --seed 0 --json
    aril --plugin examples/push_task.py table1 --task push --preset quick \\
        --out results/push --report

or put its path in ``ARIL_PLUGINS`` (a path list) for every aril command and worker process.

The state is pick-and-place's: 31 numbers, the 25-number Fetch observation, the cube
position (achieved goal) and the goal. Solved when the cube is within 5 cm of the goal
(gymnasium-robotics' ``distance_threshold``).
"""

from __future__ import annotations

import numpy as np

from aril.settings import al_setting
from aril.tasks import TaskSizes, register_task
from aril.tasks.fetch import TABLE_CUBE_Z, FetchTask, cube_at_goal, fetch_layout

# --- instances -------------------------------------------------------------------------------

GRIPPER_START_XY = np.array([1.3631266691, 0.7490993325])
"""FetchPush-v4's ``initial_gripper_xpos[:2]`` (m): with no extra gripper height the arm
settles 2 cm further out than in pick and place. gymnasium samples the cube and the goal
around this point, and so do we."""

OBJ_RANGE = TARGET_RANGE = 0.15
"""Half-widths (m) of the squares the cube and the goal are drawn from (gymnasium's)."""

MIN_CUBE_DIST = 0.1
"""The cube starts at least this far (m) from the gripper start (gymnasium's rule)."""

GOAL_TOL = 0.05
"""Success radius (m), gymnasium's ``distance_threshold``."""


def sample_scene(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The cube at the gripper start (x, y) + U(-0.15, 0.15)^2, at least 0.1 m from it; the
    goal on the table at the gripper start + U(-0.15, 0.15)^2, redrawn if the cube already
    meets it (an instance solved before the first step tests nothing)."""
    while True:
        xy = GRIPPER_START_XY + rng.uniform(-OBJ_RANGE, OBJ_RANGE, size=2)
        if np.linalg.norm(xy - GRIPPER_START_XY) >= MIN_CUBE_DIST:
            break
    while True:
        gxy = GRIPPER_START_XY + rng.uniform(-TARGET_RANGE, TARGET_RANGE, size=2)
        if np.linalg.norm(gxy - xy) >= GOAL_TOL:
            break
    return xy[None, :], np.array([gxy[0], gxy[1], TABLE_CUBE_Z])


# --- the expert ------------------------------------------------------------------------------
#
# Every step it re-derives the push line (cube -> goal) and where the gripper stands on it:
# approach a stand-off point behind the cube (low if the straight path misses the cube, over
# it otherwise), come down to pushing height, then drive the contact point ahead of the cube
# towards the goal; a cube that drifts off the line is lined up afresh. The phases blend
# through linear funnels (_ramp), so the action is a continuous function of the state.

GAIN = 15.0
"""Proportional gain from position error (m) to action (1 action unit = 0.05 m per step)."""

PUSH_Z = 0.425
"""Grip-site height (m) while pushing. The closed fingers reach 1.85 cm below the grip site
and the gripper touches the table at 0.417, so at 0.425 the fingertips clear the table by
6 mm and the fingers cover the cube's lower half (its centre is at 0.425)."""

TRAVEL_Z = 0.50
"""Grip-site height (m) for crossing over the cube: fingertips 3 cm above its top (0.45)."""

OVER_Z = 0.48
"""Above this grip height (m) the fingertips clear the cube top, so sideways motion is safe."""

CONTACT = 0.0385
"""Cube centre to grip site (m) along the push line when the fingers touch the cube's face:
cube half-size 0.025 + finger half-thickness 0.0135."""

STANDOFF = 0.06
"""Distance (m) behind the cube centre at which the gripper lines up (and descends):
``CONTACT`` plus ~2 cm, so fingertips coming down there miss the cube at any yaw (its
half-diagonal is 0.035)."""

CLEAR = (0.047, 0.012)
"""A straight low path whose closest point is farther than ``CLEAR[0] + CLEAR[1]`` (m) from
the cube centre passes it (cube half-size, up to its half-diagonal, plus the finger
footprint); under ``CLEAR[0]`` the gripper must go over the cube."""

CLOSER = (0.002, 0.006)
"""Funnel (m) of how much closer to the cube centre the straight path gets than the gripper
is now: a path that does not approach the cube is clear even near it."""

LINE_ERR = (0.025, 0.02)
"""Funnel of the line-up error (m): at most ``LINE_ERR[0]`` (pushing sits at 0.0215) the
gripper may be low; beyond the sum it travels high (when the path is blocked)."""

LAT_DEAD = 0.008
"""Lateral offset (m) from the push line kept, not corrected, while driving. The fingers
stick to the cube's face, so the cube moves with the gripper: driving straight along the
line takes it to the goal even off-centre, while a sideways correction pressed on would
only drag the cube off the line (and the offset would never close)."""

DRIVE_LAT = (0.01, 0.006)
"""Funnel of the lateral offset (m) over which the drive fades out: with no load on the
face, the fingers slide along it and re-centre (the fingertips cover +-1.5 cm of its
+-2.5 cm)."""

CONTACT_LAT = (0.016, 0.01)
"""Funnel of the lateral offset (m) over which the gripper backs off from the cube to the
stand-off point, to line up afresh (re-approach)."""

LOW_OK = (0.012, 0.015)
"""Funnel of the grip height above ``PUSH_Z`` (m) over which pushing fades in as the gripper
comes down: no pushing with the fingers over the cube top."""

GAP = 0.008
"""While not driving, the gripper waits this far (m) off the cube's face: pressed on it, a
sideways move drags the cube along (friction) instead of sliding the fingers to re-centre."""

PUSH_LEAD = 0.04
"""How far (m) ahead of the contact point the push aims, capped by the remaining distance:
sets the pushing speed (``GAIN * PUSH_LEAD`` = 0.6 action units, about 3 cm per step)."""


def _ramp(x: float, start: float, width: float) -> float:
    """0 below ``start``, rising linearly to 1 at ``start + width``."""
    return float(min(1.0, max(0.0, (x - start) / width)))


def _segment_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance from point ``p`` to the segment ``a``-``b`` (2-D)."""
    ab = b - a
    t = float(np.dot(p - a, ab) / max(float(np.dot(ab, ab)), 1e-12))
    return float(np.linalg.norm(a + min(1.0, max(0.0, t)) * ab - p))


def push_expert(state: np.ndarray) -> np.ndarray:
    """One step of "push the cube to the goal", decided from the current state alone."""
    s = np.asarray(state, dtype=np.float64)
    grip, cube, goal = s[0:3], s[3:6], s[28:31]
    to_goal = goal[:2] - cube[:2]
    dist = float(np.linalg.norm(to_goal))
    # The push direction; undefined at the goal, but there the task is solved.
    u = to_goal / max(dist, 1e-9)
    n = np.array([-u[1], u[0]])
    rel = grip[:2] - cube[:2]
    along, lat = float(rel @ u), float(rel @ n)  # along < 0: behind the cube
    standoff = cube[:2] - STANDOFF * u

    # How far the gripper is from lined up behind the cube: its lateral offset, and how far
    # it sits ahead of the stand-off point (being further behind on the line is fine).
    line_err = float(np.hypot(lat, max(0.0, along + STANDOFF)))
    # Can it slide straight to the stand-off point at pushing height without hitting the cube?
    # Yes if the path keeps clear of it, or if the path comes no closer to it than the gripper
    # already is (backing off from a face, e.g. to re-centre behind it).
    path_dist = _segment_dist(cube[:2], grip[:2], standoff)
    closer = float(np.linalg.norm(rel)) - path_dist
    path_clear = max(_ramp(path_dist, *CLEAR), 1.0 - _ramp(closer, *CLOSER))
    # Rise only when off the line *and* the cube is in the way; from far away on a clear
    # path the gripper stays low and saves the trip up and down.
    rise = _ramp(line_err, *LINE_ERR) * (1.0 - path_clear)

    # Once low and behind the cube: close in to touch it while near its line, and drive it
    # towards the goal only while on the line; as the lateral offset grows the drive fades
    # first (the fingers re-centre along the face), then the gripper backs off to the
    # stand-off point (re-approach).
    # (Behind: the grip site at least 1 cm short of touching distance along the line.)
    ready = (1.0 - _ramp(grip[2] - PUSH_Z, *LOW_OK)) * (1.0 - _ramp(along, -CONTACT + 0.01, 0.01))
    close = ready * (1.0 - _ramp(abs(lat), *CONTACT_LAT))
    drive = ready * (1.0 - _ramp(abs(lat), *DRIVE_LAT))
    lead = min(dist, PUSH_LEAD)
    target_xy = standoff + (close * (STANDOFF - CONTACT - GAP) + drive * (GAP + lead)) * u
    # While driving, a small lateral offset is kept, not corrected: the fingers stick to the
    # face, so a sideways correction would drag the cube off its line, not re-centre them.
    target_xy += drive * float(np.clip(lat, -LAT_DEAD, LAT_DEAD)) * n

    # Current height counts as travel height when higher (no pointless dive while crossing).
    travel_z = max(TRAVEL_Z, min(grip[2], 0.6))
    target_z = PUSH_Z + (travel_z - PUSH_Z) * rise

    # Sideways motion waits for the fingertips to clear the cube if the path is blocked.
    over = _ramp(grip[2], OVER_Z - 0.01, 0.01)
    move_xy = max(path_clear, over, close)

    a = np.zeros(4)
    dxy = GAIN * (target_xy - grip[:2]) * move_xy
    norm = float(np.linalg.norm(dxy))
    a[:2] = dxy / max(1.0, norm)  # clip by length, not per axis: keeps the push direction
    a[2] = np.clip(GAIN * (target_z - grip[2]), -1.0, 1.0)
    a[3] = -1.0  # blocked gripper: ignored by the env
    return a


# --- the task --------------------------------------------------------------------------------

# The paper's 1-cube sizes (Table 3: N = 60, gamma = 0.5, mu = 5, k = 1.5 without rollouts,
# 6 with 5-step rollouts) carry over: pushing is a 1-cube task of the same length.
_AL_DAE = al_setting(60, 0.5, 5, k=1.5, horizon=0)
_AL_ROLLOUT5 = al_setting(60, 0.5, 5, k=6.0, horizon=5)

TASK = register_task(
    FetchTask(
        name="push",
        title="Fetch push",
        gym_id="FetchPush-v4",
        n_cubes=1,
        max_steps=50,
        obs_dim=25,
        state_layout=fetch_layout(1),
        sample_scene=sample_scene,
        success=cube_at_goal(25, GOAL_TOL),
        expert=push_expert,
        train_defaults={"dae_hidden": (8, 8)},  # as pick and place: one cube, 31 numbers
        presets={
            "paper": TaskSizes(
                test_instances=300,
                table1_seeds=25,
                table1={"al_dae": _AL_DAE, "al_rollout5": _AL_ROLLOUT5},
                fp_seeds=10,
                fp_demos=60,
                fp_multiple=8.0,
            ),
            "quick": TaskSizes(
                test_instances=100,
                table1_seeds=7,
                table1={"al_dae": _AL_DAE, "al_rollout5": _AL_ROLLOUT5},
                fp_seeds=3,
                fp_demos=60,
                fp_multiple=8.0,
                gamma_seeds=2,
                manual_seeds=2,
            ),
            "smoke": TaskSizes(
                test_instances=4,
                table1_seeds=1,
                table1={
                    "al_dae": al_setting(4, 0.5, 1, 1.5, 0),
                    "al_rollout5": al_setting(4, 0.5, 2, 6.0, 5),
                },
                fp_seeds=1,
                fp_demos=4,
                fp_multiple=8.0,
            ),
        },
    ),
    replace=True,
)
