"""``stack2``: two 5 cm cubes, one placed on the goal spot and the other on top of it,
100 steps, in aril's own scene ``aril/FetchStack2-v0`` (:mod:`aril.tasks.fetch.stack_scene`).

State: 49 numbers = the 40-number observation + both cube positions + the goal. Solved
when one cube rests within 5 cm of the goal and the other sits on top of it
(:func:`aril.tasks.fetch.stack_scene.stack_success`); either cube may be at the bottom.
"""

from __future__ import annotations

import numpy as np

from aril.settings import al_setting
from aril.tasks.fetch import stack_scene as scene
from aril.tasks.fetch.experts import stack2_expert
from aril.tasks.fetch.layout import GRIPPER_START_XYZ, TABLE_CUBE_Z, fetch_layout
from aril.tasks.fetch.task import FetchTask
from aril.tasks.registry import TaskSizes

GYM_ID = "aril/FetchStack2-v0"
OBS_DIM = 40
N_CUBES = 2


def sample_scene(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Both cubes at the gripper start (x, y) + U(-0.15, 0.15)^2, at least 0.1 m from it
    and from each other; the goal on the table, at least 0.08 m from both cube starts."""
    grip_xy = GRIPPER_START_XYZ[:2]
    placed: list[np.ndarray] = []
    while len(placed) < N_CUBES:
        xy = grip_xy + rng.uniform(-scene.OBJ_RANGE, scene.OBJ_RANGE, size=2)
        if np.linalg.norm(xy - grip_xy) < scene.MIN_GRIPPER_DIST:
            continue
        if any(np.linalg.norm(xy - p) < scene.MIN_CUBE_DIST for p in placed):
            continue
        placed.append(xy)
    while True:
        gxy = grip_xy + rng.uniform(-scene.TARGET_RANGE, scene.TARGET_RANGE, size=2)
        if all(np.linalg.norm(gxy - p) >= scene.MIN_GOAL_DIST for p in placed):
            break
    return np.array(placed), np.array([gxy[0], gxy[1], TABLE_CUBE_Z])


def success(state: np.ndarray) -> bool:
    """Whether the flat state has one cube on the goal and the other on top of it."""
    ag = state[OBS_DIM : OBS_DIM + 3 * N_CUBES]
    return bool(scene.stack_success(ag, state[-3:]))


PRESETS = {
    "paper": TaskSizes(
        # The authors tested on 40 saved states; 100 narrows the interval at a cost we
        # can afford.
        test_instances=100,
        table1_seeds=12,  # Table 1: 10 + 2 seeds
        table1={
            # Table 3: N = 300 (no rollouts, mu = 25) and 200 (5 steps, mu = 5), 1.1x.
            "al_dae": al_setting(300, 0.5, 25, k=1.1, horizon=0),
            "al_rollout5": al_setting(200, 0.5, 5, k=1.1, horizon=5),
        },
        fp_seeds=10,
        fp_demos=300,
        fp_multiple=2.2,  # the authors' code
    ),
    "quick": TaskSizes(
        test_instances=20,
        table1_seeds=1,
        table1={
            "al_dae": al_setting(60, 0.5, 15, k=1.1, horizon=0),
            "al_rollout5": al_setting(40, 0.5, 10, k=1.1, horizon=5),
        },
        fp_seeds=1,
        fp_demos=60,
        fp_multiple=2.2,
    ),
    "smoke": TaskSizes(
        test_instances=2,
        table1_seeds=1,
        table1={
            "al_dae": al_setting(3, 0.5, 1, k=1.1, horizon=0),
            "al_rollout5": al_setting(2, 0.5, 1, k=1.1, horizon=5),
        },
        fp_seeds=1,
        fp_demos=2,
        fp_multiple=2.2,
    ),
}

TASK = FetchTask(
    name="stack2",
    title="Fetch 2-Cubes Stack",
    gym_id=GYM_ID,
    gym_entry_point="aril.tasks.fetch.stack_scene:FetchStack2Env",
    n_cubes=N_CUBES,
    max_steps=100,
    obs_dim=OBS_DIM,
    state_layout=fetch_layout(N_CUBES),
    sample_scene=sample_scene,
    success=success,
    expert=stack2_expert,
    train_defaults={
        # Paper, Table 2: DAE 2 x 32 hidden units for 2 cubes.
        "dae_hidden": (32, 32),
        # Stacking is a 100-step, four-phase task on which plain behavioural cloning
        # compounds its errors. On the validation stream (3 seeds x 60 validation instances,
        # never the test set; `aril validate-choices --check stack2_recipe`), success with
        # input noise 0.3 and 3000 steps / noise 0.3, 1000 steps / plain, 3000 steps /
        # plain, 1000 steps: N=100 0.450 / 0.150 / 0.194 / 0.067, N=200 0.533 / 0.161 /
        # 0.239 / 0.106, N=300 0.656 / 0.250 / 0.339 / 0.150; this recipe was best on every
        # seed at every N.
        "policy_steps": 3000,
        "policy_input_noise": 0.3,
    },
    presets=PRESETS,
)
