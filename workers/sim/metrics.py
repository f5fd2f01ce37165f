"""Task performance metrics (the paper's) and normalized performance.

All are plain functions of positions, so they can be checked on hand-made states.

- ClothFold: p = −mean_i ‖x_moving(i) − x_fixed(mirror(i))‖ − w · mean_j ‖x_fixed(j) − x0_fixed(j)‖,
  the moving half folded onto the fixed half, with a penalty (w = 1.2) on the fixed half moving
  from where the episode started; p_opt = 0.
- DryCloth: the fraction of particles hanging (above the ground) on each side of the plank,
  each side counting up to one half, so 1 when half the cloth hangs on either side; plus a spread
  term, the hanging particles' extent along the plank over the cloth's side length (clipped to 1):
  p = (1 − w) · hanging + w · spread; p_opt = 1. Both terms are 0 unless the cloth rests on the
  plank (some particle touches it): a crumpled heap on the ground is not hanging.
- ThreeBoxes: p = −Σ_i ‖b_i − goal_i‖; p_opt = 0.

Normalized performance p̂ = (p(s_t) − p(s_0)) / (p_opt − p(s_0)).
"""

from __future__ import annotations

import numpy as np

CLOTH_FOLD_P_OPT = 0.0
DRY_CLOTH_P_OPT = 1.0
THREE_BOXES_P_OPT = 0.0


def normalized_performance(p: float, p0: float, p_opt: float, eps: float = 1e-9) -> float:
    """(p − p0) / (p_opt − p0); 0 when the start is already optimal (nothing left to gain)."""
    gap = p_opt - p0
    if abs(gap) < eps:
        return 0.0
    return float((p - p0) / gap)


def fold_pairs(grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertex ids of the moving half (grid columns ix < n/2) and of their mirrors across the fold.

    ``grid[ix, iy]`` is the vertex id at column ix, row iy; the fold line lies between columns
    (n − 1)/2 − 0.5 and (n − 1)/2 + 0.5 (a middle column, for odd n, is on the line and left out).
    """
    n = grid.shape[0]
    half = n // 2
    moving = grid[:half, :].ravel()
    fixed = grid[::-1, :][:half, :].ravel()
    return moving, fixed


def cloth_fold_performance(
    particles: np.ndarray, initial: np.ndarray, moving: np.ndarray, fixed: np.ndarray, penalty: float
) -> float:
    fold = np.linalg.norm(particles[moving] - particles[fixed], axis=1).mean()
    drift = np.linalg.norm(particles[fixed] - initial[fixed], axis=1).mean()
    return float(-(fold + penalty * drift))


def touches_rail(particles: np.ndarray, rail_x: float, rail_z: float, reach: float) -> bool:
    """Whether any particle lies within ``reach`` of the rail's axis (along y at x, z)."""
    d = np.hypot(particles[:, 0] - rail_x, particles[:, 2] - rail_z)
    return bool(np.any(d <= reach))


def dry_cloth_terms(
    particles: np.ndarray, plank_x: float, min_height: float, side_length: float, supported: bool = True
) -> tuple[float, float]:
    """(hanging fraction in [0, 1], spread in [0, 1]) of a cloth over a plank along y at x = plank_x;
    both 0 when not ``supported`` by the plank."""
    if not supported:
        return 0.0, 0.0
    hanging = particles[:, 2] > min_height
    near = float(np.mean(hanging & (particles[:, 0] < plank_x)))
    far = float(np.mean(hanging & (particles[:, 0] >= plank_x)))
    hang = min(near, 0.5) + min(far, 0.5)
    if hanging.any():
        y = particles[hanging, 1]
        spread = min(float(y.max() - y.min()) / side_length, 1.0)
    else:
        spread = 0.0
    return hang, spread


def dry_cloth_performance(
    particles: np.ndarray,
    plank_x: float,
    min_height: float,
    side_length: float,
    spread_weight: float,
    supported: bool = True,
) -> float:
    hang, spread = dry_cloth_terms(particles, plank_x, min_height, side_length, supported)
    return float((1.0 - spread_weight) * hang + spread_weight * spread)


def three_boxes_performance(boxes: np.ndarray, goals: np.ndarray) -> float:
    return float(-np.linalg.norm(np.asarray(boxes) - np.asarray(goals), axis=1).sum())
