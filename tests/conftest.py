"""Shared test set-up: headless MuJoCo, one thread per test process, and a umask fixture."""

import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.fixture
def umask_022():
    """Run the test under umask 022 (what ``open`` then gives a new file is 0644)."""
    old = os.umask(0o022)
    try:
        yield
    finally:
        os.umask(old)
