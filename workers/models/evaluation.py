"""How far a predicted next state lies from the simulator's, and the two simple predictors a
learned model has to beat to be worth its training.

Errors are per transition, in metres: ``l2`` is the mean distance between each particle's
predicted and true position (the particles' correspondence is known), ``chamfer`` the mean of
the two directions' mean nearest-neighbour distances (it ignores which particle is which, as
the paper's chamfer error does). The "no motion" predictor keeps the state as it is, so its
``l2`` is the mean true motion. The "rigid" predictor moves the grasped patch by the action's
pick-to-place offset, as a rigid body would be carried.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import torch

from workers.sim.action_space import PickPlaceActionSpace


def l2_error(pred: torch.Tensor, true: torch.Tensor) -> torch.Tensor:
    """(B, N, 3) twice -> (B,) mean per-particle distance."""
    return (pred - true).norm(dim=-1).mean(dim=-1)


def chamfer_error(pred: torch.Tensor, true: torch.Tensor) -> torch.Tensor:
    """(B, N, 3) twice -> (B,) symmetric mean nearest-neighbour distance."""
    d = torch.cdist(pred, true)
    return 0.5 * (d.min(dim=2).values.mean(dim=-1) + d.min(dim=1).values.mean(dim=-1))


def errors(pred: np.ndarray | torch.Tensor, true: np.ndarray | torch.Tensor) -> dict[str, np.ndarray]:
    """Both errors per transition, as float64 arrays (B,)."""
    p = torch.as_tensor(pred, dtype=torch.float64)
    t = torch.as_tensor(true, dtype=torch.float64)
    return {"l2": l2_error(p, t).numpy(), "chamfer": chamfer_error(p, t).numpy()}


def rigid_prediction(particles: np.ndarray, actions: np.ndarray, space: PickPlaceActionSpace,
                     grasp_radius: float, patch_radius: float) -> np.ndarray:
    """(B, N, 3) states and (B, 6k) normalized actions -> the states after each picker carries
    the particles within ``patch_radius`` of what it grasps (the nearest particle within
    ``grasp_radius`` of its pick point, as the simulator chooses) to its place point.

    Only the horizontal offset is applied: whatever is released falls back onto what supports
    it, which is nearer the height it started at than the height it was released at."""
    k = space.num_pickers
    picks = space.to_world(actions[:, : 3 * k].reshape(-1, k, 3))
    places = space.to_world(actions[:, 3 * k:].reshape(-1, k, 3))
    rows = np.arange(len(particles))
    out = particles.astype(np.float64, copy=True)
    moved = np.zeros(particles.shape[:2], dtype=bool)
    for j in range(k):
        dist = np.linalg.norm(particles - picks[:, j, None], axis=-1)
        grasped = dist.argmin(axis=1)
        holds = dist[rows, grasped] <= grasp_radius
        anchor = particles[rows, grasped]
        offset = places[:, j] - anchor
        offset[:, 2] = 0.0
        patch = (np.linalg.norm(particles - anchor[:, None], axis=-1) <= patch_radius) & holds[:, None] & ~moved
        out += patch[..., None] * offset[:, None]
        moved |= patch
    return out


def fit_patch_radius(batches: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray]], space: PickPlaceActionSpace,
                     grasp_radius: float, candidates: tuple[float, ...]) -> float:
    """The patch radius whose rigid prediction has the lowest mean l2 error over these
    (training) transitions, given as batches of (states, actions, next states): the baseline at
    its best, not at a guessed setting."""
    totals = np.zeros(len(candidates))
    for particles, actions, nxt in batches:
        totals += [errors(rigid_prediction(particles, actions, space, grasp_radius, r), nxt)["l2"].sum() for r in candidates]
    return float(candidates[int(np.argmin(totals))])
