"""Tasks as plug-ins: task families, one module per task, one registry.

``aril.tasks.get_task(name)`` gives a :class:`Task`; ``register_task(task)`` adds one. A
task family knows one simulator's internals and subclasses :class:`Task`: the Fetch family
(:mod:`aril.tasks.fetch`: ``pick_and_place``, ``stack2``), the Meta-World family
(:mod:`aril.tasks.metaworld`: six Sawyer tasks), the robosuite family
(:mod:`aril.tasks.robosuite`: the Panda's Lift, Stack and PickPlaceCan) and the generic
family for any gymnasium MuJoCo env (:mod:`aril.tasks.gym`). A user's task is a file
registered from outside the package (``aril --plugin FILE``, or the ``ARIL_PLUGINS`` path
list), as ``examples/push_task.py`` (a Fetch scene), ``examples/window_open_task.py`` (a
Meta-World task that aril does not build in) and ``examples/reacher_task.py`` (Gymnasium's
Reacher) show.
"""

from __future__ import annotations

# The built-in tasks are registered here; they import the registry and their family's
# modules, never this package's namespace.
from aril.tasks.fetch import pick_and_place as _pick_and_place
from aril.tasks.fetch import stack2 as _stack2
from aril.tasks.metaworld import tasks as _metaworld
from aril.tasks.registry import (
    PLUGINS_ENV,
    TASKS,
    Task,
    TaskSizes,
    add_plugin,
    get_task,
    load_plugin,
    make_expert,
    register_task,
    registry_scope,
)
from aril.tasks.robosuite import tasks as _robosuite

register_task(_pick_and_place.TASK)
register_task(_stack2.TASK)
for _task in (*_metaworld.TASKS, *_robosuite.TASKS):
    register_task(_task)

__all__ = [
    "PLUGINS_ENV",
    "TASKS",
    "Task",
    "TaskSizes",
    "add_plugin",
    "get_task",
    "load_plugin",
    "make_expert",
    "register_task",
    "registry_scope",
]
