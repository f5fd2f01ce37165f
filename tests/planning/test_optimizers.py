"""The optimizers on problems whose answer is known."""

from __future__ import annotations

import numpy as np
import pytest

from workers.planning.optimizers import CEMConfig, CMAESConfig, MPPIConfig, RandomConfig, optimize

TARGET = np.array([[0.3, -0.5, 0.8], [-0.2, 0.1, 0.6]])


def quadratic(target: np.ndarray, seen: list | None = None):
    def cost(samples: np.ndarray) -> np.ndarray:
        if seen is not None:
            seen.append(samples.copy())
        return ((samples - target) ** 2).sum(axis=(1, 2))
    return cost


def test_cem_finds_the_optimum_of_a_quadratic():
    plan = optimize(CEMConfig(), quadratic(TARGET), 2, 3, population=300, iterations=15, rng=np.random.default_rng(0))
    assert np.abs(plan.actions - TARGET).max() < 0.02
    assert np.abs(plan.mean - TARGET).max() < 0.02
    assert plan.evaluations == 300 * 15
    assert plan.costs_by_iteration == sorted(plan.costs_by_iteration, reverse=True)
    assert plan.costs_by_iteration[-1] < plan.costs_by_iteration[0]


@pytest.mark.parametrize("cfg", [CEMConfig(), MPPIConfig(), CMAESConfig(), RandomConfig()], ids=lambda c: c.name)
def test_every_candidate_respects_the_action_bounds(cfg):
    """The optimum lies outside the box: every sample stays inside, the answer is on the boundary."""
    outside = np.array([[1.6, -2.0, 0.0]])
    seen: list[np.ndarray] = []
    plan = optimize(cfg, quadratic(outside, seen), 1, 3, population=200, iterations=8, rng=np.random.default_rng(1))
    samples = np.concatenate(seen)
    assert samples.min() >= -1.0 and samples.max() <= 1.0
    assert plan.actions.min() >= -1.0 and plan.actions.max() <= 1.0
    if cfg.name != "random":
        assert plan.actions[0, 0] > 0.9 and plan.actions[0, 1] < -0.9


@pytest.mark.parametrize("cfg", [CEMConfig(), MPPIConfig(), CMAESConfig(), RandomConfig()], ids=lambda c: c.name)
def test_optimizers_are_seeded(cfg):
    def run(seed):
        return optimize(cfg, quadratic(TARGET), 2, 3, population=50, iterations=3, rng=np.random.default_rng(seed))
    a, b, c = run(7), run(7), run(8)
    np.testing.assert_array_equal(a.actions, b.actions)
    assert a.cost == b.cost
    assert not np.array_equal(a.actions, c.actions)


def test_guided_search_beats_random_sampling_at_the_same_budget():
    costs = {}
    for cfg in (CEMConfig(), MPPIConfig(), CMAESConfig(), RandomConfig()):
        costs[cfg.name] = optimize(cfg, quadratic(TARGET), 2, 3, population=100, iterations=10,
                                   rng=np.random.default_rng(3)).cost
    assert max(costs["cem"], costs["mppi"], costs["cmaes"]) < costs["random"], costs


def test_a_warm_start_is_used():
    """Started at the optimum with a tiny spread, one iteration lands next to it."""
    plan = optimize(CEMConfig(), quadratic(TARGET), 2, 3, population=10, iterations=1, rng=np.random.default_rng(0),
                    mean=TARGET, std=np.full(TARGET.shape, 1e-3))
    assert np.abs(plan.actions - TARGET).max() < 0.01


def test_bad_sizes_are_refused():
    with pytest.raises(ValueError, match="population"):
        optimize(CEMConfig(), quadratic(TARGET), 2, 3, population=0, iterations=1, rng=np.random.default_rng(0))


@pytest.mark.parametrize("cfg", [CEMConfig(), MPPIConfig(), CMAESConfig(), RandomConfig()], ids=lambda c: c.name)
def test_a_plan_ranks_the_best_candidates_seen_over_all_iterations(cfg):
    seen: list[np.ndarray] = []
    cost = quadratic(TARGET, seen)
    plan = optimize(cfg, cost, 2, 3, population=50, iterations=4, rng=np.random.default_rng(3), keep=5)
    samples = np.concatenate(seen)
    every_cost = cost(samples)
    assert plan.ranked.shape == (5, 2, 3) and plan.ranked_costs.shape == (5,)
    np.testing.assert_allclose(plan.ranked_costs, np.sort(every_cost)[:5])
    np.testing.assert_allclose(cost(plan.ranked), plan.ranked_costs)
    np.testing.assert_array_equal(plan.ranked[0], plan.actions)
    with pytest.raises(ValueError, match="keep"):
        optimize(cfg, cost, 2, 3, population=50, iterations=1, rng=np.random.default_rng(3), keep=0)


def _two_interchangeable_pickers(samples: np.ndarray) -> np.ndarray:
    """Two 1-D "pickers" per step, either order doing the same: the cost of the better order."""
    a, b = np.array([-0.5, 0.5]), np.array([0.5, -0.5])
    return np.minimum(((samples - a) ** 2).sum(axis=(1, 2)), ((samples - b) ** 2).sum(axis=(1, 2)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_canonical_form_keeps_cem_from_averaging_interchangeable_solutions(seed):
    """Half the elites find the answer one way round, half the other: refit as they are, the
    mean lands between the two (nothing); put in one order first, the mean is the answer."""
    seen: list[np.ndarray] = []

    def cost(samples):
        seen.append(samples.copy())
        return _two_interchangeable_pickers(samples)

    ordered = lambda s: np.sort(s, axis=-1)  # noqa: E731
    kwargs = dict(population=2000, iterations=1, rng=np.random.default_rng(seed))
    plain = optimize(CEMConfig(), _two_interchangeable_pickers, 1, 2, **kwargs)
    kwargs["rng"] = np.random.default_rng(seed)
    canonical = optimize(CEMConfig(), cost, 1, 2, canonical=ordered, **kwargs)
    assert np.abs(plain.mean).max() < 0.2
    assert np.abs(canonical.mean - [[-0.5, 0.5]]).max() < 0.1
    assert all(np.all(s[..., 0] <= s[..., 1]) for s in seen)  # scored in the canonical form
