"""How far a predicted object trajectory is from the teacher's: the conversion's objective.

The teacher and the student act on the same object, so particle i of the prediction and
particle i of the teacher's state are the same particle (known correspondence): the default
distance is the mean per-particle Euclidean distance. ``chamfer`` drops the correspondence
(symmetric nearest-neighbour distance), for objects whose particles cannot be matched.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field

Steps = Literal["final", "all"]
Distance = Literal["l2", "chamfer"]


class CostConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    steps: Steps = Field("all", description="all: sum over the planned steps of the distance to the goal (the "
                                            "reference's); final: the last planned state only")
    distance: Distance = Field("l2", description="l2: mean per-particle distance, known correspondence; chamfer: "
                                                 "symmetric nearest-neighbour distance")
    pick_weight: float = Field(0.1, ge=0, description="adds this times the distance (m) from each planned pick point "
                                                      "to the nearest particle of the state it acts on, summed over "
                                                      "steps, averaged over pickers: of plans the model scores alike, "
                                                      "the one that picks on the object (0: the reference's cost)")
    place_height_weight: float = Field(0.0, ge=0, description="adds this times the height (m) of each planned place "
                                                              "point above the action space's floor, summed over "
                                                              "steps, averaged over pickers: of plans the model "
                                                              "scores alike, the one that sets the object down "
                                                              "instead of dropping it from wherever it sampled")
    grasp_weight: float = Field(0.0, ge=0, description="adds this times the share of pickers whose pick lies within "
                                                       "the grasp radius of the object, summed over steps: a fixed "
                                                       "price per grasp, so a picker is not sent back to move a placed "
                                                       "object by less than the price buys (a learned policy copies "
                                                       "such small corrections badly); 0: free")


def step_weights(steps: Steps, horizon: int) -> np.ndarray:
    w = np.zeros(horizon) if steps == "final" else np.ones(horizon)
    w[-1] = 1.0
    return w


def distances(predicted: torch.Tensor, goals: torch.Tensor, distance: Distance) -> torch.Tensor:
    """(P, H, N, 3) predictions and (H, N, 3) goals -> (P, H) distances."""
    if distance == "l2":
        return (predicted - goals).norm(dim=-1).mean(dim=-1)
    pairwise = torch.cdist(predicted.flatten(0, 1), goals.expand(predicted.shape[0], *goals.shape).flatten(0, 1))
    chamfer = pairwise.min(dim=-1).values.mean(dim=-1) + pairwise.min(dim=-2).values.mean(dim=-1)
    return (0.5 * chamfer).reshape(predicted.shape[:2])


def trajectory_cost(predicted: torch.Tensor, goals: torch.Tensor, weights: torch.Tensor, distance: Distance) -> torch.Tensor:
    """Weighted sum over steps of the distance to each step's goal: (P, H, N, 3) -> (P,)."""
    return distances(predicted, goals, distance) @ weights


def pick_distances(start: torch.Tensor, predicted: torch.Tensor, actions: torch.Tensor, low: torch.Tensor,
                   high: torch.Tensor) -> torch.Tensor:
    """The start state (N, 3), the predicted states after each step (P, H, N, 3) and normalized
    actions (P, H, 6k) -> (P, H, k): per picker the distance from its pick point (decoded into the
    task frame by the action bounds ``low``/``high``, clipped as the simulator clips) to the
    nearest particle of the state its step starts from. The first step's state is the one start
    shared by the whole population, so its distances are one (P k, N) matrix, not P copies of it."""
    picks, _ = action_points(actions, low, high)
    p, _, k, _ = picks.shape
    first = torch.cdist(picks[:, 0].reshape(-1, 3), start, compute_mode="donot_use_mm_for_euclid_dist")
    later = (predicted[:, :-1].unsqueeze(-2) - picks[:, 1:].unsqueeze(-3)).norm(dim=-1)  # (P, H-1, N, k)
    return torch.cat([first.min(dim=-1).values.reshape(p, 1, k), later.min(dim=-2).values], dim=1)


def place_heights(actions: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
    """Normalized actions (P, H, 6k) -> (P, H): the mean over pickers of the place point's height
    above the action space's floor ``low[2]`` (clipped as the simulator clips)."""
    _, places = action_points(actions, low, high)
    return (places[..., 2] - low[2]).mean(dim=-1)


def action_points(actions: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Normalized actions (..., 6k) -> task-frame pick and place points, (..., k, 3) each, clipped
    to the bounds as the simulator clips them."""
    k = actions.shape[-1] // 6
    world = low + (actions.clamp(-1.0, 1.0).unflatten(-1, (2 * k, 3)) + 1.0) * 0.5 * (high - low)
    return world[..., :k, :], world[..., k:, :]
