"""aril: Active Robot Imitation Learning with denoising autoencoders and imagined rollouts.

Importing the package registers the built-in tasks (:mod:`aril.tasks`) and the
``aril/FetchStack2-v0`` gymnasium environment.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("aril")
except PackageNotFoundError:  # running from a source tree without an install
    __version__ = "0.0.0+unknown"

from aril import envs as envs
from aril import tasks as tasks

__all__ = ["__version__", "envs", "tasks"]
