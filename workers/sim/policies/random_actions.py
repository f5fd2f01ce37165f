"""Random actions as in the paper: each picker picks a random particle (or box) and places it at
a random point of the task's ``random_place_bounds`` when it has one (DryCloth: the region around
the plank; ClothFold: the region around the cloth), else of the action space (ThreeBoxes)."""

from __future__ import annotations

import numpy as np

from workers.sim.env import PickPlaceEnv


def random_action(env: PickPlaceEnv, rng: np.random.Generator) -> np.ndarray:
    space = env.action_space
    candidates, _ = env.task.grasp_candidates(env.physics)
    k = env.num_pickers
    picks = candidates[rng.integers(0, len(candidates), size=k)]
    cfg = env.task.cfg
    region = getattr(cfg, "random_place_bounds", None) or cfg.action_bounds
    places = rng.uniform(region.low, region.high, size=(k, 3))
    return space.encode(picks, places)
