"""The three robosuite 1.5.2 tasks aril runs (Panda: Lift, Stack, PickPlaceCan), as plain data.

Each :class:`RobosuiteSpec` names a robosuite env, its aril task name, the flat state and the
step budget. Nothing here imports robosuite.

The flat state (one table for all three tasks; ``state_layout`` names every index):

=========  ====================================================================================
index      content
=========  ====================================================================================
0-49       robosuite's ``robot0_proprio-state``, as robosuite concatenates it: joint positions
           (7), their cosines (7) and sines (7), joint velocities (7), joint accelerations
           (7; robosuite's own finite difference, noisy), end-effector site position (3),
           the hand body's quaternion (4, x y z w), the end-effector site's quaternion (4),
           finger positions (2) and velocities (2)
50-...     robosuite's ``object-state`` (Lift 10, Stack 23, PickPlaceCan 14 numbers; see each
           spec's ``object_obs``)
then       ``gripper_ramp``: the Panda gripper's command ramp (robosuite's ``current_action``,
           its second number: -1 open ... +1 closed). robosuite moves it by 0.2 a step toward
           the sign of the gripper action and holds it at an action of 0, so the fingers'
           next motion depends on it and the observation does not hold it: without it the
           state would not be Markov.
last 3     the goal (see each spec's ``goal_rule``), constant in an episode
=========  ====================================================================================

What the state leaves out, stated as it is: robosuite's OSC pulls the arm's nullspace toward
the joint start (``initial_joint``, a per-instance constant, about the joint positions of step
0); its observation is sampled at the end of each control step, with site poses from the
kinematics before the last substep (robosuite's own choice, kept bit for bit).

Step budgets (:attr:`RobosuiteSpec.max_steps`) follow the Meta-World rule: the expert's
(:mod:`~aril.tasks.robosuite.experts`) largest step count to success from reset over 200
episodes (``aril.data.expert_check(task, 200, seed=0)``), times 1.25, rounded up to a multiple
of 10 (the numbers are in each spec's comment). After a takeover of the kind a learner's
policy makes, the family's own disturbance (random position and gripper numbers with the
rotation held at zero, or the expert's action plus noise, small on the rotation:
:meth:`~aril.tasks.robosuite.task.RobosuiteTask.random_disturbance`, which
``expert-check --takeover`` uses), all three reach 1.00 at these budgets. Under uniform
random rotations (0.5 rad a step) over all seven numbers the wrist twists toward its joint
limits, where the OSC stalls: Lift 0.775 in its 40 steps (its budget leaves 9 steps over its
longest start from reset), Stack 0.99, Can 0.97.
"""

from __future__ import annotations

from dataclasses import dataclass

ACTION_DIM = 7
"""OSC_POSE delta (x, y, z in the robot base frame, 0.05 m per unit; rotation axis-angle,
0.5 rad per unit) and the gripper (-1 opens, +1 closes), each in [-1, 1]."""
GOAL_DIM = 3

MOVE_SCALE = 0.05
"""Metres the OSC's position target moves per action unit (robosuite's ``output_max``)."""
GRIPPER_OPEN = -1.0
"""The gripper action that opens the Panda's fingers (robosuite's GRIP: -1 open, +1 close)."""

PROPRIO_OBS: tuple[tuple[str, int], ...] = (
    ("joint_pos", 7),
    ("joint_pos_cos", 7),
    ("joint_pos_sin", 7),
    ("joint_vel", 7),
    ("joint_acc", 7),
    ("eef_pos", 3),
    ("eef_quat", 4),
    ("eef_quat_site", 4),
    ("gripper_qpos", 2),
    ("gripper_qvel", 2),
)
"""robosuite's proprioceptive observables, in ``robot0_proprio-state`` order (name without
the ``robot0_`` prefix, size)."""
PROPRIO_DIM = sum(n for _, n in PROPRIO_OBS)
EEF_POS = 35
"""Index of the end-effector position (x) in the flat state."""
EEF_QUAT = 38
"""Index of the hand body quaternion (x y z w) in the flat state."""
GRIPPER_QPOS = 46
"""Index of the two finger joint positions."""
OBJ = PROPRIO_DIM
"""Index where ``object-state`` starts."""


def _names(prefix: str, size: int) -> list[str]:
    if size == 3:
        return [f"{prefix}_{a}" for a in "xyz"]
    if size == 4:
        return [f"{prefix}_{a}" for a in "xyzw"]  # robosuite's quaternions are x y z w
    return [f"{prefix}_{i}" for i in range(size)]


