"""The error measures and the two baseline predictors."""

from __future__ import annotations

import numpy as np
import pytest

from tests.models.conftest import BOXES
from workers.models.evaluation import errors, fit_patch_radius, rigid_prediction
from workers.sim.action_space import PickPlaceActionSpace

SPACE = PickPlaceActionSpace(BOXES.action_bounds, 1)


def test_l2_counts_correspondence_and_chamfer_does_not():
    a = np.array([[[0.0, 0, 0], [1, 0, 0]]])
    swapped = a[:, ::-1].copy()
    e = errors(swapped, a)
    assert e["l2"][0] == pytest.approx(1.0) and e["chamfer"][0] == pytest.approx(0.0)
    shifted = errors(a + [0, 0.5, 0], a)
    assert shifted["l2"][0] == pytest.approx(0.5) and shifted["chamfer"][0] == pytest.approx(0.5)


def action(pick, place) -> np.ndarray:
    return SPACE.encode(np.asarray(pick)[None], np.asarray(place)[None])


def test_rigid_carry_moves_the_grasped_patch_along_the_ground():
    particles = np.array([[[0.4, 0.0, 0.025], [0.43, 0.0, 0.025], [0.7, 0.0, 0.025]]])
    a = action([0.4, 0.0, 0.025], [0.6, 0.1, 0.15])[None]
    moved = rigid_prediction(particles, a, SPACE, grasp_radius=0.05, patch_radius=0.0)
    np.testing.assert_allclose(moved[0], [[0.6, 0.1, 0.025], [0.43, 0.0, 0.025], [0.7, 0.0, 0.025]], atol=1e-9)
    patch = rigid_prediction(particles, a, SPACE, grasp_radius=0.05, patch_radius=0.05)
    np.testing.assert_allclose(patch[0, 1], [0.63, 0.1, 0.025], atol=1e-9)


def test_rigid_carry_moves_nothing_when_the_pick_misses():
    particles = np.array([[[0.4, 0.0, 0.025], [0.7, 0.0, 0.025]]])
    a = action([0.55, 0.0, 0.025], [0.3, 0.1, 0.1])[None]
    np.testing.assert_array_equal(rigid_prediction(particles, a, SPACE, 0.05, 0.1), particles)


def test_the_patch_radius_is_fitted_to_the_data():
    particles = np.array([[[0.4, 0.0, 0.025], [0.44, 0.0, 0.025], [0.7, 0.0, 0.025]]])
    a = action([0.4, 0.0, 0.025], [0.6, 0.1, 0.15])[None]
    truth = rigid_prediction(particles, a, SPACE, 0.05, 0.05)
    assert fit_patch_radius([(particles, a, truth)] * 2, SPACE, 0.05, (0.0, 0.05, 0.5)) == 0.05
