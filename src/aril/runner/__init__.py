"""The runner layer: grids of jobs, run locally or on Ray, with one JSON record per job.

- :mod:`~aril.runner.job`: :class:`~aril.runner.job.Job`, its id and params hash;
- :mod:`~aril.runner.run`: :func:`~aril.runner.run.run_jobs` and its backends;
- :mod:`~aril.runner.needs`: job dependencies;
- :mod:`~aril.runner.records`: the record files;
- :mod:`~aril.runner.plan`: what a grid would run;
- :mod:`~aril.runner.twins`: jobs that give the same result;
- :mod:`~aril.runner.results`: the metrics a learning job's record holds.
"""
