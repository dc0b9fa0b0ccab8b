"""The task registry: :class:`Task`, :class:`TaskSizes`, :func:`register_task`,
:func:`get_task` and plug-in loading.

A task is one value: what the learner's state looks like, how an instance is drawn, when
the task is solved, the scripted expert that can take over from any state, its training
defaults and its sizes in each experiment preset. aril's own tasks are modules of this
package; a user's task is one file anywhere, loaded with ``aril --plugin FILE`` or the
``ARIL_PLUGINS`` environment variable (see ``examples/push_task.py``).
"""

from __future__ import annotations

import contextlib
import importlib.util
import math
import os
import sys
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from aril.settings import ALSetting, Gate
from aril.tasks.protocol import missing_members

PLUGINS_ENV = "ARIL_PLUGINS"
"""Environment variable: a path list (``os.pathsep``-separated) of plug-in task files. Worker
processes inherit it, so a plug-in task is known wherever a job runs."""


@dataclass(frozen=True)
class TaskSizes:
    """A task's sizes in one experiment preset."""

    test_instances: int
    """M, held-out test instances."""
    table1_seeds: int
    """Seeds of Table 1 (AL against PL)."""
    table1: Mapping[str, ALSetting]
    """The AL settings of Table 1's methods (``al_dae``, ``al_rollout5``); PL uses the
    same N."""
    fp_seeds: int
    """Seeds of the failure-prediction experiment."""
    fp_demos: int
    """Demonstrations the failure-prediction networks are trained on."""
    fp_multiple: float
    """Failure-prediction threshold multiple of the train-set mean."""
    gamma_seeds: int | None = None
    """Seeds of the gamma sweep (default: ``table1_seeds``)."""
    gamma_settings: tuple[ALSetting, ...] | None = None
    """One sweep per setting, gamma replaced by each swept value (default: Table 1's)."""
    manual_seeds: int | None = None
    """Seeds of manual AL against PL (default: ``table1_seeds``)."""
    manual_setting: ALSetting | None = None
    """Manual AL scoring a proposal's initial state (default: Table 1's ``al_dae``)."""
    manual_rollout_setting: ALSetting | None = None
    """Manual AL scoring a proposal's imagined rollout (default: Table 1's
    ``al_rollout5``)."""

    def __post_init__(self) -> None:
        for name in ("test_instances", "table1_seeds", "fp_seeds", "fp_demos"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"TaskSizes.{name} must be an integer >= 0, got {v!r}")
        for name, s in self.table1.items():
            if not isinstance(s, ALSetting):
                raise ValueError(f"TaskSizes.table1[{name!r}] must be an ALSetting, got {s!r}")
        object.__setattr__(self, "table1", dict(self.table1))

    @property
    def gamma(self) -> tuple[int, tuple[ALSetting, ...]]:
        """Seeds and settings of the gamma sweep, defaults filled in."""
        settings = self.gamma_settings
        if settings is None:
            settings = tuple(self.table1.values())
        seeds = self.table1_seeds if self.gamma_seeds is None else self.gamma_seeds
        return seeds, tuple(settings)

    @property
    def manual(self) -> tuple[int, tuple[ALSetting, ...]]:
        """Seeds and settings (initial state, then rollout) of manual AL, defaults filled in."""
        first = self.manual_setting or self.table1.get("al_dae")
        second = self.manual_rollout_setting or self.table1.get("al_rollout5")
        seeds = self.table1_seeds if self.manual_seeds is None else self.manual_seeds
        return seeds, tuple(s for s in (first, second) if s is not None)


