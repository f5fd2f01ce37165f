"""Metrics on hand-made states: flat, folded, hung, heaped; and normalized performance."""

import numpy as np
import pytest

from workers.sim import metrics
from workers.sim.tasks.cloth import grid_index


def flat_grid(n=8, size=0.4):
    xs = np.linspace(-size / 2, size / 2, n)
    pts = np.array([[x, y, 0.0] for x in xs for y in xs])
    return pts, grid_index(pts, n)


def test_normalized_performance_math():
    assert metrics.normalized_performance(-0.2, -0.2, 0.0) == 0.0
    assert metrics.normalized_performance(0.0, -0.2, 0.0) == 1.0
    assert metrics.normalized_performance(-0.1, -0.2, 0.0) == pytest.approx(0.5)
    assert metrics.normalized_performance(0.75, 0.0, 1.0) == pytest.approx(0.75)
    assert metrics.normalized_performance(-0.3, -0.2, 0.0) == pytest.approx(-0.5)
    assert metrics.normalized_performance(1.0, 1.0, 1.0) == 0.0  # nothing to gain


def test_cloth_fold_flat_folded_and_dragged():
    pts, g = flat_grid()
    moving, fixed = metrics.fold_pairs(g)
    assert len(moving) == len(fixed) == 32
    flat = metrics.cloth_fold_performance(pts, pts, moving, fixed, 1.2)
    # Flat: each moving particle is 2|x| from its mirror; the mean |x| of one half is size/4.
    assert flat == pytest.approx(-2 * np.abs(pts[moving, 0]).mean())
    folded = pts.copy()
    folded[moving] = pts[fixed] + [0, 0, 0.004]
    assert metrics.cloth_fold_performance(folded, pts, moving, fixed, 1.2) == pytest.approx(-0.004)
    dragged = folded + [0.1, 0, 0]  # folded but the fixed half moved 0.1: penalty 1.2 * 0.1
    assert metrics.cloth_fold_performance(dragged, pts, moving, fixed, 1.2) == pytest.approx(-0.004 - 0.12)
    p0 = flat
    assert metrics.normalized_performance(metrics.cloth_fold_performance(folded, pts, moving, fixed, 1.2), p0, 0) > 0.95


def hung_cloth(n=8, size=0.4, rail_x=0.0, top=0.3):
    """A cloth over a rail along y: half its rows down each side."""
    ys = np.linspace(-size / 2, size / 2, n)
    drop = np.linspace(0, size / 2, n // 2)
    pts = [[rail_x - 0.03, y, top - d] for y in ys for d in drop] + [[rail_x + 0.03, y, top - d] for y in ys for d in drop]
    return np.array(pts)


def test_dry_cloth_hung_flat_heap():
    hung = hung_cloth()
    assert metrics.dry_cloth_terms(hung, 0.0, 0.02, 0.4) == (pytest.approx(1.0), pytest.approx(1.0))
    assert metrics.dry_cloth_performance(hung, 0.0, 0.02, 0.4, 0.2) == pytest.approx(1.0)
    flat, _ = flat_grid()
    assert metrics.dry_cloth_performance(flat + [-0.3, 0, 0.004], 0.0, 0.02, 0.4, 0.2) == 0.0
    # One-sided: all hanging on the near side counts one half.
    one_side = hung.copy()
    one_side[:, 0] = -0.03
    assert metrics.dry_cloth_terms(one_side, 0.0, 0.02, 0.4)[0] == pytest.approx(0.5)
    # Bunched: spread along the rail a quarter of the side.
    bunched = hung.copy()
    bunched[:, 1] *= 0.25
    assert metrics.dry_cloth_terms(bunched, 0.0, 0.02, 0.4)[1] == pytest.approx(0.25)
    # A heap on the ground, off the rail: not hanging however high it is piled.
    assert metrics.dry_cloth_performance(hung, 0.0, 0.02, 0.4, 0.2, supported=False) == 0.0
    assert metrics.touches_rail(hung, 0.0, 0.3 - 0.025, 0.04)
    assert not metrics.touches_rail(flat, 0.0, 0.3 - 0.025, 0.04)


def test_three_boxes():
    goals = np.array([[0.36, 0, 0.025], [0.525, 0, 0.025], [0.69, 0, 0.025]])
    assert metrics.three_boxes_performance(goals, goals) == 0.0
    starts = goals + [[0.1, 0, 0], [-0.05, 0, 0], [0.0, 0.02, 0]]
    assert metrics.three_boxes_performance(starts, goals) == pytest.approx(-0.17)
