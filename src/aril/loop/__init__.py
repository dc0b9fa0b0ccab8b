"""The loop layer: the learning loops and the evaluation of a policy.

- :mod:`~aril.loop.algorithms`: passive learning, active learning (Algorithm 1) and manual
  active learning;
- :mod:`~aril.loop.evaluate`: :func:`~aril.loop.evaluate.evaluate_policy` on the fixed test
  set or the validation stream.
"""
