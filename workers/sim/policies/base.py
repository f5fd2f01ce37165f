"""What the policies share."""

from __future__ import annotations

import itertools
from typing import Callable

import numpy as np

from workers.sim.env import PickPlaceEnv

#: ``policy(env, rng) -> normalized action (6k,)``
Policy = Callable[[PickPlaceEnv, np.random.Generator], np.ndarray]


def noop_action(env: PickPlaceEnv) -> np.ndarray:
    """Every picker picks and places at the corner of the action bounds farthest from anything
    graspable (beyond the grasp radius), so the action changes nothing."""
    space = env.action_space
    candidates, _ = env.task.grasp_candidates(env.physics)
    corners = np.array(list(itertools.product(*zip(space.low, space.high))))
    dist = np.min(np.linalg.norm(corners[:, None, :] - candidates[None, :, :], axis=2), axis=1)
    best = corners[int(np.argmax(dist))]
    if dist.max() <= env.task.cfg.pickers.grasp_radius:
        raise RuntimeError("no point of the action bounds is out of every graspable's reach")
    k = env.num_pickers
    return space.encode(np.tile(best, (k, 1)), np.tile(best, (k, 1)))


def require_pickers(env: PickPlaceEnv, k: int, who: str) -> None:
    if env.num_pickers != k:
        raise ValueError(f"{who} needs an env with {k} picker(s), got {env.num_pickers}")
