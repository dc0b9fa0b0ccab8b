"""A Meta-World task that aril does not build in, registered from outside the package:
``window-open-v3`` (the Sawyer arm slides a window open by its handle).

aril's Meta-World family (:mod:`aril.tasks.metaworld`) runs any Meta-World v3 env once it is
told, as plain data, what Meta-World's env class does in code: how an instance is drawn,
what the reset moves, where the observation reads the object and how success is tested.
This file states those facts for window-open (each with where in Meta-World it comes from),
names Meta-World's scripted policy as the expert and gives the sizes of each experiment
preset. Nothing in the package changes. Load it with ``aril --plugin``::

    aril --plugin examples/window_open_task.py expert-check --task mw_window_open \\
        --episodes 200 --seed 0 --json
    aril --plugin examples/window_open_task.py table1 --task mw_window_open --preset quick \\
        --out results/window_open --report

or put its path in ``ARIL_PLUGINS`` (a path list) for every aril command and worker process.

The env is aril's :class:`~aril.tasks.metaworld.env.MetaWorldEnv`: its lean step gives
Meta-World's own observation and success bit for bit (``tests/test_window_open_plugin.py``
checks it against ``SawyerWindowOpenEnvV3.step``), and its snapshots restore exactly.
"""

from __future__ import annotations

from aril.tasks import register_task
from aril.tasks.metaworld.specs import MetaWorldSpec
from aril.tasks.metaworld.task import metaworld_task
from aril.tasks.metaworld.tasks import metaworld_presets

# --- what Meta-World's SawyerWindowOpenEnvV3 does, as data ----------------------------------
#
# Sources: metaworld 3.1.1, metaworld/envs/sawyer_window_open_v3.py (the env) and
# metaworld/policies/sawyer_window_open_v3_policy.py (the expert).

SPEC = MetaWorldSpec(
    name="mw_window_open",
    env_name="window-open-v3",
    title="Meta-World window open",
    # The expert from reset, 200 episodes (`expert-check --episodes 200 --seed 0`): max 96
    # steps (mean 86.7) -> 96 * 1.25 = 120 -> 120, the budget rule of the six built-in
    # tasks (aril.tasks.metaworld.specs); on instance seeds 0-199 with Meta-World's 500-step
    # horizon (scripts/metaworld_expert_stats.py's from_reset) also max 96 (mean 87.2).
    max_steps=120,
    # An instance is the window's position: the env's `_random_reset_space`, its constructor's
    # obj_low / obj_high. The height is fixed (0.16), so the draw is uniform in (x, y) only.
    reset_low=(-0.1, 0.7, 0.16),
    reset_high=(0.1, 0.9, 0.16),
    # Meta-World keeps every draw: `reset_model` has no object-goal distance test (the goal
    # is the draw moved 0.2 m in x, never near it).
    min_obj_goal_xy=None,
    success_rule="window handle within 5 cm of the goal in x",
    policy="SawyerWindowOpenV3Policy",
    # `reset_model` sets `model.body("window").pos` to the draw. The reset's hand-settling
    # steps run before that line, so they must already see the window where Meta-World's
    # first `reset_model` put it: naming the body lets aril's one-pass reset place it first.
    moved_body="window",
    # `_get_pos_objects`: `self._get_site_pos("handleOpenStart")`, a site's position, no
    # offset.
    obj_source=("site", "handleOpenStart", None),
    # `_get_quat_objects`: `np.zeros(4)`. The state's object quaternion (indices 7-10, and
    # 25-28 of the previous frame) is always [0, 0, 0, 0] on this task.
    obj_quat=("zeros", ""),
    # `evaluate_state`: success is `target_to_obj <= TARGET_RADIUS` (0.05), where
    # `compute_reward` takes target_to_obj = norm(obj[0] - target[0]), the handle's distance
    # to the goal along x alone (the goal, `_target_pos`, is the draw + (0.2, 0, 0)).
    success_test=("x", 0.05),
)

# --- sizes -----------------------------------------------------------------------------------
#
# The PL budget N was chosen on the validation stream, never on test instances, as for the
# six built-in tasks (scripts/metaworld_sizes.py's rule): PL trained on N expert demos (the
# collect stream of seed s, `TrainConfig.for_task` defaults), scored on 50 validation
# instances (`evaluate_policy(bundle, task, 50, seed=s, stream="validation")`), seeds 0 and
# 1; N is the grid value whose mean success is nearest 0.675 (the middle of the 0.5-0.85 band
# where PL is clearly short of the expert and active learning has room). Mean validation
# success at N = 1, 2, 3, 5, 10 (seed 0, seed 1 in brackets):
#     0.02 (0.04, 0.00)  0.20 (0.28, 0.12)  0.70 (0.42, 0.98)  0.96 (0.92, 1.00)  1.00 (1.00, 1.00)
# -> N = 3 (|0.70 - 0.675| = 0.025; next, N = 5 at 0.96). The two seeds at N = 3 lie far
# apart (0.42, 0.98): two seeds fix N only roughly. Window-open is learnt from few
# demonstrations, like drawer-open (also N = 3), so an AL run has one round of 2 active
# demonstrations (gamma = 0.5: 1 passive, then round(1.5) = 2 active): little room for AL,
# stated as it is.
N_DEMOS = 3

# The sizes in each preset are the built-in Meta-World tasks' for this N: the paper's 1-cube
# gates with their constants unchanged (k = 1.5 without rollouts, 6 with 5-step rollouts),
# gamma = 0.5 and mu = 5 (whether tuned constants transfer to another robot and task is the
# question); paper 12 seeds x 200 test instances, quick 2 x 50, smoke a few seconds.
PRESETS = metaworld_presets(N_DEMOS)

# --- the task --------------------------------------------------------------------------------

# metaworld_task registers the spec under both names (mw_window_open, window-open-v3) and
# builds the task: the MetaWorldEnv, instances drawn from `reset_low/high`, Meta-World's
# policy (clipped to [-1, 1]) as the expert, Meta-World's camera and action scale.
# `replace=True`: re-running the file (a worker process, a test) re-registers the same task.
TASK = register_task(metaworld_task(SPEC, PRESETS), replace=True)
