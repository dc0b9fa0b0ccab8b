"""The experiments layer: the paper's grids and their job functions, and the statistics.

- :mod:`~aril.experiments.grids`: the experiment grids and their job functions;
- :mod:`~aril.experiments.gates`: the gates experiment;
- :mod:`~aril.experiments.gate_choice`: choosing the default gate;
- :mod:`~aril.experiments.fp_protocol`: the failure-prediction protocol;
- :mod:`~aril.experiments.validation`: the design-choice checks;
- :mod:`~aril.experiments.presets`: the sizes of each preset;
- :mod:`~aril.experiments.metrics`, :mod:`~aril.experiments.paired`: statistics.
"""
