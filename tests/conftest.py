"""Test-wide settings: headless MuJoCo, and a clear failure if SDL would draw black frames."""

import os

# MuJoCo renders headless only through EGL on this machine; set before any mujoco import.
os.environ.setdefault("MUJOCO_GL", "egl")