@dataclass(frozen=True, kw_only=True)
class Task:
    """Everything aril needs to know about a task, whatever its robot.

    A task is any gymnasium MuJoCo env with a state-feedback expert. This class holds what
    every task states; a *task family* (:mod:`aril.tasks.fetch`, :mod:`aril.tasks.metaworld`,
    or a user's own) subclasses it and implements the four methods that know the simulator:
    :meth:`make_env`, :meth:`sample_instance`, :meth:`instance_from_dict` and, if its
    gymnasium observation is a Dict, :meth:`observation_parts`. Nothing outside a family
    looks inside its envs or instances.

    The env a family builds gives the learner's flat state and takes clipped actions:
    ``reset``, the lean step ``advance``, ``step``, ``flat_state``, ``is_success``, exact
    ``snapshot`` / ``restore``, ``render``, ``configure_camera``, ``close``, ``model``,
    ``data``, ``prepare_render`` and the attributes ``task``, ``max_steps``, ``steps``,
    ``physics_steps`` and ``instance``. The whole interface, a docstring per member, is
    :class:`aril.tasks.protocol.TaskEnv`; :func:`register_task` checks a new family's env
    against it. The generic family :mod:`aril.tasks.gym` gives all of it for any gymnasium
    MuJoCo env.
    """

    family: ClassVar[str] = ""
    """The family's name (``"fetch"``, ``"metaworld"``), stored in datasets and bundles."""

    name: str
    """Task name used on the command line and in files."""
    title: str
    """A human title for reports, e.g. ``"Fetch 1-Cube pick and place"``."""
    max_steps: int
    """Control steps in an episode (and an expert's step budget from a takeover)."""
    state_layout: tuple[str, ...]
    """One name per flat-state index; the desired goal is the last :attr:`goal_dim`."""
    expert: Callable[[np.ndarray], np.ndarray]
    """The scripted expert: flat state -> action ``(action_dim,)``, a function of the current
    state alone, so that it can take over from any state. aril clips its actions to
    [:attr:`action_low`, :attr:`action_high`] before they are labelled or stepped."""
    train_defaults: Mapping[str, Any] = field(default_factory=dict)
    """Changes to the :class:`aril.learn.config.TrainConfig` field defaults for this task."""
    presets: Mapping[str, TaskSizes] = field(default_factory=dict)
    """Sizes per experiment preset (``"paper"``, ``"quick"``, ``"smoke"``)."""
    goal_dim: int = 3
    """Size of the desired goal (the last numbers of the flat state), which the dynamics
    model carries over instead of predicting."""
    action_dim: int = 4
    """Size of an action."""
    action_low: float = -1.0
    """Lower bound of every action component."""
    action_high: float = 1.0
    """Upper bound of every action component."""
    gym_id: str | None = None
    """The gymnasium id of the underlying env, if it has one (Minari datasets name it)."""
    gripper_xyz: tuple[int, int, int] | None = (0, 1, 2)
    """Flat-state indices of the gripper (end effector) position, for pictures; ``None`` for
    a robot whose state holds none."""
    camera: Mapping[str, Any] | None = None
    """The task's free camera (``distance``, ``azimuth``, ``elevation``, ``lookat``): what
    ``aril serve`` shows and its keys follow, and what ``aril render`` films where the env
    takes a free camera (Fetch; Meta-World's videos keep its own ``corner`` camera);
    ``None``: aril's Fetch camera (:data:`aril.render.rollouts.CAMERA`)."""
    gripper_open: float = 1.0
    """The gripper command (the action's last number) that opens the gripper; its negative
    closes it. Fetch: +1 (finger position targets); Meta-World: -1 (its last number is the
    grab effort, +1 closing). ``aril serve``'s Space and G keys send these."""
    move_scale: float = 0.05
    """Metres the gripper's target moves per unit of the action's first three numbers (a
    displacement in world x, y, z). Fetch: 0.05; Meta-World: 0.01 (its ``action_scale``).
    ``aril serve``'s movement keys step the same distance on every robot with it."""
    teleop: str | None = "cartesian"
    """How ``aril serve``'s keys drive the robot: ``"cartesian"`` (the action's first three
    numbers move the gripper in world x, y, z, the last opens or closes it, and any between,
    a wrist rotation, are held at zero: Fetch, Meta-World) or ``None``, a robot the page
    cannot teleoperate (``aril serve`` refuses it in one line that says why)."""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ValueError(f"task name must be an identifier, got {self.name!r}")
        for name in ("max_steps", "goal_dim", "action_dim"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"Task.{name} must be a positive integer, got {v!r}")
        object.__setattr__(self, "state_layout", tuple(self.state_layout))
        if not self.state_layout or not all(isinstance(n, str) for n in self.state_layout):
            raise ValueError(f"task {self.name!r}: state_layout must name every state number")
        if self.goal_dim >= self.state_dim:
            raise ValueError(
                f"task {self.name!r}: goal_dim {self.goal_dim} leaves no state before the goal"
            )
        lo, hi = float(self.action_low), float(self.action_high)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"task {self.name!r}: action bounds must be finite, low < high")
        if not callable(self.expert):
            raise ValueError(f"Task.expert must be callable, got {self.expert!r}")
        if self.gripper_xyz is not None:
            xyz = tuple(self.gripper_xyz)
            if len(xyz) != 3 or any(not 0 <= int(i) < self.state_dim for i in xyz):
                raise ValueError(
                    f"task {self.name!r}: gripper_xyz {self.gripper_xyz} must be 3 state "
                    f"indices in 0..{self.state_dim - 1}, or None"
                )
            object.__setattr__(self, "gripper_xyz", tuple(int(i) for i in xyz))
        if self.teleop not in (None, "cartesian"):
            raise ValueError(f"task {self.name!r}: teleop must be 'cartesian' or None")
        object.__setattr__(self, "train_defaults", dict(self.train_defaults))
        object.__setattr__(self, "presets", dict(self.presets))

    # --- what a family implements ------------------------------------------------------------

    def make_env(self, **kwargs: Any) -> Any:
        """Build this task's env (see the class docstring for what it gives).

        Keyword arguments every family takes: ``randomize_start`` (bool: the instance's
        randomised start, as the family defines it), ``render_mode``, ``width``, ``height``,
        ``max_steps``.
        """
        raise NotImplementedError(f"task family {self.family!r} builds no env")

    def sample_instance(self, seed: int, randomize_start: bool = True) -> Any:
        """The instance drawn reproducibly from ``seed`` (a JSON-ready value with ``task``,
        ``seed`` and ``to_dict()``; ``pre_steps``, the control steps it runs before step 0)."""
        raise NotImplementedError(f"task family {self.family!r} draws no instances")

    def instance_from_dict(self, d: Mapping[str, Any]) -> Any:
        """Rebuild an instance from its ``to_dict()``, exactly."""
        raise NotImplementedError(f"task family {self.family!r} reads no instances")

    def observation_parts(self) -> tuple[tuple[str, int], ...] | None:
        """How the env's own gymnasium observation splits the flat state, if it is a Dict:
        ``(name, size)`` in order (``None``: the observation is the flat state, a Box)."""
        return None

    def on_register(self) -> None:
        """Called by :func:`register_task` (a family may register its gymnasium env here)."""

    def object_xyz(self) -> tuple[tuple[int, int, int], ...]:
        """Flat-state indices of each object's position, for pictures (default: none)."""
        return ()

    def step_timer(self, steps: int, clock: Callable[[], float] = time.perf_counter) -> Any:
        """For ``aril bench``: an object whose ``trial(seed)`` runs one episode of at most
        ``steps`` expert steps and returns microseconds per step of the simulator's own
        ``step()``, of its physics alone and of aril's lean step, on the same states.

        The default, :class:`aril.tasks.step_timer.DefaultStepTimer`, needs only the family
        interface (:class:`aril.tasks.protocol.TaskEnv`); a family overrides it where the
        physics alone is timed another way (Fetch's mocap actuation, Meta-World's)."""
        from aril.tasks.step_timer import DefaultStepTimer  # here: it imports mujoco

        return DefaultStepTimer(self, steps, clock)

    def random_disturbance(self, rng: np.random.Generator) -> np.ndarray:
        """``expert-check --takeover``'s random disturbed action: uniform over every number
        of the action box. A family whose learners never act so (robosuite's Panda: no
        policy of its experts turns the wrist at random) draws the same numbers and keeps
        the kind a learner's policy makes."""
        return rng.uniform(self.action_low, self.action_high, size=self.action_dim)

    def disturbance_noise(self, rng: np.random.Generator) -> np.ndarray:
        """``expert-check --takeover``'s noise on the expert's action: N(0, 0.5) on every
        number."""
        return rng.normal(0, 0.5, self.action_dim)

    def env_observation(self, states: np.ndarray) -> np.ndarray:
        """Flat state(s) ``(..., state_dim)`` in the env's own observation order (a Box
        observation): what a Minari export stores. Default: the flat state is that order."""
        return np.asarray(states)

    def flat_from_observation(self, observations: np.ndarray) -> np.ndarray:
        """The inverse of :meth:`env_observation`."""
        return np.asarray(observations)

    # --- derived -----------------------------------------------------------------------------

    @property
    def state_dim(self) -> int:
        """Size of the flat learner state."""
        return len(self.state_layout)

    @property
    def goal_slice(self) -> slice:
        """Where the desired goal sits in the flat state (the last ``goal_dim`` numbers)."""
        return slice(self.state_dim - self.goal_dim, self.state_dim)

    def clip_action(self, action: np.ndarray) -> np.ndarray:
        """``action`` as float64, clipped to the task's bounds.

        Raises:
            ValueError: its shape is not ``(action_dim,)`` or it has non-finite values.
        """
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.action_dim,):
            raise ValueError(
                f"task {self.name!r}: action must have shape ({self.action_dim},), got {a.shape}"
            )
        if not np.all(np.isfinite(a)):
            raise ValueError(f"task {self.name!r}: action has non-finite values: {a.tolist()}")
        return np.clip(a, self.action_low, self.action_high)

    def default_gate(self) -> Gate:
        """The gate a monitor uses unless told otherwise (``aril render``, ``aril serve``):
        Table 1's 5-step gate (``al_rollout5``) of the task's ``paper`` sizes, else of its
        first preset's."""
        for sizes in (self.presets.get("paper"), *self.presets.values()):
            if sizes is not None and "al_rollout5" in sizes.table1:
                return sizes.table1["al_rollout5"].gate
        raise ValueError(f"task {self.name!r} states no al_rollout5 setting to take a gate from")

    def sizes(self, preset: str) -> TaskSizes:
        """The task's sizes in ``preset``; raises ``ValueError`` naming the presets it has."""
        try:
            return self.presets[preset]
        except KeyError:
            raise ValueError(
                f"task {self.name!r} has no sizes for preset {preset!r}; it has "
                f"{', '.join(sorted(self.presets)) or 'none'}"
            ) from None


