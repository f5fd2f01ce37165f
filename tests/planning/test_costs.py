"""The conversion objective."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from workers.planning.convert import student_goals
from workers.planning.costs import distances, pick_distances, place_heights, step_weights, trajectory_cost
from workers.planning.models import Objective


def test_l2_is_the_mean_per_particle_distance():
    goals = torch.zeros(1, 2, 3, dtype=torch.float64)
    predicted = torch.tensor([[[[3.0, 4.0, 0.0], [0.0, 0.0, 1.0]]]], dtype=torch.float64)  # (P=1, H=1, N=2, 3)
    assert distances(predicted, goals, "l2").item() == pytest.approx(3.0)


def test_chamfer_ignores_the_order_of_particles_and_l2_does_not():
    rng = np.random.default_rng(0)
    goal = torch.from_numpy(rng.normal(size=(1, 20, 3)))
    shuffled = goal[:, rng.permutation(20)][None]
    assert distances(shuffled, goal, "chamfer").item() == pytest.approx(0.0, abs=1e-12)
    assert distances(shuffled, goal, "l2").item() > 0.5


def test_step_weights_and_the_weighted_sum():
    np.testing.assert_array_equal(step_weights("final", 3), [0, 0, 1])
    np.testing.assert_array_equal(step_weights("all", 3), [1, 1, 1])
    goals = torch.zeros(2, 1, 3, dtype=torch.float64)
    predicted = torch.tensor([[[[1.0, 0, 0]], [[2.0, 0, 0]]], [[[0.0, 0, 0]], [[0.5, 0, 0]]]], dtype=torch.float64)
    all_steps = trajectory_cost(predicted, goals, torch.from_numpy(step_weights("all", 2)), "l2")
    final = trajectory_cost(predicted, goals, torch.from_numpy(step_weights("final", 2)), "l2")
    np.testing.assert_allclose(all_steps.numpy(), [3.0, 0.5])
    np.testing.assert_allclose(final.numpy(), [2.0, 0.5])


def test_student_goals_final_only_or_matched_through_the_teacher_demo():
    teacher = np.arange(3)[:, None, None] * np.ones((3, 4, 3))  # states 0, 1, 2 of a 2-step teacher demo
    np.testing.assert_array_equal(student_goals(teacher, 3, False)[:, 0, 0], [2, 2, 2])
    np.testing.assert_array_equal(student_goals(teacher, 3, True)[:, 0, 0], [1, 2, 2])
    np.testing.assert_array_equal(student_goals(teacher, 4, True)[:, 0, 0], [1, 1, 2, 2])
    one_step = teacher[[0, 2]]
    np.testing.assert_array_equal(student_goals(one_step, 3, True)[:, 0, 0], [2, 2, 2])


def test_the_pick_term_is_the_distance_from_each_pick_to_the_nearest_particle():
    start = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    predicted = torch.tensor([[[[2.0, 0.0, 0.0], [3.0, 0.0, 0.0]], [[9.0, 9.0, 9.0]] * 2]])  # (1, 2, 2, 3)
    low, high = torch.tensor([-4.0, -4.0, -4.0]), torch.tensor([4.0, 4.0, 4.0])
    picks = torch.tensor([[0.9, 0.3, 0.0], [2.5, 0.0, 0.0]]) / 4.0  # normalized: world = 4 * u
    actions = torch.cat([picks, torch.zeros(2, 3)], dim=-1)[None]  # (1, 2, 6)
    d = pick_distances(start, predicted, actions, low, high)
    # step 0 picks from the start, step 1 from the state after step 0 (not from the last state)
    torch.testing.assert_close(d, torch.tensor([[[math.hypot(0.1, 0.3)], [0.5]]]))  # (P, H, k)
    torch.testing.assert_close(pick_distances(start, predicted[:, :1], actions[:, :1], low, high),
                               torch.tensor([[[math.hypot(0.1, 0.3)]]]))  # one step: the start only


def test_an_objective_adds_the_weighted_pick_term_to_the_goal_distance():
    start = torch.zeros(2, 3)
    start[1, 0] = 1.0
    predicted = start.expand(1, 1, 2, 3).clone()
    actions = torch.tensor([[[0.5, 0.0, 0.0, 0.0, 0.0, 0.0]]])  # pick at x = 0.5 with bounds [-1, 1]
    bounds = (np.full(3, -1.0), np.full(3, 1.0))
    plain = Objective(start.numpy()[None], np.ones(1), "l2")
    picky = Objective(start.numpy()[None], np.ones(1), "l2", pick_weight=2.0, bounds=bounds)
    assert plain.cost(start, predicted, actions).item() == 0.0
    assert picky.cost(start, predicted, actions).item() == pytest.approx(2.0 * 0.5)
    with pytest.raises(ValueError, match="bounds"):
        Objective(start.numpy()[None], np.ones(1), "l2", pick_weight=1.0).cost(start, predicted, actions)


def test_the_place_term_is_the_mean_place_height_above_the_floor_and_prefers_setting_down():
    low, high = torch.tensor([0.0, 0.0, 0.0]), torch.tensor([1.0, 1.0, 0.2])
    # two pickers; places at normalized z -1 (the floor) and 0 (0.1 m), then 1 (0.2 m) and 3 (clipped to 1)
    actions = torch.tensor([[[0.0] * 6 + [0.0, 0.0, -1.0, 0.0, 0.0, 0.0],
                             [0.0] * 6 + [0.0, 0.0, 1.0, 0.0, 0.0, 3.0]]])  # (1, 2, 12)
    torch.testing.assert_close(place_heights(actions, low, high), torch.tensor([[0.05, 0.2]]))
    start = torch.zeros(1, 3)
    predicted = start.expand(2, 1, 1, 3).clone()
    drops = torch.tensor([[[0.0, 0.0, 0.0, 0.0, 0.0, -1.0]], [[0.0, 0.0, 0.0, 0.0, 0.0, 0.5]]])
    objective = Objective(start.numpy()[None], np.ones(1), "l2", bounds=(low.numpy(), high.numpy()),
                          place_height_weight=1.0)
    costs = objective.cost(start, predicted, drops)
    torch.testing.assert_close(costs, torch.tensor([0.0, 0.15]))


def test_the_grasp_term_prices_each_picker_that_grasps():
    """Two pickers over two steps: a pick within the radius of a particle costs the weight times
    the share of pickers that grasp; a pick beyond it costs nothing."""
    start = torch.tensor([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]])
    predicted = start.expand(3, 2, 2, 3).clone()
    near, far = [0.52, 0.0, 0.0], [0.0, 0.8, 0.0]  # 2 cm from a particle; 80 cm from both
    place = [0.0, 0.0, 0.0]

    def action(p0, p1):
        return p0 + p1 + place + place

    actions = torch.tensor([[action(near, near), action(near, far)],    # 2 of 2, then 1 of 2 grasp
                            [action(far, far), action(far, far)],       # nothing grasps
                            [action(near, far), action(far, far)]])     # 1 of 2, then none
    bounds = (np.full(3, -1.0), np.full(3, 1.0))
    objective = Objective(start.numpy()[None].repeat(2, 0), np.ones(2), "l2", bounds=bounds, grasp_weight=0.1,
                          grasp_radius=0.05)
    torch.testing.assert_close(objective.cost(start, predicted, actions).double(),
                               torch.tensor([0.1 * 1.5, 0.0, 0.1 * 0.5], dtype=torch.float64))
    with pytest.raises(ValueError, match="grasp radius"):
        Objective(start.numpy()[None], np.ones(1), "l2", bounds=bounds, grasp_weight=0.1).cost(
            start, predicted[:, :1], actions[:, :1])
