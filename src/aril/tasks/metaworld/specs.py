"""The six Meta-World v3 tasks aril runs, as plain data.

Each :class:`MetaWorldSpec` names a Meta-World env, its aril task name, the 39-number flat
state (Meta-World's observation: this frame, the previous frame, the goal), the 4-number
action, the step budget and how an instance is drawn (:attr:`MetaWorldSpec.reset_low`,
:attr:`MetaWorldSpec.reset_high`, :attr:`MetaWorldSpec.min_obj_goal_xy`).

Step budgets (:attr:`MetaWorldSpec.max_steps`) come from ``scripts/metaworld_expert_stats.py``:
the expert's (:func:`~aril.tasks.metaworld.experts.make_expert`, with its takeover
recoveries) largest step count to success from reset over 200 episodes (seeds 0-199), times
1.25, rounded up to a multiple of 10 (the numbers are in each spec's comment). With these
budgets the expert also solves >= 0.9 of the script's takeovers on every task.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

STATE_DIM = 39
"""Meta-World's observation: 18 numbers of this frame, 18 of the previous one, the goal."""
FRAME_DIM = 18
"""One frame: hand position (3), gripper opening (1), object position (3), object
quaternion (4), zero padding (7)."""
ACTION_DIM = 4
"""Hand displacement (x, y, z) and gripper effort, each in [-1, 1]."""
GOAL_DIM = 3

TCP_OFFSET = (-0.0007, 0.0027, -0.0449)
"""Mean offset (m) from the hand body (the state's hand position) to the tool centre point
between the fingertips, from which ``reach-v3`` measures its success, over expert
episodes; the hand tilts as it moves, so the true offset varies by a few mm (y: sd 1.3 mm).
Only the approximate state rule of ``mw_reach`` uses it; the env's success is exact."""


def _frame_names(prefix: str) -> list[str]:
    names = [f"{prefix}hand_{a}" for a in "xyz"] + [f"{prefix}gripper"]
    names += [f"{prefix}obj_{a}" for a in "xyz"] + [f"{prefix}obj_q{i}" for i in range(4)]
    return names + [f"{prefix}pad_{i}" for i in range(7)]


STATE_LAYOUT: tuple[str, ...] = tuple(
    _frame_names("") + _frame_names("prev_") + [f"goal_{a}" for a in "xyz"]
)
"""One name per flat-state index (the same for all six tasks)."""


@dataclass(frozen=True)
class MetaWorldSpec:
    """One Meta-World task as aril sees it."""

    name: str
    """aril task name (an identifier)."""
    env_name: str
    """Meta-World env name, e.g. ``"push-v3"``."""
    title: str
    """A human title."""
    max_steps: int
    """Control steps in an episode, and the expert's budget from a takeover."""
    reset_low: tuple[float, ...]
    """Lower bounds of the instance vector (Meta-World's ``_random_reset_space``)."""
    reset_high: tuple[float, ...]
    """Upper bounds of the instance vector."""
    min_obj_goal_xy: float | None
    """Meta-World redraws an instance whose object start and goal are closer than this in
    (x, y) (``reach``, ``push``, ``pick-place``); ``None``: every draw is kept."""
    success_rule: str
    """Meta-World's success rule, in words."""
    policy: str
    """Name of the scripted policy class in :mod:`metaworld.policies`."""
    moved_body: str | None = None
    """Body whose ``model.body_pos`` a reset sets to the instance vector (drawer, door,
    button box), or ``None``."""
    state_success_exact: bool = True
    """Whether :func:`state_success` equals the env's success on every state it produces
    (``reach``'s rule measures from the fingertips, which the state does not hold)."""
    obj_source: tuple[str, str, tuple[float, float, float] | None] | None = None
    """Where the observation reads the object's position, as Meta-World's
    ``_get_pos_objects`` does: ``("body" | "geom" | "site", name, offset added or None)``;
    ``None``: the built-in table of :mod:`aril.tasks.metaworld.env` (the six tasks)."""
    obj_quat: tuple[str, str] | None = None
    """Where it reads the object's quaternion (``_get_quat_objects``): ``("body", name)``
    (MuJoCo's xquat), ``("geom", name)`` (scipy's quaternion of the geom's frame) or
    ``("zeros", "")`` for a task whose observation holds none; ``None``: the built-in table."""
    success_test: tuple[str, float] | None = None
    """Meta-World's success test in ``evaluate_state``: ``("dist" | "x" | "z" | "tcp",
    radius)`` (object within radius of the target, along one axis, or the fingertip centre);
    ``None``: the built-in table."""
    state_dim: int = STATE_DIM
    action_dim: int = ACTION_DIM
    goal_dim: int = GOAL_DIM
    state_layout: tuple[str, ...] = STATE_LAYOUT

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ValueError(f"task name must be an identifier, got {self.name!r}")
        if len(self.reset_low) != len(self.reset_high):
            raise ValueError(f"{self.name}: reset_low and reset_high differ in length")
        if self.max_steps < 1:
            raise ValueError(f"{self.name}: max_steps must be positive, got {self.max_steps}")

    @property
    def rand_dim(self) -> int:
        """Length of an instance vector."""
        return len(self.reset_low)

    def instance_problem(self, rand_vec: np.ndarray) -> str | None:
        """Why ``rand_vec`` cannot be an instance of this task, or ``None`` if it can.

        Meta-World's reset redraws an invalid vector until it is valid; with task sampling
        off (a given instance), an invalid one would make it loop for ever.
        """
        v = np.asarray(rand_vec, dtype=np.float64)
        if v.shape != (self.rand_dim,):
            return f"rand_vec must have shape ({self.rand_dim},), got {v.shape}"
        if not np.all(np.isfinite(v)):
            return f"rand_vec has non-finite values: {v.tolist()}"
        lo, hi = np.array(self.reset_low), np.array(self.reset_high)
        if np.any(v < lo) or np.any(v > hi):
            return f"rand_vec {v.tolist()} lies outside [{list(lo)}, {list(hi)}]"
        # Meta-World's own test: np.linalg.norm of the (x, y) difference.
        if (
            self.min_obj_goal_xy is not None
            and np.linalg.norm(v[:2] - v[3:5]) < self.min_obj_goal_xy
        ):
            return (
                f"rand_vec {v.tolist()}: object and goal are closer than "
                f"{self.min_obj_goal_xy} m in (x, y)"
            )
        return None


