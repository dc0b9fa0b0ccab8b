""":class:`GymTask` and :func:`gym_task`: any gymnasium MuJoCo env as an aril task.

A user states what only they know (the gymnasium id, the expert, the success test, which
observation entries are the goal, any Python-side state a snapshot must keep); aril supplies
the env wrapper (:class:`~aril.tasks.gym.env.GymEnv`), instances drawn through the env's own
``reset(seed=...)``, exact snapshots, the default step timer of ``aril bench`` and a camera.
``examples/reacher_task.py`` and ``examples/pusher_task.py`` are whole tasks in one file.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from aril.tasks.gym.instances import GymInstance
from aril.tasks.registry import Task, TaskSizes
from aril.tasks.snapshot import check_attributes

Success = Callable[[np.ndarray], bool]
"""A success test on the flat state."""


@dataclass(frozen=True, kw_only=True)
class GymTask(Task):
    """A task on a gymnasium MuJoCo env (family ``"gym"``); build one with :func:`gym_task`.

    The flat state is the env's own observation with the goal entries moved last, in the
    order :attr:`observation_order` gives; :meth:`env_observation` puts a flat state back in
    the env's order (what a Minari export stores).
    """

    family: ClassVar[str] = "gym"

    gym_kwargs: Mapping[str, Any] = field(default_factory=dict)
    """Keyword arguments of ``gymnasium.make`` (besides the render options)."""
    observation_order: tuple[int, ...]
    """For each flat-state index, the observation index it holds: the non-goal entries in
    their order, then the goal entries in the order stated."""
    success: Success | None = None
    """The success test on the flat state (or ``None`` when :attr:`success_info` is given)."""
    success_info: Callable[[Mapping[str, Any]], bool] | None = None
    """The success test on the env's ``info`` dict, instead: every step then runs the env's
    own ``step`` (the lean step has no ``info``)."""
    snapshot_attributes: tuple[str, ...] = ()
    """Attributes of the unwrapped env that hold episode state on the Python side; a
    snapshot deep-copies them."""
    lean_step: bool = True
    """Whether the env's ``step`` is ``do_simulation`` + ``_get_obs`` + a reward (true of
    Gymnasium's own MuJoCo envs), so that :meth:`GymEnv.advance` may skip the reward."""
    objects: tuple[tuple[int, int, int], ...] = ()
    """Flat-state indices of each object's position, for pictures."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if (self.success is None) == (self.success_info is None):
            raise ValueError(f"task {self.name!r}: give exactly one of success, success_info")
        order = tuple(int(i) for i in self.observation_order)
        if sorted(order) != list(range(self.state_dim)):
            raise ValueError(
                f"task {self.name!r}: observation_order must be a permutation of "
                f"0..{self.state_dim - 1}"
            )
        object.__setattr__(self, "observation_order", order)
        object.__setattr__(self, "gym_kwargs", dict(self.gym_kwargs))
        object.__setattr__(self, "snapshot_attributes", tuple(self.snapshot_attributes))
        if self.gym_id is None:
            raise ValueError(f"task {self.name!r}: a gym task needs its gym_id")

    def make_env(
        self,
        randomize_start: bool = True,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
        max_steps: int | None = None,
    ) -> Any:
        """A :class:`~aril.tasks.gym.env.GymEnv`. ``randomize_start`` is accepted for the
        interface: the env's own reset randomises the start."""
        from aril.tasks.gym.env import GymEnv  # here: it imports gymnasium's MuJoCo envs

        return GymEnv(
            self, max_steps=max_steps, render_mode=render_mode, width=width, height=height
        )

    def sample_instance(self, seed: int, randomize_start: bool = True) -> GymInstance:
        """The start the env's own ``reset(seed=seed)`` gives (drawn in a private env)."""
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"instance seed must be a non-negative integer, got {seed!r}")
        env = _draw_env(self)
        _, info = env.reset(seed=int(seed))
        return info["instance"]

    def instance_from_dict(self, d: Mapping[str, Any]) -> GymInstance:
        """See :meth:`GymInstance.from_dict`."""
        inst = GymInstance.from_dict(dict(d))
        if inst.task != self.name:
            raise ValueError(f"instance is for task {inst.task!r}, not {self.name!r}")
        return inst

    def object_xyz(self) -> tuple[tuple[int, int, int], ...]:
        """The stated objects' positions (:attr:`objects`)."""
        return self.objects

    def env_observation(self, states: np.ndarray) -> np.ndarray:
        """Flat state(s) ``(..., state_dim)`` put back in the env's own observation order."""
        inverse = np.argsort(np.asarray(self.observation_order))
        return np.asarray(states)[..., inverse]

    def flat_from_observation(self, observations: np.ndarray) -> np.ndarray:
        """The inverse of :meth:`env_observation`.

        Raises:
            ValueError: the observations are not ``(..., state_dim)``.
        """
        obs = np.asarray(observations)
        if obs.ndim < 1 or obs.shape[-1] != self.state_dim:
            raise ValueError(
                f"task {self.name!r}: observations of shape {obs.shape} are not "
                f"(..., {self.state_dim})"
            )
        return obs[..., list(self.observation_order)]


