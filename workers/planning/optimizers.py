"""Sampling-based optimizers over action sequences, all driven by one batched cost function.

Every optimizer sees the same problem: minimize ``cost(actions)`` over action sequences of shape
(H, A) in the normalized box [−1, 1]^(H·A), given a budget of candidate evaluations. The cost
function takes a whole population (P, H, A) at once: that is what lets the learned dynamics score
thousands of candidates in one batched call. Each returns the best candidate it evaluated and
the search distribution it ended with (MPC warm-starts the next plan from it, shifted).

- ``cem``: sample a Gaussian, keep the lowest-cost elites, refit mean and variance to them;
- ``mppi``: move the mean to the cost-softmax-weighted average of the samples (fixed noise);
- ``cmaes``: the ``cma`` package's CMA-ES, its population fed to the same batched cost;
- ``random``: uniform samples in the box, the best one kept (the lower bound).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

CostFn = Callable[[np.ndarray], np.ndarray]
"""(P, H, A) candidate action sequences -> (P,) costs."""

Canonical = Callable[[np.ndarray], np.ndarray]
"""(P, H, A) candidates -> the same candidates, each in one chosen form of the ones that act alike
(e.g. its pickers in pick order)."""


class _Optimizer(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    init_std: float = Field(math.sqrt(0.5), gt=0, description="standard deviation of the first search distribution "
                                                              "(the reference: variance 0.5 around mean 0)")
    min_std: float = Field(0.0, ge=0, description="floor on the refitted standard deviation (keeps some exploration)")


class CEMConfig(_Optimizer):
    name: Literal["cem"] = "cem"
    elite_fraction: float = Field(0.1, gt=0, le=1, description="share of each population kept as elites")


class MPPIConfig(_Optimizer):
    name: Literal["mppi"] = "mppi"
    temperature: float = Field(0.1, gt=0, description="softmax temperature, in units of the population's cost "
                                                      "standard deviation (so one value fits every task's cost scale)")


class CMAESConfig(_Optimizer):
    name: Literal["cmaes"] = "cmaes"
    bound_penalty: float = Field(1.0, ge=0, description="weight of the squared distance outside [-1, 1] added to a "
                                                        "clipped candidate's cost when CMA-ES is told it")


class RandomConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    name: Literal["random"] = "random"


OptimizerConfig = Annotated[Union[CEMConfig, MPPIConfig, CMAESConfig, RandomConfig], Field(discriminator="name")]


@dataclass
class Plan:
    actions: np.ndarray  # (H, A) the best candidate evaluated
    cost: float
    mean: np.ndarray  # (H, A) the final search distribution
    std: np.ndarray  # (H, A)
    evaluations: int
    costs_by_iteration: list[float]  # best cost so far after each iteration
    ranked: np.ndarray  # (K, H, A) the K lowest-cost candidates evaluated, best first (K = optimize's keep)
    ranked_costs: np.ndarray  # (K,)


def optimize(cfg: OptimizerConfig, cost: CostFn, horizon: int, action_dim: int, population: int, iterations: int,
             rng: np.random.Generator, mean: np.ndarray | None = None, std: np.ndarray | None = None,
             keep: int = 1, canonical: Canonical | None = None) -> Plan:
    """Run `cfg`'s optimizer for `iterations` rounds of `population` candidates. `mean`/`std`
    (H, A) warm-start the search distribution; they default to 0 and ``cfg.init_std``. The plan
    ranks the ``keep`` best candidates (a caller that verifies steps tries them in order).

    ``canonical`` puts every sample in one form before it is scored and the distribution refit:
    where several actions do the same (interchangeable pickers), elites that found one solution
    in different forms would otherwise be averaged into none of them. CMA-ES is told its own
    samples (it cannot follow a reordering) with the costs of their canonical forms."""
    if population < 1 or iterations < 1:
        raise ValueError(f"need population >= 1 and iterations >= 1, got {population} and {iterations}")
    shape = (horizon, action_dim)
    init_std = getattr(cfg, "init_std", 1.0)
    mean = np.zeros(shape) if mean is None else np.asarray(mean, dtype=float).reshape(shape)
    std = np.full(shape, init_std) if std is None else np.asarray(std, dtype=float).reshape(shape)
    if keep < 1:
        raise ValueError(f"keep must be at least 1, got {keep}")
    run = {"cem": _cem, "mppi": _mppi, "cmaes": _cmaes, "random": _random}[cfg.name]
    return run(cfg, cost, shape, population, iterations, rng, mean, std, _Best(keep), canonical or _as_is)


def _as_is(samples: np.ndarray) -> np.ndarray:
    return samples


class _Best:
    """The ``keep`` lowest-cost candidates seen over all iterations, best first."""

    def __init__(self, keep: int) -> None:
        self.keep = keep
        self.ranked: np.ndarray | None = None
        self.ranked_costs = np.empty(0)
        self.history: list[float] = []
        self.evaluations = 0

    def offer(self, samples: np.ndarray, costs: np.ndarray) -> None:
        top = np.argsort(costs, kind="stable")[: self.keep]
        pool = samples[top] if self.ranked is None else np.concatenate([self.ranked, samples[top]])
        pool_costs = np.concatenate([self.ranked_costs, np.asarray(costs, dtype=float)[top]])
        order = np.argsort(pool_costs, kind="stable")[: self.keep]
        self.ranked, self.ranked_costs = pool[order].copy(), pool_costs[order]
        self.history.append(float(self.ranked_costs[0]))
        self.evaluations += len(samples)

    def plan(self, mean: np.ndarray, std: np.ndarray) -> Plan:
        return Plan(self.ranked[0], float(self.ranked_costs[0]), mean, std, self.evaluations, self.history,
                    self.ranked, self.ranked_costs)


def _gaussian(rng: np.random.Generator, mean: np.ndarray, std: np.ndarray, population: int) -> np.ndarray:
    return np.clip(mean + std * rng.standard_normal((population, *mean.shape)), -1.0, 1.0)


def _cem(cfg: CEMConfig, cost: CostFn, shape, population, iterations, rng, mean, std, best: _Best,
         canonical: Canonical) -> Plan:
    n_elite = max(1, int(round(cfg.elite_fraction * population)))
    for _ in range(iterations):
        samples = canonical(_gaussian(rng, mean, std, population))
        costs = np.asarray(cost(samples), dtype=float)
        best.offer(samples, costs)
        elites = samples[np.argsort(costs, kind="stable")[:n_elite]]
        mean, std = elites.mean(axis=0), np.maximum(elites.std(axis=0), cfg.min_std)
    return best.plan(mean, std)


def _mppi(cfg: MPPIConfig, cost: CostFn, shape, population, iterations, rng, mean, std, best: _Best,
          canonical: Canonical) -> Plan:
    """The noise stays fixed, so the samples never concentrate: the current mean is scored as
    one of them (it is what MPPI would execute)."""
    for _ in range(iterations):
        samples = _gaussian(rng, mean, std, population)
        samples[0] = np.clip(mean, -1.0, 1.0)
        samples = canonical(samples)
        costs = np.asarray(cost(samples), dtype=float)
        best.offer(samples, costs)
        scale = cfg.temperature * max(float(costs.std()), 1e-12)
        weights = np.exp(-(costs - costs.min()) / scale)
        weights /= weights.sum()
        mean = np.tensordot(weights, samples, axes=1)
    return best.plan(mean, std)


def _cmaes(cfg: CMAESConfig, cost: CostFn, shape, population, iterations, rng, mean, std, best: _Best,
           canonical: Canonical) -> Plan:
    """Candidates are clipped into the box to be scored; CMA-ES is told the unclipped ones with a
    quadratic penalty on the clipping (cma's own bound handling adapts too slowly for the few
    iterations a conversion budget allows)."""
    import cma  # imported here: only this optimizer needs it

    options = {"popsize": max(population, 2), "seed": int(rng.integers(1, 2**31 - 1)), "verbose": -9,
               "CMA_stds": (std / std.mean()).ravel()}
    es = cma.CMAEvolutionStrategy(mean.ravel(), float(std.mean()), options)
    for _ in range(iterations):
        flat = np.asarray(es.ask())
        clipped = np.clip(flat, -1.0, 1.0)
        inside = canonical(clipped.reshape(len(flat), *shape))
        costs = np.asarray(cost(inside), dtype=float)
        best.offer(inside, costs)
        es.tell(list(flat), list(costs + cfg.bound_penalty * ((flat - clipped) ** 2).sum(axis=1)))
    final_mean = np.clip(np.asarray(es.mean), -1.0, 1.0).reshape(shape)
    return best.plan(final_mean, np.maximum(np.asarray(es.stds).reshape(shape), cfg.min_std))


def _random(cfg: RandomConfig, cost: CostFn, shape, population, iterations, rng, mean, std, best: _Best,
            canonical: Canonical) -> Plan:
    for _ in range(iterations):
        samples = canonical(rng.uniform(-1.0, 1.0, (population, *shape)))
        best.offer(samples, np.asarray(cost(samples), dtype=float))
    return best.plan(mean, std)
