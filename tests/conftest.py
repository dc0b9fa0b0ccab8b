"""Shared test set-up: headless MuJoCo and one thread per test process."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")
