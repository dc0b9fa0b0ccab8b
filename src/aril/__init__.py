"""aril: Active Robot Imitation Learning with denoising autoencoders and imagined rollouts.

Importing the package registers the built-in tasks (:mod:`aril.tasks`) and the
``aril/FetchStack2-v0`` gymnasium environment. With ``ARIL_DETERMINISTIC=1`` in the
environment it first fixes the numeric kernels (:mod:`aril.kernels`), so it must then be
imported before numpy and torch.
"""

# First of all, before anything imports numpy or torch: their kernels are chosen at load.
from aril import kernels as kernels

if kernels.running_the_cli():
    kernels.default_gl()
try:
    if kernels.requested():
        kernels.apply()
except ValueError as _e:
    if not kernels.running_the_cli():
        raise
    kernels.startup_error = str(_e)  # the CLI reports it in one line, exit status 2

from aril import envs as envs
from aril import tasks as tasks
from aril.version import __version__

__all__ = ["__version__", "envs", "kernels", "tasks"]
