"""aril's version: the installed distribution's, or ``0.0.0+unknown`` in a source tree without
an install. A bottom-layer module, so that the files and records that carry the version
need not import the package's root."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("aril")
except PackageNotFoundError:  # running from a source tree without an install
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
