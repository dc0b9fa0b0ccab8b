"""``pick_and_place``: gymnasium-robotics' ``FetchPickAndPlace-v4``, one 5 cm cube to a goal
on the table or in the air, 50 steps.

State: 31 numbers = the 25-number Fetch observation + the cube position (achieved goal) +
the goal. Solved when the cube is within 5 cm of the goal (gymnasium-robotics' rule).
"""

from __future__ import annotations

import numpy as np

from aril.settings import al_setting
from aril.tasks.fetch.experts import pick_and_place_expert
from aril.tasks.fetch.layout import GRIPPER_START_XYZ, TABLE_CUBE_Z, cube_at_goal, fetch_layout
from aril.tasks.fetch.task import FetchTask
from aril.tasks.registry import TaskSizes

GOAL_TOL = 0.05
"""FetchPickAndPlace's success distance (m) between the cube and the goal."""

OBS_DIM = 25


def sample_scene(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """gymnasium-robotics' distributions: the cube at the gripper start (x, y) +
    U(-0.15, 0.15)^2, at least 0.1 m from it; the goal at the gripper start +
    U(-0.15, 0.15)^3, on the table, lifted by U(0, 0.45) half of the time."""
    grip_xy = GRIPPER_START_XYZ[:2]
    while True:
        xy = grip_xy + rng.uniform(-0.15, 0.15, size=2)
        if np.linalg.norm(xy - grip_xy) >= 0.1:
            break
    cube = np.array([xy[0], xy[1], TABLE_CUBE_Z])
    while True:
        goal = GRIPPER_START_XYZ + rng.uniform(-0.15, 0.15, size=3)
        goal[2] = TABLE_CUBE_Z
        if rng.uniform() < 0.5:
            goal[2] += rng.uniform(0.0, 0.45)
        # gymnasium-robotics would keep a goal the cube already meets (about 1.5% of draws);
        # such an instance needs no demonstration and tests nothing, so redraw.
        if np.linalg.norm(goal - cube) >= GOAL_TOL:
            break
    return xy[None, :], goal


# Table 3 of the paper: N = 60, gamma = 0.5, mu = 5, threshold 1.5x (no rollouts) and 6x
# (5-step rollouts) the train-set error.
_AL_DAE = al_setting(60, 0.5, 5, k=1.5, horizon=0)
_AL_ROLLOUT5 = al_setting(60, 0.5, 5, k=6.0, horizon=5)

PRESETS = {
    "paper": TaskSizes(
        # The authors' code tested on 300 saved states.
        test_instances=300,
        table1_seeds=25,  # Table 1: 22 + 3 seeds
        table1={"al_dae": _AL_DAE, "al_rollout5": _AL_ROLLOUT5},
        gamma_seeds=13,  # Figure 2 (left): "average ... over 13 different experiments"
        # The paper does not say which estimator its Figure 2 (left) used: sweep both of
        # Table 3's 1-cube settings.
        gamma_settings=(_AL_DAE, _AL_ROLLOUT5),
        fp_seeds=10,
        fp_demos=60,
        fp_multiple=8.0,  # the authors' code
        manual_seeds=50,  # section 4.1: "33 times out of 50"
        manual_setting=_AL_DAE,
        # The paper's manual AL scores the initial state; Table 3's 1-cube 5-step setting
        # scores the imagined rollout, as for autonomous AL.
        manual_rollout_setting=_AL_ROLLOUT5,
    ),
    "quick": TaskSizes(
        test_instances=100,
        # 7 seeds, so that a clear result can reach p < 0.05 (7-0: p = 0.016); with 4, even
        # 4-0 is p = 0.125. The paper's N and training budgets.
        table1_seeds=7,
        table1={"al_dae": _AL_DAE, "al_rollout5": _AL_ROLLOUT5},
        # The other experiments only show that every part runs, at sizes that keep
        # `make reproduce` inside 12 minutes on two cores: a fresh clone took 13.7 min with
        # 2 gamma, 3 failure-prediction and 6 manual-AL seeds (2026-12-15).
        gamma_seeds=1,
        gamma_settings=(al_setting(30, 0.5, 5, 1.5, 0), al_setting(30, 0.5, 5, 6.0, 5)),
        fp_seeds=2,
        fp_demos=60,
        fp_multiple=8.0,
        manual_seeds=2,
        manual_setting=al_setting(30, 0.5, 5, 1.5, 0),
        manual_rollout_setting=al_setting(30, 0.5, 5, 6.0, 5),
    ),
    "smoke": TaskSizes(
        test_instances=4,
        table1_seeds=1,
        table1={
            "al_dae": al_setting(4, 0.5, 1, 1.5, 0),
            "al_rollout5": al_setting(4, 0.5, 2, 6.0, 5),
        },
        gamma_seeds=1,
        gamma_settings=(al_setting(4, 0.5, 2, 1.5, 0), al_setting(4, 0.5, 2, 6.0, 5)),
        fp_seeds=1,
        fp_demos=4,
        fp_multiple=8.0,
        manual_seeds=1,
        manual_setting=al_setting(4, 0.5, 2, 1.5, 0),
        manual_rollout_setting=al_setting(4, 0.5, 2, 6.0, 2),
    ),
}

TASK = FetchTask(
    name="pick_and_place",
    title="Fetch 1-Cube pick and place",
    gym_id="FetchPickAndPlace-v4",
    n_cubes=1,
    max_steps=50,
    obs_dim=OBS_DIM,
    state_layout=fetch_layout(1),
    sample_scene=sample_scene,
    success=cube_at_goal(OBS_DIM, GOAL_TOL),
    expert=pick_and_place_expert,
    # Paper, Table 2: DAE 2 x 8 hidden units for 1 cube.
    train_defaults={"dae_hidden": (8, 8)},
    presets=PRESETS,
)
