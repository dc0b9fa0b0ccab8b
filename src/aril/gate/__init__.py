"""The gate layer: uncertainty estimators and threshold rules on a trained bundle.

- :mod:`~aril.gate.estimators`: the estimators and their train-set statistics;
- :mod:`~aril.gate.thresholds`: the threshold rules;
- :mod:`~aril.gate.uncertainty`: a gate built from both, and what each one needs trained;
- :mod:`~aril.gate.monitor`: :class:`~aril.gate.monitor.Monitor`, a gate run step by step;
- :mod:`~aril.gate.scalar_dae`: the scalar-DAE ablation;
- :mod:`~aril.gate.outcome`: ThriftyDAgger's risk, the point-of-no-return classifier and
  the novelty-or-signal gate, learnt inside the loop;
- :mod:`~aril.gate.fitting`: :func:`~aril.gate.fitting.fit` and
  :func:`~aril.gate.fitting.train_baselines`, the learning layer's with the standard
  estimators' train-set statistics recorded into the bundle.
"""
