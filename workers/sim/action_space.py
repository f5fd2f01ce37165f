"""The normalized pick-and-place action: ``[pick xyz × k, place xyz × k]`` in [−1, 1].

−1 and +1 map to the task's action bounds (task frame, z up) on each axis; values outside
[−1, 1] are clipped.
"""

from __future__ import annotations

import numpy as np
from dm_env import specs

from workers.sim.config import Bounds


class PickPlaceActionSpace:
    def __init__(self, bounds: Bounds, num_pickers: int):
        if num_pickers < 1:
            raise ValueError("need at least one picker")
        self.num_pickers = num_pickers
        self.low = np.asarray(bounds.low, dtype=float)
        self.high = np.asarray(bounds.high, dtype=float)

    @property
    def dim(self) -> int:
        return 6 * self.num_pickers

    def spec(self) -> specs.BoundedArray:
        return specs.BoundedArray((self.dim,), np.float64, -1.0, 1.0, name="pick_place")

    # --------------------------------------------------------------- points <-> [-1, 1]
    def to_world(self, normalized: np.ndarray) -> np.ndarray:
        """Normalized points (..., 3) to task-frame points, clipped to the bounds."""
        u = np.clip(np.asarray(normalized, dtype=float), -1.0, 1.0)
        return self.low + (u + 1.0) * 0.5 * (self.high - self.low)

    def to_normalized(self, world: np.ndarray) -> np.ndarray:
        """Task-frame points (..., 3) to normalized ones, clipped to [−1, 1]."""
        u = 2.0 * (np.asarray(world, dtype=float) - self.low) / (self.high - self.low) - 1.0
        return np.clip(u, -1.0, 1.0)

    # --------------------------------------------------------------- whole actions
    def decode(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Normalized action (6k,) to task-frame pick points (k, 3) and place points (k, 3)."""
        a = np.asarray(action, dtype=float).reshape(-1)
        if a.shape != (self.dim,):
            raise ValueError(f"action has shape {a.shape}, expected ({self.dim},)")
        k = self.num_pickers
        return self.to_world(a[: 3 * k].reshape(k, 3)), self.to_world(a[3 * k :].reshape(k, 3))

    def encode(self, picks: np.ndarray, places: np.ndarray) -> np.ndarray:
        """Task-frame picks and places ((k, 3) each) to one normalized action (6k,)."""
        k = self.num_pickers
        picks = np.asarray(picks, dtype=float).reshape(k, 3)
        places = np.asarray(places, dtype=float).reshape(k, 3)
        return np.concatenate([self.to_normalized(picks).ravel(), self.to_normalized(places).ravel()])

    def sorted_pickers(self, actions: np.ndarray) -> np.ndarray:
        """Actions (..., 6k) with each one's pickers reordered by pick x, then pick y.

        The pickers are interchangeable, so an action and its picker permutations do the same
        (but for ``lift_stagger``'s carry heights); a planner's order is arbitrary. A policy that
        learns from actions in either order averages the two."""
        a = np.asarray(actions, dtype=float)
        k = self.num_pickers
        picks = a[..., : 3 * k].reshape(*a.shape[:-1], k, 3)
        places = a[..., 3 * k :].reshape(*a.shape[:-1], k, 3)
        order = np.lexsort((picks[..., 1], picks[..., 0]), axis=-1)[..., None]
        picks, places = np.take_along_axis(picks, order, -2), np.take_along_axis(places, order, -2)
        return np.concatenate([picks.reshape(*a.shape[:-1], -1), places.reshape(*a.shape[:-1], -1)], axis=-1)

    def contains(self, world: np.ndarray) -> np.ndarray:
        w = np.asarray(world, dtype=float)
        return np.all((w >= self.low) & (w <= self.high), axis=-1)

