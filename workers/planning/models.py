"""What a planner asks of a forward model: the costs of a population of action sequences from
the state the episode is in now.

``LearnedModel`` is MAIL's: the trained dynamics, a whole chunk of candidates per batched call.
``SimulatorModel`` asks the true simulator instead, one candidate after the other (replaying the
episode so far from its variant, since MuJoCo is deterministic): an oracle for tests and for the
"how good could conversion be with a perfect model" ablation, far too slow for cloth budgets.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch

from workers.models.predictor import DynamicsPredictor
from workers.planning.costs import Distance, pick_distances, place_heights, trajectory_cost
from workers.sim.env import PickPlaceEnv
from workers.sim.variants import TaskVariant


@dataclass(frozen=True)
class PlanStart:
    particles: np.ndarray  # (N, 3) the true state now
    variant: TaskVariant  # the episode's initial conditions
    history: np.ndarray  # (t, A) the actions executed since


def replay(env: PickPlaceEnv, start: PlanStart) -> None:
    """Put ``env`` in the state a plan starts from: MuJoCo is deterministic, so reset to the
    episode's variant and redo the actions executed since."""
    env.reset(start.variant)
    for a in start.history:
        env.step(a)


@dataclass(frozen=True)
class Objective:
    goals: np.ndarray  # (H, N, 3) the state wanted after each planned step
    weights: np.ndarray  # (H,) how much each step's distance counts
    distance: Distance
    pick_weight: float = 0.0  # times the summed distance of the picks to the object (CostConfig.pick_weight)
    bounds: tuple[np.ndarray, np.ndarray] | None = None  # the action space's (low, high): needed by both weights
    place_height_weight: float = 0.0  # times the summed place heights (CostConfig.place_height_weight)
    grasp_weight: float = 0.0  # times the summed shares of pickers that grasp (CostConfig.grasp_weight)
    grasp_radius: float | None = None  # m, the pickers' grasp radius: needed by grasp_weight

    def cost(self, start: torch.Tensor, predicted: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Start state (N, 3), predicted states (P, H, N, 3) and their actions (P, H, A), all on one
        device and dtype -> (P,) costs."""
        goals = torch.as_tensor(self.goals, dtype=predicted.dtype, device=predicted.device)
        weights = torch.as_tensor(self.weights, dtype=predicted.dtype, device=predicted.device)
        total = trajectory_cost(predicted, goals, weights, self.distance)
        if not (self.pick_weight or self.place_height_weight or self.grasp_weight):
            return total
        if self.bounds is None:
            raise ValueError("an objective with a pick, place height or grasp weight needs the action bounds")
        if self.grasp_weight and self.grasp_radius is None:
            raise ValueError("an objective with a grasp_weight needs the grasp radius")
        low, high = (torch.as_tensor(b, dtype=predicted.dtype, device=predicted.device) for b in self.bounds)
        if self.pick_weight or self.grasp_weight:
            picks = pick_distances(start, predicted, actions, low, high)
            total = total + self.pick_weight * picks.mean(dim=-1).sum(dim=-1)
            if self.grasp_weight:
                grasps = (picks <= self.grasp_radius).to(picks.dtype)
                total = total + self.grasp_weight * grasps.mean(dim=-1).sum(dim=-1)
        if self.place_height_weight:
            total = total + self.place_height_weight * place_heights(actions, low, high).sum(dim=-1)
        return total


class ForwardModel(Protocol):
    num_pickers: int

    def costs(self, start: PlanStart, actions: np.ndarray, objective: Objective) -> np.ndarray:
        """(P, H, A) normalized actions -> (P,) costs."""

    def predict(self, start: PlanStart, actions: np.ndarray) -> np.ndarray:
        """(P, H, A) normalized actions -> the predicted states after each step (P, H, N, 3)."""


class LearnedModel:
    def __init__(self, predictor: DynamicsPredictor):
        self.predictor = predictor
        self.num_pickers = predictor.action_dim // 6

    def costs(self, start: PlanStart, actions: np.ndarray, objective: Objective) -> np.ndarray:
        begin = torch.as_tensor(start.particles, dtype=torch.float32, device=self.predictor.device)
        out = self.predictor.map_rollouts(begin, actions, lambda chunk, predicted: objective.cost(begin, predicted, chunk))
        return torch.cat(out).double().cpu().numpy()

    def predict(self, start: PlanStart, actions: np.ndarray) -> np.ndarray:
        return self.predictor.rollout(np.asarray(start.particles, np.float32), np.asarray(actions, np.float32)).astype(np.float64)


class SimulatorModel:
    def __init__(self, env: PickPlaceEnv):
        self.env = env
        self.num_pickers = env.num_pickers

    def costs(self, start: PlanStart, actions: np.ndarray, objective: Objective) -> np.ndarray:
        predicted = self.predict(start, actions)
        return objective.cost(torch.from_numpy(np.asarray(start.particles, np.float64)), torch.from_numpy(predicted),
                              torch.from_numpy(np.asarray(actions, np.float64))).numpy()

    def predict(self, start: PlanStart, actions: np.ndarray) -> np.ndarray:
        return np.stack([self._rollout(start, seq) for seq in actions])

    def _rollout(self, start: PlanStart, actions: np.ndarray) -> np.ndarray:
        replay(self.env, start)
        return np.stack([self.env.step(a).observation["particles"] for a in actions])