TASKS: dict[str, Task] = {}
"""Registered tasks by name."""

_loaded_plugins: set[str] = set()


_CHECKED = frozenset({"fetch", "metaworld", "gym", "robosuite"})
"""aril's own families, whose envs ``tests/test_tasks.py`` checks against the family
interface; a task of any other family is checked when it is registered."""


def check_family_env(task: Task) -> None:
    """Build one env of ``task`` and check it against the family interface
    (:class:`aril.tasks.protocol.TaskEnv`).

    Raises:
        ValueError: one line naming the task, its family and every missing member.
    """
    env = task.make_env()
    try:
        missing = missing_members(env)
    finally:
        close = getattr(env, "close", None)
        if callable(close):
            close()
    if missing:
        raise ValueError(
            f"task {task.name!r} (family {task.family or type(task).__name__!r}): its env "
            f"{type(env).__name__} lacks {', '.join(missing)} (aril.tasks.protocol.TaskEnv)"
        )


def register_task(task: Task, *, replace: bool = False, check_env: bool | None = None) -> Task:
    """Register ``task`` under its name (and its gymnasium env, if it has an entry point).

    Args:
        task: the task.
        replace: allow replacing a registered task of the same name (re-loading a plug-in).
        check_env: build one env and check it against the family interface
            (:func:`check_family_env`); default: for a task of a family other than aril's
            own (whose envs the test suite checks), which builds envs.

    Raises:
        ValueError: a different task of the same name is registered and ``replace`` is off,
            or the family's env lacks a member of the interface (one line naming them).
    """
    if not isinstance(task, Task):
        raise ValueError(f"register_task needs an aril.tasks.Task, got {type(task).__name__}")
    old = TASKS.get(task.name)
    if old is not None and old is not task and not replace:
        raise ValueError(f"task {task.name!r} is already registered")
    task.on_register()
    if check_env is None:
        check_env = type(task).make_env is not Task.make_env and task.family not in _CHECKED
    if check_env:
        check_family_env(task)
    TASKS[task.name] = task
    return task


