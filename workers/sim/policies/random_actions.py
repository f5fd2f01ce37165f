"""Random actions as in the paper: each picker picks a random particle (or box) and places it at
a random point of the task's ``random_place_bounds`` when it has one (DryCloth: the region around
the plank; ClothFold: the region around the cloth), else of the action space (ThreeBoxes).

Two departures, both off by default here and set by the `random_data` stage: the pick point may
be jittered inside the grasp radius, and a share of picks may land anywhere in the action bounds
(most of them grasping nothing). A planner searching over the learned dynamics proposes such
picks all the time; a model that never saw them predicts a grasp where the simulator has none.
"""

from __future__ import annotations

import numpy as np

from workers.sim.env import PickPlaceEnv


def random_action(env: PickPlaceEnv, rng: np.random.Generator, pick_jitter: float = 0.0,
                  uniform_pick_fraction: float = 0.0) -> np.ndarray:
    """``pick_jitter``: offsets uniform in a ball of this multiple of the grasp radius;
    ``uniform_pick_fraction``: the probability that a picker's pick is uniform in the action
    bounds instead."""
    space = env.action_space
    candidates, _ = env.task.grasp_candidates(env.physics)
    k = env.num_pickers
    cfg = env.task.cfg
    picks = candidates[rng.integers(0, len(candidates), size=k)]
    if pick_jitter > 0:
        direction = rng.normal(size=(k, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        radius = pick_jitter * cfg.pickers.grasp_radius * rng.uniform(size=(k, 1)) ** (1 / 3)
        picks = picks + direction * radius
    anywhere = rng.uniform(size=k) < uniform_pick_fraction
    picks[anywhere] = rng.uniform(cfg.action_bounds.low, cfg.action_bounds.high, size=(int(anywhere.sum()), 3))
    region = getattr(cfg, "random_place_bounds", None) or cfg.action_bounds
    places = rng.uniform(region.low, region.high, size=(k, 3))
    return space.encode(picks, places)
