"""``env_step_us`` and ``physics_step_us`` (and aril's lean step): one env step three ways.

Each task family times its own env (:meth:`aril.tasks.Task.step_timer`): the simulator's own
``step()`` (gymnasium-robotics', Meta-World's), its physics alone (``mj_step`` for one
control step, from the same states and actuation), and aril's lean step.
"""

from __future__ import annotations

import time

from aril.bench.timing import summarize
from aril.tasks import get_task


def measure_env(
    task: str, trials: int, steps: int, clock=time.perf_counter
) -> dict[str, dict[str, float]]:
    """Statistics of ``env_step_us``, ``physics_step_us``, ``lean_step_us`` over ``trials``
    episodes (:class:`EnvTimer`), after one warm-up episode.

    ``clock``: wall time by default, as every other bench figure; ``time.thread_time``
    counts only this thread's CPU time, which neighbours on a busy machine do not inflate.
    """
    timer = get_task(task).step_timer(steps, clock)
    runs = [timer.trial(10_000 + k) for k in range(trials + 1)][1:]
    names = ("env_step_us", "physics_step_us", "lean_step_us")
    return {n: summarize([r[i] for r in runs]) for i, n in enumerate(names)}