def load_plugin(path: str | os.PathLike) -> None:
    """Run a plug-in task file (it calls :func:`register_task`); each file runs once.

    Raises:
        ValueError: the file does not exist, or running it raised (the message names it).
    """
    p = Path(path).expanduser().resolve()
    key = str(p)
    if key in _loaded_plugins:
        return
    if not p.is_file():
        raise ValueError(f"plugin file not found: {path}")
    name = f"aril_plugin_{len(_loaded_plugins)}_{p.stem}"
    spec = importlib.util.spec_from_file_location(name, p)
    if spec is None or spec.loader is None:
        raise ValueError(f"plugin {path} is not a Python file")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    _loaded_plugins.add(key)
    try:
        spec.loader.exec_module(module)
    except Exception as e:
        _loaded_plugins.discard(key)
        sys.modules.pop(name, None)
        raise ValueError(f"plugin {path} failed: {type(e).__name__}: {e}") from None


def add_plugin(path: str | os.PathLike) -> None:
    """Load a plug-in now and add it to ``ARIL_PLUGINS``, so that worker processes started
    afterwards load it too."""
    load_plugin(path)
    resolved = str(Path(path).expanduser().resolve())
    paths = [q for q in os.environ.get(PLUGINS_ENV, "").split(os.pathsep) if q]
    if resolved not in paths:
        os.environ[PLUGINS_ENV] = os.pathsep.join([*paths, resolved])


