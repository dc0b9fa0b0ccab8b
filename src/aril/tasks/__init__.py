"""Tasks as plug-ins: one module per task, one registry.

``aril.tasks.get_task(name)`` gives a :class:`Task`; ``register_task(task)`` adds one. aril's
own tasks are :mod:`aril.tasks.pick_and_place` and :mod:`aril.tasks.stack2`; a user's task
is a file registered from outside the package (``aril --plugin FILE``, or the
``ARIL_PLUGINS`` path list), as ``examples/push_task.py`` shows.
"""

from __future__ import annotations

# The built-in tasks register themselves here; they import the registry above (and the
# experts and scenes below it), never this package's namespace.
from aril.tasks import pick_and_place as _pick_and_place
from aril.tasks import stack2 as _stack2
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

register_task(_pick_and_place.TASK)
register_task(_stack2.TASK)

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
