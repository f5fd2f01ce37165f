"""Running a policy for one episode."""

from __future__ import annotations

from dataclasses import dataclass, field

import dm_env
import numpy as np

from workers.sim.env import PickPlaceEnv
from workers.sim.policies.base import Policy
from workers.sim.variants import TaskVariant


@dataclass
class Episode:
    variant: TaskVariant
    timesteps: list[dm_env.TimeStep] = field(default_factory=list)  # horizon + 1, the first from reset
    actions: list[np.ndarray] = field(default_factory=list)  # horizon
    normalized: list[float] = field(default_factory=list)  # p̂ after each action
    initial_performance: float = 0.0

    @property
    def final_normalized(self) -> float:
        return self.normalized[-1] if self.normalized else 0.0


def run_episode(env: PickPlaceEnv, policy: Policy, variant: TaskVariant, rng: np.random.Generator) -> Episode:
    ep = Episode(variant=variant)
    ts = env.reset(variant)
    ep.timesteps.append(ts)
    ep.initial_performance = env.initial_performance
    while not ts.last():
        action = np.asarray(policy(env, rng), dtype=float)
        ts = env.step(action)
        ep.actions.append(action)
        ep.timesteps.append(ts)
        ep.normalized.append(env.normalized_performance())
    return ep
