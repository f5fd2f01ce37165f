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
from workers.planning.costs import Distance, trajectory_cost
from workers.sim.env import PickPlaceEnv
from workers.sim.variants import TaskVariant


@dataclass(frozen=True)
class PlanStart:
    particles: np.ndarray  # (N, 3) the true state now
    variant: TaskVariant  # the episode's initial conditions
    history: np.ndarray  # (t, A) the actions executed since


@dataclass(frozen=True)
class Objective:
    goals: np.ndarray  # (H, N, 3) the state wanted after each planned step
    weights: np.ndarray  # (H,) how much each step's distance counts
    distance: Distance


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
        device = self.predictor.device
        begin = torch.as_tensor(start.particles, dtype=torch.float32, device=device)
        goals = torch.as_tensor(objective.goals, dtype=torch.float32, device=device)
        weights = torch.as_tensor(objective.weights, dtype=torch.float32, device=device)
        acts = torch.as_tensor(actions, dtype=torch.float32, device=device)
        with torch.inference_mode():
            out = [trajectory_cost(self.predictor.rollout(begin, chunk), goals, weights, objective.distance)
                   for chunk in acts.split(self.predictor.chunk_size)]
        return torch.cat(out).double().cpu().numpy()

    def predict(self, start: PlanStart, actions: np.ndarray) -> np.ndarray:
        return self.predictor.rollout(np.asarray(start.particles, np.float32), np.asarray(actions, np.float32)).astype(np.float64)


class SimulatorModel:
    def __init__(self, env: PickPlaceEnv):
        self.env = env
        self.num_pickers = env.num_pickers

    def costs(self, start: PlanStart, actions: np.ndarray, objective: Objective) -> np.ndarray:
        predicted = self.predict(start, actions)
        return trajectory_cost(torch.from_numpy(predicted), torch.from_numpy(objective.goals.astype(np.float64)),
                               torch.from_numpy(objective.weights.astype(np.float64)), objective.distance).numpy()

    def predict(self, start: PlanStart, actions: np.ndarray) -> np.ndarray:
        return np.stack([self._rollout(start, seq) for seq in actions])

    def _rollout(self, start: PlanStart, actions: np.ndarray) -> np.ndarray:
        self.env.reset(start.variant)
        for a in start.history:
            self.env.step(a)
        return np.stack([self.env.step(a).observation["particles"] for a in actions])
