"""The learning layer: networks, their training, and the bundle that holds them.

- :mod:`~aril.learn.config`: :class:`~aril.learn.config.TrainConfig`;
- :mod:`~aril.learn.nets`: the torch networks;
- :mod:`~aril.learn.train`: training (:func:`~aril.learn.train.fit`, without the gate's
  train-set statistics, which :func:`aril.gate.fitting.fit` adds);
- :mod:`~aril.learn.fast_mlp`, :mod:`~aril.learn.fast_adam`: the training step without
  autograd and the Adam step;
- :mod:`~aril.learn.bundle`: :class:`~aril.learn.bundle.ModelBundle` and its files;
- :mod:`~aril.learn.inference`: the numpy inference path of a bundle;
- :mod:`~aril.learn.warm`: warm starts;
- :mod:`~aril.learn.dynamics_eval`: the dynamics model's multi-step error;
- :mod:`~aril.learn.classify`: the outcome classifiers of :mod:`aril.gate.outcome`.

Nothing here imports the gates, the loops or anything above them.
"""
