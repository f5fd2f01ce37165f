import numpy as np

from workers.sim.action_space import PickPlaceActionSpace
from workers.sim.config import Bounds


def test_round_trip_and_clipping():
    space = PickPlaceActionSpace(Bounds(low=(-0.5, -0.2, 0.0), high=(0.5, 0.6, 0.7)), num_pickers=2)
    rng = np.random.default_rng(0)
    a = rng.uniform(-1, 1, size=space.dim)
    picks, places = space.decode(a)
    assert picks.shape == places.shape == (2, 3)
    assert np.allclose(space.encode(picks, places), a)
    assert np.all(space.contains(picks)) and np.all(space.contains(places))
    # The ends of [-1, 1] are the bounds; values beyond are clipped.
    lo, hi = space.decode(np.r_[-np.ones(6), np.ones(6)])
    assert np.allclose(lo, space.low) and np.allclose(hi, space.high)
    assert np.allclose(space.decode(np.full(12, 5.0))[0], space.high)
    assert np.allclose(space.to_normalized(np.array([[0.0, 0.2, 0.35]])), 0.0)


def test_spec():
    space = PickPlaceActionSpace(Bounds(low=(0, 0, 0), high=(1, 1, 1)), num_pickers=3)
    spec = space.spec()
    assert spec.shape == (18,) and float(spec.minimum) == -1.0 and float(spec.maximum) == 1.0
