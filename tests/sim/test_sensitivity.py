"""A rigid box follows a moved place point by that much at most; a cloth's outcome moves by more."""

from workers.sim.sensitivity import outcome_spread


def test_boxes_follow_the_place_point_and_cloth_amplifies_it(make_small_env):
    shift = 1e-3
    boxes = outcome_spread(make_small_env("three_boxes", num_pickers=1, horizon=1), 5, shift)
    # one of the three boxes lands where the place point moved; the other two stay
    assert boxes["transitions"] == 5 and 0.2 * shift < boxes["spread"] < 0.5 * shift
    cloth = outcome_spread(make_small_env("cloth_fold", num_pickers=1, horizon=1, cloth={"resolution": 8}), 5, shift)
    assert cloth["transitions"] == 5 and cloth["spread"] > shift and cloth["motion"] > cloth["spread"]
