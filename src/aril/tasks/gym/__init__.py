"""The generic family: any gymnasium env whose unwrapped env is a MuJoCo env.

- :mod:`~aril.tasks.gym.task`: :class:`GymTask` and :func:`gym_task`, the few lines a user
  states (the gymnasium id, the expert, the success test, the goal entries, any Python-side
  episode state);
- :mod:`~aril.tasks.gym.env`: :class:`GymEnv`, the wrapper (instances through the env's own
  ``reset(seed=...)``, exact snapshots, the flat state, a lean step);
- :mod:`~aril.tasks.gym.instances`: :class:`GymInstance`, :class:`GymSnapshot`.

``examples/reacher_task.py`` (Gymnasium's ``Reacher-v5``) and ``examples/pusher_task.py``
(``Pusher-v5``) are whole tasks in one file each.
"""

from __future__ import annotations

from aril.tasks.gym.instances import GymInstance, GymSnapshot
from aril.tasks.gym.task import GymTask, gym_task

__all__ = ["GymInstance", "GymSnapshot", "GymTask", "gym_task"]
