"""Probe every step of a few failed 2-cube test episodes: can the expert still finish?

Trains the quick preset's 2-cube failure-prediction policy of seed 0 (60 demonstrations;
its weights do not depend on the baselines or the dynamics model, which each draw from
their own seed stream), runs it on the 20 quick test instances, and for the first 4 failed
episodes prints the bisection's point of no return, the last step from which the expert
(with the steps the episode has left) still solves the task, and the whole pattern (1:
solvable). It checks the monotone assumption of
:func:`aril.experiments.fp_protocol.bisect_no_return`.

    PYTHONPATH=src MUJOCO_GL=egl python scripts/no_return_check.py
"""

from __future__ import annotations

from aril.experiments.fp_protocol import Takeover, bisect_no_return
from aril.learn.config import TrainConfig
from aril.loop.algorithms import passive_learning
from aril.loop.evaluate import evaluate_policy


def main(task: str = "stack2", episodes: int = 4) -> None:
    """Print one line per failed episode."""
    bundle = passive_learning(
        task, 60, 0, TrainConfig.for_task(task, seed=0), with_dynamics=False
    ).bundle
    ev = evaluate_policy(bundle, task, 20, keep_states=True, keep_actions=True)
    print(f"test success {ev.success_rate:.2f}")
    to = Takeover(task)
    try:
        failed = [i for i in range(ev.episodes) if not ev.success[i]][:episodes]
        for i in failed:
            n = to.load(ev.instance_seeds[i], ev.actions[i], ev.states[i])  # type: ignore[index]
            p, _ = bisect_no_return(to.solvable, n)
            pattern = "".join("1" if to.solvable(t) else "0" for t in range(n))
            print(f"episode {i}: bisection {p}, last solvable {pattern.rfind('1')}, {pattern}")
    finally:
        to.close()


if __name__ == "__main__":
    main()
