"""Converting one teacher demo, with the true simulator as the model (so only the optimizer and
the schedule are on trial)."""

from __future__ import annotations

import numpy as np
import pytest

from workers.planning.convert import PlannerConfig, _verified_step, convert_demo, teacher_prior
from workers.planning.models import PlanStart, SimulatorModel
from workers.sim import ThreeBoxesConfig, make_env
from workers.sim.policies import teacher_policy


def test_a_one_picker_student_reaches_the_three_box_teachers_goal():
    cfg = ThreeBoxesConfig(camera={"render": False})
    with make_env(cfg.model_copy(update={"horizon": 1}), 3) as teacher, make_env(cfg, 1) as student, \
            make_env(cfg, 1) as oracle:
        variant = teacher.sampler(0)
        start = teacher.reset(variant).observation["particles"]
        goal = teacher.step(teacher_policy("three_boxes")(teacher, np.random.default_rng(0))).observation["particles"]
        assert teacher.normalized_performance() > 0.99
        planner = PlannerConfig(budget=2000, iterations=8, cost={"steps": "final"})
        conversion = convert_demo(np.stack([start, goal]), variant, student, SimulatorModel(oracle), planner,
                                  np.random.default_rng(0))
        assert conversion.actions.shape == (3, 6) and len(conversion.plan_costs) == 3
        student.reset(variant)
        for action in conversion.actions:
            student.step(action)
        assert student.normalized_performance() > 0.9
        assert np.abs(student.task.get_observation(student.physics)["particles"] - goal).max() < 0.03


class _StillModel:
    """A model that believes nothing ever moves: every real step contradicts it."""

    num_pickers = 1

    def predict(self, start, actions):
        return np.broadcast_to(start.particles, (*actions.shape[:2], *np.shape(start.particles))).copy()


def _box_start():
    cfg = ThreeBoxesConfig(camera={"render": False})
    env = make_env(cfg, 1)
    variant = env.sampler(0)
    particles = env.reset(variant).observation["particles"]
    return env, variant, particles


def test_a_verified_step_executes_the_first_candidate_whose_outcome_was_predicted():
    env, variant, particles = _box_start()
    with env, make_env(ThreeBoxesConfig(camera={"render": False}), 1) as oracle:
        start = PlanStart(particles, variant, np.zeros((0, 6)))
        moves = teacher_policy("three_boxes")(env, np.random.default_rng(0))  # box moves onto its goal
        candidates = np.stack([moves, np.zeros(6) - 1.0])[:, None]
        action, reached, tried = _verified_step(env, SimulatorModel(oracle), start, candidates, particles, 0.25)
        assert tried == 1 and np.array_equal(action, candidates[0, 0])
        np.testing.assert_allclose(reached, env.task.get_observation(env.physics)["particles"])


def test_when_no_outcome_was_predicted_the_one_closest_to_the_goal_is_executed():
    env, variant, particles = _box_start()
    with env:
        start = PlanStart(particles, variant, np.zeros((0, 6)))
        moves = teacher_policy("three_boxes")(env, np.random.default_rng(0))
        env.reset(variant)
        goal = env.step(moves).observation["particles"]
        away = moves.copy()
        away[3] = -1.0  # the same box, carried to the line's near end instead
        candidates = np.stack([away, moves])[:, None]
        env.reset(variant)
        action, reached, tried = _verified_step(env, _StillModel(), start, candidates, goal, 0.25)
        assert tried == 2 and np.array_equal(action, moves)
        np.testing.assert_allclose(reached, goal, atol=1e-9)
        np.testing.assert_allclose(env.task.get_observation(env.physics)["particles"], goal, atol=1e-9)


class _IndifferentModel(_StillModel):
    def costs(self, start, actions, objective):
        return np.zeros(len(actions))  # every candidate ties: only the search distribution decides


class _StillTwoPickerModel(_IndifferentModel):
    num_pickers = 2  # every candidate ties: the planner's picker order is arbitrary


@pytest.mark.parametrize("mode", ["mpc", "open_loop"])
def test_a_two_picker_student_executes_its_pickers_in_pick_order(mode):
    cfg = ThreeBoxesConfig(camera={"render": False})
    with make_env(cfg, 2) as student:
        variant = student.sampler(0)
        start = student.reset(variant).observation["particles"]
        planner = PlannerConfig(mode=mode, budget=300, iterations=1, verify_candidates=0)
        actions = convert_demo(np.stack([start, start]), variant, student, _StillTwoPickerModel(), planner,
                               np.random.default_rng(0)).actions
    picks_x = actions[:, [0, 3]]
    assert actions.shape == (3, 12) and np.all(picks_x[:, 0] <= picks_x[:, 1])
    reordered = student.action_space.sorted_pickers(actions[:, [3, 4, 5, 0, 1, 2, 9, 10, 11, 6, 7, 8]])
    np.testing.assert_array_equal(reordered, actions)  # places travel with their picks


def test_verification_needs_mpc():
    with pytest.raises(ValueError, match="mpc"):
        PlannerConfig(mode="open_loop", verify_candidates=4)


def test_the_teacher_prior_merges_the_teachers_pickers_into_the_students():
    two = np.array([[0.2, 0.4, -1.0, 0.6, 0.0, -1.0, -0.2, 0.4, 0.0, -0.6, 0.0, 0.0]])  # picks, then places
    np.testing.assert_allclose(teacher_prior(two, 1), [[0.4, 0.2, -1.0, -0.4, 0.2, 0.0]])
    three = np.arange(18, dtype=float)[None] / 18
    merged = teacher_prior(three, 2)  # pickers 0 and 1 become student picker 0, picker 2 picker 1
    np.testing.assert_allclose(merged[0, :3], three[0, 0:6].reshape(2, 3).mean(axis=0))
    np.testing.assert_allclose(merged[0, 3:6], three[0, 6:9])
    np.testing.assert_allclose(merged[0, 6:9], three[0, 9:15].reshape(2, 3).mean(axis=0))
    with pytest.raises(ValueError, match="n >= 3"):
        teacher_prior(two, 3)


@pytest.mark.parametrize("mode", ["mpc", "open_loop"])
def test_a_warm_started_search_starts_at_the_teachers_step(mode):
    cfg = ThreeBoxesConfig(camera={"render": False})
    with make_env(cfg.model_copy(update={"horizon": 1}), 3) as teacher, make_env(cfg, 1) as student:
        variant = teacher.sampler(0)
        start = teacher.reset(variant).observation["particles"]
        teacher_action = teacher_policy("three_boxes")(teacher, np.random.default_rng(0))
        goal = teacher.step(teacher_action).observation["particles"]
        planner = PlannerConfig(mode=mode, budget=300, iterations=1, verify_candidates=0, warm_start="teacher",
                                warm_start_std=1e-4)
        states = np.stack([start, goal])
        actions = convert_demo(states, variant, student, _IndifferentModel(), planner, np.random.default_rng(0),
                               teacher_actions=teacher_action[None]).actions
        with pytest.raises(ValueError, match="teacher's actions"):
            convert_demo(states, variant, student, _IndifferentModel(), planner, np.random.default_rng(0))
    np.testing.assert_allclose(actions[0], teacher_prior(teacher_action[None], 1)[0], atol=1e-3)
    assert np.abs(actions[1:] - actions[0]).max() > 0.05  # the steps the teacher has none for search everywhere
