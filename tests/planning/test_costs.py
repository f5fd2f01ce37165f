"""The conversion objective."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from workers.planning.convert import student_goals
from workers.planning.costs import distances, step_weights, trajectory_cost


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
