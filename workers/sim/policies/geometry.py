"""Task geometry the scripts aim with: where to pick and where to place."""

from __future__ import annotations

import numpy as np

from workers.sim.config import DryClothConfig
from workers.sim.env import PickPlaceEnv


def fold_targets(env: PickPlaceEnv, rows: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """ClothFold: picks = the moving half's edge particles (column 0) at ``rows``; places = their
    mirrors across the fold (column n − 1), raised by ``place_height``."""
    g = env.task.grid(env.physics)
    p = env.physics.particles()
    picks = p[g[0, rows]]
    places = p[g[-1, rows]] + np.array([0.0, 0.0, env.task.cfg.place_height])
    return picks, places


def plank_far_edge(env: PickPlaceEnv) -> tuple[np.ndarray, np.ndarray]:
    """DryCloth: the two corners of the cloth edge farthest from the plank, ordered by y, and
    their grid ids."""
    g = env.task.grid(env.physics)
    p = env.physics.particles()
    edges = [(g[0, 0], g[0, -1]), (g[-1, 0], g[-1, -1]), (g[0, 0], g[-1, 0]), (g[0, -1], g[-1, -1])]
    plank_x = env.task.cfg.plank.x
    dist = [abs(p[list(e)][:, 0].mean() - plank_x) for e in edges]
    ids = np.array(edges[int(np.argmax(dist))])
    if p[ids[0], 1] > p[ids[1], 1]:
        ids = ids[::-1]
    return p[ids], ids


def hang_points(cfg: DryClothConfig, y_centre: float, separation: float) -> np.ndarray:
    """DryCloth: two points past the plank's far face, ``separation`` apart along the plank,
    low enough that ``hang_depth`` of the cloth's side hangs on the far side."""
    pl = cfg.plank
    side = 1.0 if pl.x >= np.mean(cfg.cloth_x_range) else -1.0  # the far side of the plank
    x = pl.x + side * (pl.thickness / 2 + cfg.far_offset)
    z = pl.top - cfg.hang_depth * cfg.cloth.size
    half = separation / 2
    return np.array([[x, y_centre - half, z], [x, y_centre + half, z]])