# The reset spaces are Meta-World's `obj_low/obj_high` (+ `goal_low/goal_high`) of each env's
# constructor; tests/test_metaworld_env.py checks them against the envs.
_OBJ_GOAL_LOW = (-0.1, 0.6, 0.02)
_OBJ_GOAL_HIGH = (0.1, 0.7, 0.02)

SPECS: dict[str, MetaWorldSpec] = {
    s.name: s
    for s in (
        MetaWorldSpec(
            name="mw_reach",
            env_name="reach-v3",
            title="Meta-World reach",
            # expert from reset, 200 episodes: max 68 steps (mean 47.9) -> 68 * 1.25 = 85 -> 90
            max_steps=90,
            reset_low=(*_OBJ_GOAL_LOW, -0.1, 0.8, 0.05),
            reset_high=(*_OBJ_GOAL_HIGH, 0.1, 0.9, 0.3),
            min_obj_goal_xy=0.15,
            success_rule="fingertip centre within 5 cm of the goal",
            policy="SawyerReachV3Policy",
            state_success_exact=False,
        ),
        MetaWorldSpec(
            name="mw_push",
            env_name="push-v3",
            title="Meta-World push",
            # expert from reset, 200 episodes: max 77 steps (mean 61.5) -> 77 * 1.25 = 96.25 -> 100
            max_steps=100,
            reset_low=(*_OBJ_GOAL_LOW, -0.1, 0.8, 0.01),
            reset_high=(*_OBJ_GOAL_HIGH, 0.1, 0.9, 0.02),
            min_obj_goal_xy=0.15,
            success_rule="puck within 5 cm of the goal",
            policy="SawyerPushV3Policy",
        ),
        MetaWorldSpec(
            name="mw_pick_place",
            env_name="pick-place-v3",
            title="Meta-World pick and place",
            # expert from reset, 200 episodes: max 64 steps (mean 53.6) -> 64 * 1.25 = 80 -> 80
            max_steps=80,
            reset_low=(*_OBJ_GOAL_LOW, -0.1, 0.8, 0.05),
            reset_high=(*_OBJ_GOAL_HIGH, 0.1, 0.9, 0.3),
            min_obj_goal_xy=0.15,
            success_rule="puck within 7 cm of the goal",
            policy="SawyerPickPlaceV3Policy",
        ),
        MetaWorldSpec(
            name="mw_drawer_open",
            env_name="drawer-open-v3",
            title="Meta-World drawer open",
            # expert from reset, 200 episodes: max 92 steps (mean 88.8) -> 92 * 1.25 = 115 -> 120
            max_steps=120,
            reset_low=(-0.1, 0.9, 0.0),
            reset_high=(0.1, 0.9, 0.0),
            min_obj_goal_xy=None,
            success_rule="drawer handle within 3 cm of the open position",
            policy="SawyerDrawerOpenV3Policy",
            moved_body="drawer",
        ),
        MetaWorldSpec(
            name="mw_door_open",
            env_name="door-open-v3",
            title="Meta-World door open",
            # expert from reset, 200 episodes: max 86 steps (mean 77.8) -> 86 * 1.25 = 107.5 -> 110
            max_steps=110,
            reset_low=(0.0, 0.85, 0.15),
            reset_high=(0.1, 0.95, 0.15),
            min_obj_goal_xy=None,
            success_rule="door handle within 8 cm of the goal in x",
            policy="SawyerDoorOpenV3Policy",
            moved_body="door",
        ),
        MetaWorldSpec(
            name="mw_button_press_topdown",
            env_name="button-press-topdown-v3",
            title="Meta-World button press (top down)",
            # expert from reset, 200 episodes: max 76 steps (mean 66.2) -> 76 * 1.25 = 95 -> 100
            max_steps=100,
            reset_low=(-0.1, 0.8, 0.115),
            reset_high=(0.1, 0.9, 0.115),
            min_obj_goal_xy=None,
            success_rule="button pressed to within 2.4 cm of its bottom (in z)",
            policy="SawyerButtonPressTopdownV3Policy",
            moved_body="box",
        ),
    )
}
"""The six tasks by aril name."""