def _load_env_plugins() -> None:
    for q in os.environ.get(PLUGINS_ENV, "").split(os.pathsep):
        if q:
            load_plugin(q)


@contextlib.contextmanager
def registry_scope() -> Iterator[None]:
    """Undo, on exit, every task registration and plug-in load made inside the block.

    The registry, the set of plug-in files already run and ``ARIL_PLUGINS`` are restored
    together: restoring the tasks alone would leave a plug-in counted as loaded, so that a
    later :func:`add_plugin` of the same file would return early and its task stay unknown.
    Tests use it to register a task for one module only, in any order.
    """
    tasks, loaded, env = dict(TASKS), set(_loaded_plugins), os.environ.get(PLUGINS_ENV)
    try:
        yield
    finally:
        TASKS.clear()
        TASKS.update(tasks)
        _loaded_plugins.clear()
        _loaded_plugins.update(loaded)
        if env is None:
            os.environ.pop(PLUGINS_ENV, None)
        else:
            os.environ[PLUGINS_ENV] = env


def make_expert(task: str) -> Callable[[np.ndarray], np.ndarray]:
    """The scripted expert of ``task`` (:attr:`Task.expert`); raises ``ValueError``
    naming the valid tasks."""
    return get_task(task).expert


def get_task(name: str | Task) -> Task:
    """The task called ``name``; raises ``ValueError`` naming the valid tasks.

    A registered :class:`Task` itself is accepted too (``make_env(get_task("push"))``);
    one that is not registered, or another registered under its name, is refused in one
    line that names it rather than printing the whole task."""
    if isinstance(name, Task):
        if TASKS.get(name.name) is not name:
            raise ValueError(
                f"task {name.name!r} is not the registered task of that name: "
                "register it with register_task, or pass its name"
            )
        return name
    if not isinstance(name, str):
        raise ValueError(f"a task is named by a string, got a {type(name).__name__}")
    task = TASKS.get(name)
    if task is None:
        _load_env_plugins()
        task = TASKS.get(name)
    if task is None:
        raise ValueError(f"unknown task {name!r}; valid tasks: {', '.join(sorted(TASKS))}")
    return task
