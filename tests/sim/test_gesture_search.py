"""The gesture search's space holds the shipped one-picker script, and a search stays in its
bounds and scores what it returns."""

import numpy as np

from tests.sim.conftest import small_config
from workers.sim.gesture_search import Gesture, GestureSearch, bounds, shipped_script
from workers.sim.policies import one_picker_policy, run_episode
from workers.sim.variants import VariantSampler


def test_the_shipped_one_picker_script_is_a_gesture(make_small_env):
    env = make_small_env("cloth_fold", num_pickers=1, horizon=3)
    variant = env.sampler(3)
    script = run_episode(env, one_picker_policy("cloth_fold"), variant, None)
    gesture = run_episode(env, Gesture(shipped_script(env.task.cfg)), variant, None)
    assert np.allclose(np.stack(script.actions), np.stack(gesture.actions), atol=1e-6)
    assert abs(script.final_normalized - gesture.final_normalized) < 1e-6


def test_a_gesture_moves_its_place_in_the_cloths_frame(make_small_env):
    """An offset across the fold moves the place point along the cloth's turned axis."""
    env = make_small_env("cloth_fold", num_pickers=1, horizon=3)
    variant = env.sampler(1)
    base = shipped_script(env.task.cfg)
    moved = base.copy()
    moved[0, 3] = 0.05  # 5 cm across the fold, first step
    places = []
    for params in (base, moved):
        env.reset(variant)
        _, place = env.action_space.decode(Gesture(params)(env, None))
        places.append(place[0])
    shift = places[1] - places[0]
    assert np.isclose(np.linalg.norm(shift), 0.05, atol=1e-4) and abs(shift[2]) < 1e-9
    grid, p = env.task.grid(env.physics), env.physics.particles()
    across = p[grid[-1, :]].mean(0) - p[grid[0, :]].mean(0)
    across[2] = 0.0
    assert np.dot(shift, across) / (np.linalg.norm(shift) * np.linalg.norm(across)) > 0.999


def test_a_search_stays_in_bounds_and_scores_what_it_returns():
    cfg = small_config("cloth_fold", horizon=3, camera={"render": False})
    variants = VariantSampler(cfg, 0).sample(1)
    with GestureSearch(cfg, workers=1) as search:
        best, score = search.search(variants, population=4, iterations=1)
        low, high = bounds(cfg.cloth.resolution)
        assert best.shape == low.shape and np.all(best >= low - 1e-12) and np.all(best <= high + 1e-12)
        assert np.isclose(search.scores(best[None], variants)[0], score)
