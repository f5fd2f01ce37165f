"""Headless rendering for every test: MuJoCo picks its GL backend when it is first imported."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
