"""Simulated pick-and-place tasks of MAIL: ClothFold, DryCloth, ThreeBoxes (MuJoCo, dm_env API).

World convention: z is up; the ground is z = 0; metres, kilograms, seconds.

Headless rendering: ``MUJOCO_GL`` defaults to ``egl`` here (set before mujoco is imported; an
explicit environment value wins). See ``workers/sim/README.md`` for the Debian packages.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from workers.sim.config import (  # noqa: E402
    Bounds,
    CameraConfig,
    ClothConfig,
    ClothFoldConfig,
    DryClothConfig,
    PhysicsConfig,
    PickerConfig,
    PlankConfig,
    ThreeBoxesConfig,
    default_task_config,
    parse_task_config,
)
from workers.sim.env import PickPlaceEnv, make_env  # noqa: E402
from workers.sim.variants import TaskVariant, VariantSampler  # noqa: E402

__all__ = [
    "Bounds",
    "CameraConfig",
    "ClothConfig",
    "ClothFoldConfig",
    "DryClothConfig",
    "PhysicsConfig",
    "PickPlaceEnv",
    "PickerConfig",
    "PlankConfig",
    "TaskVariant",
    "ThreeBoxesConfig",
    "VariantSampler",
    "default_task_config",
    "make_env",
    "parse_task_config",
]