@dataclass(frozen=True)
class RobosuiteSpec:
    """One robosuite task as aril sees it."""

    name: str
    """aril task name (an identifier)."""
    env_name: str
    """robosuite env name, e.g. ``"Lift"``."""
    title: str
    """A human title."""
    max_steps: int
    """Control steps in an episode, and the expert's budget from a takeover."""
    object_obs: tuple[tuple[str, int], ...]
    """robosuite's active ``object`` observables in ``object-state`` order (name, size)."""
    objects: tuple[str, ...]
    """The objects whose free-joint poses an instance's ``start`` records, in order."""
    goal_rule: str
    """What the goal (the state's last 3 numbers) is, in words."""
    success_rule: str
    """robosuite's ``_check_success``, in words."""

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ValueError(f"task name must be an identifier, got {self.name!r}")
        if self.max_steps < 1:
            raise ValueError(f"{self.name}: max_steps must be positive, got {self.max_steps}")

    @property
    def object_dim(self) -> int:
        """Size of robosuite's ``object-state``."""
        return sum(n for _, n in self.object_obs)

    @property
    def ramp_index(self) -> int:
        """Index of ``gripper_ramp`` in the flat state."""
        return PROPRIO_DIM + self.object_dim

    @property
    def state_dim(self) -> int:
        """Size of the flat state."""
        return self.ramp_index + 1 + GOAL_DIM

    @property
    def state_layout(self) -> tuple[str, ...]:
        """One name per flat-state index (module docstring)."""
        names: list[str] = []
        for obs, size in PROPRIO_OBS:
            names += _names(obs, size)
        for obs, size in self.object_obs:
            names += _names(obs, size)
        names.append("gripper_ramp")
        names += ["goal_x", "goal_y", "goal_z"]
        return tuple(names)

    def obs_index(self, observable: str) -> int:
        """Flat-state index where an ``object`` observable starts (e.g. ``"cube_pos"``)."""
        i = OBJ
        for obs, size in self.object_obs:
            if obs == observable:
                return i
            i += size
        raise KeyError(f"{self.name} has no object observable {observable!r}")


TABLE_Z = 0.8
"""Height of the table top (robosuite's ``table_offset[2]``) in Lift and Stack."""
LIFT_MARGIN = 0.04
"""Lift and Stack: a cube counts as lifted with its centre this far above the table top."""

SPECS: dict[str, RobosuiteSpec] = {
    s.name: s
    for s in (
        RobosuiteSpec(
            name="rs_lift",
            env_name="Lift",
            title="robosuite Panda Lift",
            # expert from reset, 200 episodes: max 31 steps (mean 26.2) -> 31 * 1.25 = 38.75 -> 40
            max_steps=40,
            object_obs=(("cube_pos", 3), ("cube_quat", 4), ("gripper_to_cube_pos", 3)),
            objects=("cube",),
            goal_rule=(
                "the point the cube's centre must rise above: the cube's start (x, y) and the "
                "table top + 0.04 m (robosuite's lift margin); Lift states no goal of its own"
            ),
            success_rule="the cube's centre more than 0.04 m above the table top",
        ),
        RobosuiteSpec(
            name="rs_stack",
            env_name="Stack",
            title="robosuite Panda Stack",
            # expert from reset, 200 episodes: max 79 steps (mean 57.7) -> 79 * 1.25 = 98.75 -> 100
            max_steps=100,
            object_obs=(
                ("cubeA_pos", 3),
                ("cubeA_quat", 4),
                ("cubeB_pos", 3),
                ("cubeB_quat", 4),
                ("cubeA_to_cubeB", 3),
                ("gripper_to_cubeA", 3),
                ("gripper_to_cubeB", 3),
            ),
            objects=("cubeA", "cubeB"),
            goal_rule=(
                "where cube A's centre sits stacked on cube B at B's start: B's start position "
                "raised by the two half-sizes (0.025 + 0.02 m)"
            ),
            success_rule=("cube A more than 0.04 m above the table, not grasped, touching cube B"),
        ),
        RobosuiteSpec(
            name="rs_can",
            env_name="PickPlaceCan",
            title="robosuite Panda PickPlaceCan",
            # expert from reset, 200 episodes: max 131 (mean 104.8) -> 131 * 1.25 = 163.75 -> 170
            max_steps=170,
            object_obs=(
                ("Can_to_robot0_eef_pos", 3),
                ("Can_to_robot0_eef_quat", 4),
                ("Can_pos", 3),
                ("Can_quat", 4),
            ),
            objects=("Can",),
            goal_rule=(
                "the centre of the can's quadrant of bin 2 at the bin's floor height "
                "(robosuite's target_bin_placements for the can): the same in every instance"
            ),
            success_rule=(
                "the can inside its quadrant of bin 2 (x 0.1-0.295, y 0.28-0.525, z 0.8-0.9) "
                "and the end effector more than about 4 cm from it"
            ),
        ),
    )
}
"""The three tasks by aril name."""

ENV_NAMES: dict[str, str] = {s.env_name: s.name for s in SPECS.values()}


def get_spec(task: str) -> RobosuiteSpec:
    """The spec of an aril name (``rs_lift``) or a robosuite name (``Lift``)."""
    name = ENV_NAMES.get(task, task)
    try:
        return SPECS[name]
    except KeyError:
        raise ValueError(
            f"unknown robosuite task {task!r}; valid: {', '.join(sorted(SPECS))}"
        ) from None
