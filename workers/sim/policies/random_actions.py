"""Random actions as in the paper: each picker picks a random particle (or box) and places it at
a random point of the action space (DryCloth: of the region around the plank)."""

from __future__ import annotations

import numpy as np

from workers.sim.config import DryClothConfig
from workers.sim.env import PickPlaceEnv


def random_action(env: PickPlaceEnv, rng: np.random.Generator) -> np.ndarray:
    space = env.action_space
    candidates, _ = env.task.grasp_candidates(env.physics)
    k = env.num_pickers
    picks = candidates[rng.integers(0, len(candidates), size=k)]
    cfg = env.task.cfg
    region = cfg.random_place_bounds if isinstance(cfg, DryClothConfig) else cfg.action_bounds
    places = rng.uniform(region.low, region.high, size=(k, 3))
    return space.encode(picks, places)