_DRAW_ENVS: dict[int, tuple[GymTask, Any]] = {}


def _draw_env(task: GymTask) -> Any:
    """The process's env for drawing ``task``'s instances (built once)."""
    entry = _DRAW_ENVS.get(id(task))
    if entry is None or entry[0] is not task:
        entry = (task, task.make_env())
        _DRAW_ENVS[id(task)] = entry
    return entry[1]


def _camera(model: Any) -> dict[str, Any]:
    """A free camera that frames the whole scene (MuJoCo's own statistics of it)."""
    return {
        "distance": float(2.0 * model.stat.extent),
        "azimuth": 90.0,
        "elevation": -50.0,
        "lookat": tuple(float(v) for v in model.stat.center),
    }


def gym_task(
    *,
    name: str,
    gym_id: str,
    expert: Callable[[np.ndarray], np.ndarray],
    goal: Sequence[int],
    max_steps: int,
    presets: Mapping[str, TaskSizes],
    success: Success | None = None,
    success_info: Callable[[Mapping[str, Any]], bool] | None = None,
    gym_kwargs: Mapping[str, Any] | None = None,
    snapshot_attributes: Sequence[str] = (),
    title: str | None = None,
    state_names: Sequence[str] | None = None,
    gripper_xyz: tuple[int, int, int] | None = None,
    objects: Sequence[tuple[int, int, int]] = (),
    train_defaults: Mapping[str, Any] | None = None,
    camera: Mapping[str, Any] | None = None,
    lean_step: bool = True,
) -> GymTask:
    """A :class:`GymTask` for ``gym_id``, checked on one real env; pass it to
    :func:`aril.tasks.register_task`.

    The env is made once here: its observation and action spaces give the state and action
    sizes and bounds, the declared snapshot attributes must exist on it, and the expert is
    called on one reset state and must return ``(action_dim,)`` finite numbers.

    Args:
        name: aril task name (an identifier).
        gym_id: the gymnasium id (its unwrapped env must be a MuJoCo env).
        expert: flat state -> action, a function of the current state alone.
        goal: the observation indices that are the desired goal (moved last in the flat
            state, in this order).
        max_steps: control steps in an episode, and the expert's budget from a takeover.
        presets: sizes per experiment preset (``paper``, ``quick``, ``smoke``).
        success: the success test on the flat state; or
        success_info: the success test on the env's ``info`` dict.
        gym_kwargs: keyword arguments of ``gymnasium.make``.
        snapshot_attributes: Python-side episode state of the unwrapped env to snapshot.
        title: a human title (default the gymnasium id).
        state_names: a name per *observation* index (default ``obs0``, ``obs1``, ...).
        gripper_xyz: flat-state indices of the end effector's position, if it has one.
        objects: flat-state indices of each object's position.
        train_defaults: changes to :class:`aril.learn.config.TrainConfig`'s defaults.
        camera: the free camera (default: one framing the whole scene).
        lean_step: see :attr:`GymTask.lean_step`.

    Raises:
        ValueError: one line naming the bad value (an unknown or non-MuJoCo id, a goal index
            out of range, a missing snapshot attribute, an expert of the wrong width, ...).
    """
    from aril.tasks.gym.env import make_unwrapped  # here: it imports gymnasium

    u = make_unwrapped(gym_id, dict(gym_kwargs or {}))
    try:
        obs_space, act_space = u.observation_space, u.action_space
        if len(getattr(obs_space, "shape", None) or ()) != 1:
            raise ValueError(
                f"task {name!r}: {gym_id}'s observation space {obs_space} is not a flat Box"
            )
        if len(getattr(act_space, "shape", None) or ()) != 1:
            raise ValueError(f"task {name!r}: {gym_id}'s action space {act_space} is not a Box")
        n_obs, n_act = int(obs_space.shape[0]), int(act_space.shape[0])
        lo, hi = np.asarray(act_space.low, np.float64), np.asarray(act_space.high, np.float64)
        if np.ptp(lo) != 0 or np.ptp(hi) != 0:
            raise ValueError(
                f"task {name!r}: {gym_id}'s action bounds differ between dimensions "
                f"({lo.tolist()}, {hi.tolist()}); aril tasks have one bound for all"
            )
        goal_idx = [int(i) for i in goal]
        if not goal_idx:
            raise ValueError(f"task {name!r}: goal names no observation index")
        for i in goal_idx:
            if not 0 <= i < n_obs:
                raise ValueError(
                    f"task {name!r}: goal index {i} is out of range for {gym_id}'s "
                    f"{n_obs}-number observation"
                )
        if len(set(goal_idx)) != len(goal_idx):
            raise ValueError(f"task {name!r}: goal indices {goal_idx} repeat")
        order = tuple(i for i in range(n_obs) if i not in goal_idx) + tuple(goal_idx)
        if state_names is None:
            names = [f"obs{i}" for i in range(n_obs)]
        else:
            names = [str(s) for s in state_names]
            if len(names) != n_obs:
                raise ValueError(
                    f"task {name!r}: state_names has {len(names)} names for {n_obs} numbers"
                )
        what = f"task {name!r}: {gym_id}'s env {type(u).__name__}"
        obs, _ = u.reset(seed=0)
        check_attributes(u, list(snapshot_attributes), what)
        flat = np.asarray(obs, dtype=np.float64)[list(order)]
        cam = dict(camera) if camera is not None else _camera(u.model)
    finally:
        u.close()
    task = GymTask(
        name=name,
        title=title or gym_id,
        max_steps=max_steps,
        state_layout=tuple(names[i] for i in order),
        expert=expert,
        goal_dim=len(goal_idx),
        action_dim=n_act,
        action_low=float(lo[0]),
        action_high=float(hi[0]),
        gym_id=gym_id,
        gym_kwargs=dict(gym_kwargs or {}),
        observation_order=order,
        success=success,
        success_info=success_info,
        snapshot_attributes=tuple(snapshot_attributes),
        lean_step=lean_step,
        objects=tuple((int(o[0]), int(o[1]), int(o[2])) for o in objects),
        gripper_xyz=gripper_xyz,
        presets=dict(presets),
        train_defaults=dict(train_defaults or {}),
        camera=cam,
        teleop=None,
    )
    try:
        a = np.asarray(expert(flat.copy()), dtype=np.float64)
    except Exception as e:
        raise ValueError(f"task {name!r}: the expert failed on a reset state: {e}") from None
    if a.shape != (n_act,) or not np.all(np.isfinite(a)):
        raise ValueError(
            f"task {name!r}: the expert returned shape {a.shape}"
            + ("" if a.shape != (n_act,) else " with non-finite values")
            + f", expected ({n_act},) finite actions"
        )
    return task


__all__ = ["GymTask", "gym_task"]
