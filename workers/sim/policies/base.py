"""What the policies share."""

from __future__ import annotations

from typing import Callable

import numpy as np

from workers.sim.env import PickPlaceEnv

#: ``policy(env, rng) -> normalized action (6k,)``
Policy = Callable[[PickPlaceEnv, np.random.Generator], np.ndarray]


def noop_action(env: PickPlaceEnv) -> np.ndarray:
    """Every picker picks and places at the task's idle point, so the action changes nothing."""
    point = np.tile(env.task.idle_point(env.physics), (env.num_pickers, 1))
    return env.action_space.encode(point, point)


def require_pickers(env: PickPlaceEnv, k: int, who: str) -> None:
    if env.num_pickers != k:
        raise ValueError(f"{who} needs an env with {k} picker(s), got {env.num_pickers}")
