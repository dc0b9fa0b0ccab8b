"""The data layer: demonstrations and their files, above the tasks and envs.

- :mod:`~aril.data.demos`: :class:`~aril.data.demos.DemoDataset`, expert collection, the
  ``.npz`` format, instance seeds and streams;
- :mod:`~aril.data.minari`: Minari export and import;
- :mod:`~aril.data.holdout`: which training rows a baseline or a gate holds out.
"""
