"""Meta-World instances and snapshots: what varies between episodes, and an exact state.

Plain data with no simulator in them, so that drawing an instance or reading one from a file
needs no env (nor Meta-World itself).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from aril.tasks.metaworld.specs import get_spec

# --- instances ---------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class MetaWorldInstance:
    """One instance of a Meta-World task: Meta-World's ``rand_vec`` (object start and goal,
    or the drawer, door or button position), what one of MT1's tasks fixes.

    Draw one with :func:`sample_instance` (reproducible from any non-negative integer seed)
    or build one from a vector; apply it with ``env.reset(options={"instance": inst})``.
    Two instances are equal when their task and vector are (the seed is a record only).
    """

    task: str
    """aril task name (``mw_push``); a Meta-World name (``push-v3``) is accepted and stored
    as the aril name."""
    rand_vec: np.ndarray
    """Meta-World's ``_last_rand_vec``, shape ``(spec.rand_dim,)``, float64, read-only."""
    seed: int | None = None
    """The seed it was drawn from, if any (for the record only)."""

    def __post_init__(self) -> None:
        spec = get_spec(self.task)
        object.__setattr__(self, "task", spec.name)
        v = np.array(self.rand_vec, dtype=np.float64)
        problem = spec.instance_problem(v)
        if problem is not None:
            raise ValueError(f"MetaWorldInstance({spec.name}): {problem}")
        v.setflags(write=False)
        object.__setattr__(self, "rand_vec", v)
        if self.seed is not None:
            if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer):
                raise ValueError(f"MetaWorldInstance.seed must be an int or None: {self.seed!r}")
            object.__setattr__(self, "seed", int(self.seed))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MetaWorldInstance):
            return NotImplemented
        return self.task == other.task and np.array_equal(self.rand_vec, other.rand_vec)

    __hash__ = None  # type: ignore[assignment]

    @property
    def pre_steps(self) -> int:
        """Control steps the instance runs before step 0: none (Meta-World's reset settles
        the hand with simulator steps of its own, which aril does not count)."""
        return 0

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict; :meth:`from_dict` inverts it exactly (floats round-trip)."""
        return {"task": self.task, "rand_vec": self.rand_vec.tolist(), "seed": self.seed}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MetaWorldInstance:
        """Rebuild an instance from :meth:`to_dict` output."""
        return cls(task=d["task"], rand_vec=np.asarray(d["rand_vec"]), seed=d.get("seed"))


def sample_instance(task: str, seed: int) -> MetaWorldInstance:
    """Draw an instance of ``task`` reproducibly from ``seed``.

    The distribution is Meta-World's (what MT1 draws its 50 train tasks from): uniform on the
    env's ``_random_reset_space``, redrawn while the task's validity test fails (object start
    and goal closer than 15 cm in (x, y), for reach, push and pick-place). The draws come
    from ``np.random.default_rng(seed)``, so any non-negative integer, however large, gives
    its own reproducible instance, and no env is needed (nor disturbed).

    Args:
        task: aril name (``mw_push``) or Meta-World name (``push-v3``).
        seed: a non-negative integer.
    """
    spec = get_spec(task)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"instance seed must be a non-negative integer, got {seed!r}")
    rng = np.random.default_rng(int(seed))
    lo, hi = np.array(spec.reset_low), np.array(spec.reset_high)
    while True:
        # Meta-World's own draw: Generator.uniform(low, high, size) over the reset space.
        v = rng.uniform(lo, hi, size=lo.size)
        if spec.instance_problem(v) is None:
            return MetaWorldInstance(task=spec.name, rand_vec=v, seed=int(seed))


# --- snapshots ---------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class MetaWorldSnapshot:
    """Everything that fixes a :class:`MetaWorldEnv`'s future, bit for bit.

    ``physics`` is MuJoCo's ``mjSTATE_INTEGRATION`` vector (time, qpos, qvel, act, warm-start
    accelerations, ctrl, applied forces, mocap pose, equality flags): what ``mj_step`` reads.
    The rest is the Python state Meta-World's step reads or returns: the previous frame of
    the observation (frame stacking), the last stable observation, the sim-exception flag
    and its path length. The instance is recorded so that :meth:`MetaWorldEnv.restore` can
    refuse an env holding another (a reset moves the drawer, door or button box in the
    *model*, which no state vector holds).
    """

    task: str
    """aril task name."""
    instance: MetaWorldInstance
    """The instance of the episode."""
    physics: np.ndarray
    """``mj_getState(..., mjSTATE_INTEGRATION)``."""
    step: int
    """aril control steps taken in the episode."""
    path_length: int
    """Meta-World's ``curr_path_length``."""
    prev_obs: np.ndarray
    """Meta-World's ``_prev_obs``: the current frame, unclipped (18 numbers)."""
    last_stable_obs: np.ndarray | None
    """Meta-World's ``_last_stable_obs`` (39 numbers, or ``None`` before a first step)."""
    did_see_sim_exception: bool
    """Meta-World's ``_did_see_sim_exception``."""
    state: np.ndarray
    """The flat state at the snapshot (equal to ``last_stable_obs`` after a step; the
    reset observation, which Meta-World does not clip, at step 0)."""
