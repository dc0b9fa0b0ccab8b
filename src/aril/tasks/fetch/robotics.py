"""gymnasium-robotics, imported once and quietly, with its envs registered with gymnasium."""

from __future__ import annotations

import contextlib
import io

import gymnasium as gym

with contextlib.redirect_stderr(io.StringIO()):
    # gymnasium-robotics prints a notice at import about Adroit reward versions, which aril
    # never uses; keep it out of every aril command's output.
    import gymnasium_robotics

gym.register_envs(gymnasium_robotics)

__all__ = ["gymnasium_robotics"]
