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
import os
import sys
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from aril.fetch import ACTION_DIM
from aril.settings import ALSetting, Gate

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


@dataclass(frozen=True)
class Task:
    """Everything aril needs to know about a task.

    aril runs tasks in MuJoCo Fetch scenes (``MujocoFetchEnv`` subclasses): the robot, the
    table and its 4-number action are shared, the cubes, the goal and the rule of success
    are the task's.
    """

    name: str
    """Task name used on the command line and in files."""
    title: str
    """A human title for reports, e.g. ``"Fetch 1-Cube pick and place"``."""
    gym_id: str
    """The gymnasium id of the underlying env."""
    n_cubes: int
    """Number of free cubes in the scene (joints ``object0:joint``, ``object1:joint``, ...)."""
    max_steps: int
    """Control steps in an episode (and an expert's step budget from a takeover)."""
    obs_dim: int
    """Size of the gymnasium ``observation`` vector."""
    state_layout: tuple[str, ...]
    """One name per flat-state index: observation, achieved goal, desired goal."""
    sample_scene: Callable[[np.random.Generator], tuple[np.ndarray, np.ndarray]]
    """Draws an instance's cube starts ``(n_cubes, 2)`` and goal ``(3,)`` from a generator.
    The gripper randomisation is drawn after it from the same generator."""
    success: Callable[[np.ndarray], bool]
    """Whether a flat state solves the task."""
    expert: Callable[[np.ndarray], np.ndarray]
    """The scripted expert: flat state -> action ``(action_dim,)`` in [-1, 1], a function of
    the current state alone, so that it can take over from any state."""
    train_defaults: Mapping[str, Any] = field(default_factory=dict)
    """Changes to the :class:`aril.config.TrainConfig` field defaults for this task."""
    presets: Mapping[str, TaskSizes] = field(default_factory=dict)
    """Sizes per experiment preset (``"paper"``, ``"quick"``, ``"smoke"``)."""
    goal_dim: int = 3
    """Size of the desired goal (the last numbers of the flat state)."""
    action_dim: int = ACTION_DIM
    """Size of an action."""
    gym_entry_point: str | None = None
    """If given, the env is registered with gymnasium under :attr:`gym_id` from this entry
    point (``"module:Class"``) when the task is registered."""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ValueError(f"task name must be an identifier, got {self.name!r}")
        for name in ("n_cubes", "max_steps", "obs_dim", "goal_dim", "action_dim"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"Task.{name} must be a positive integer, got {v!r}")
        object.__setattr__(self, "state_layout", tuple(self.state_layout))
        if len(self.state_layout) != self.state_dim:
            raise ValueError(
                f"task {self.name!r}: state_layout names {len(self.state_layout)} numbers, "
                f"but obs_dim + achieved_dim + goal_dim = {self.state_dim}"
            )
        for name in ("sample_scene", "success", "expert"):
            if not callable(getattr(self, name)):
                raise ValueError(f"Task.{name} must be callable, got {getattr(self, name)!r}")
        object.__setattr__(self, "train_defaults", dict(self.train_defaults))
        object.__setattr__(self, "presets", dict(self.presets))

    @property
    def achieved_dim(self) -> int:
        """Size of ``achieved_goal``: 3 per cube."""
        return 3 * self.n_cubes

    @property
    def state_dim(self) -> int:
        """Size of the flat learner state: observation + achieved goal + desired goal."""
        return self.obs_dim + self.achieved_dim + self.goal_dim

    @property
    def goal_slice(self) -> slice:
        """Where the desired goal sits in the flat state (the last ``goal_dim`` numbers)."""
        return slice(self.state_dim - self.goal_dim, self.state_dim)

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


def register_task(task: Task, *, replace: bool = False) -> Task:
    """Register ``task`` under its name (and its gymnasium env, if it has an entry point).

    Args:
        task: the task.
        replace: allow replacing a registered task of the same name (re-loading a plug-in).

    Raises:
        ValueError: a different task of the same name is registered and ``replace`` is off.
    """
    if not isinstance(task, Task):
        raise ValueError(f"register_task needs an aril.tasks.Task, got {type(task).__name__}")
    old = TASKS.get(task.name)
    if old is not None and old is not task and not replace:
        raise ValueError(f"task {task.name!r} is already registered")
    if task.gym_entry_point is not None and task.gym_id not in gym.registry:
        gym.register(
            id=task.gym_id, entry_point=task.gym_entry_point, max_episode_steps=task.max_steps
        )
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


def get_task(name: str) -> Task:
    """The task called ``name``; raises ``ValueError`` naming the valid tasks."""
    task = TASKS.get(name) if isinstance(name, str) else None
    if task is None:
        _load_env_plugins()
        task = TASKS.get(name) if isinstance(name, str) else None
    if task is None:
        raise ValueError(f"unknown task {name!r}; valid tasks: {', '.join(sorted(TASKS))}")
    return task