BY_ENV_NAME: dict[str, MetaWorldSpec] = {s.env_name: s for s in SPECS.values()}
"""The same specs by Meta-World env name."""


def register_spec(spec: MetaWorldSpec) -> MetaWorldSpec:
    """Add a Meta-World task that aril does not build in (a plug-in's), by both names.

    Raises:
        ValueError: another spec of the same aril or Meta-World name is registered.
    """
    for table, key in ((SPECS, spec.name), (BY_ENV_NAME, spec.env_name)):
        old = table.get(key)
        if old is not None and old != spec:
            raise ValueError(f"a different Meta-World spec named {key!r} is registered")
    SPECS[spec.name] = spec
    BY_ENV_NAME[spec.env_name] = spec
    return spec


def get_spec(task: str) -> MetaWorldSpec:
    """The spec of a task given by aril name (``mw_push``) or Meta-World name (``push-v3``)."""
    spec = SPECS.get(task) or BY_ENV_NAME.get(task)
    if spec is None:
        known = sorted(SPECS) + sorted(BY_ENV_NAME)
        raise ValueError(f"unknown Meta-World task {task!r}; known: {', '.join(known)}")
    return spec


def _dist3(s: np.ndarray, i: int, g: int) -> float:
    # np.linalg.norm of a 3-vector difference: numpy sums the squares left to right, so this
    # is the same float (tests/test_metaworld_env.py checks it against the env).
    ax, ay, az = s[i : i + 3].tolist()
    gx, gy, gz = s[g : g + 3].tolist()
    dx, dy, dz = ax - gx, ay - gy, az - gz
    return math.sqrt(dx * dx + dy * dy + dz * dz)


_G = STATE_DIM - GOAL_DIM  # where the goal starts in the flat state


def _reach(s: np.ndarray) -> bool:
    hx, hy, hz = s[0:3].tolist()
    gx, gy, gz = s[_G:].tolist()
    ox, oy, oz = TCP_OFFSET
    dx, dy, dz = hx + ox - gx, hy + oy - gy, hz + oz - gz
    return math.sqrt(dx * dx + dy * dy + dz * dz) <= 0.05


_STATE_RULES: dict[str, Callable[[np.ndarray], bool]] = {
    "mw_reach": _reach,
    "mw_push": lambda s: _dist3(s, 4, _G) <= 0.05,
    "mw_pick_place": lambda s: _dist3(s, 4, _G) <= 0.07,
    "mw_drawer_open": lambda s: _dist3(s, 4, _G) <= 0.03,
    "mw_door_open": lambda s: abs(float(s[4]) - float(s[_G])) <= 0.08,
    "mw_button_press_topdown": lambda s: abs(float(s[_G + 2]) - float(s[6])) <= 0.024,
}


def state_success(task: str) -> Callable[[np.ndarray], bool]:
    """The task's success rule as a function of a flat state alone.

    Meta-World's rule on the state's object position and goal, the same comparisons in the
    same float arithmetic, so for every task but ``mw_reach`` it agrees with
    :meth:`~aril.tasks.metaworld.env.MetaWorldEnv.is_success` on every state the env
    produces. ``mw_reach`` measures from the fingertip centre, which the state does not
    hold; its state rule uses the hand position plus :data:`TCP_OFFSET` (an approximation,
    see :attr:`MetaWorldSpec.state_success_exact`).
    """
    return _STATE_RULES[get_spec(task).name]
