import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from workers.stats import performance_summary


def test_summary_of_known_values():
    s = performance_summary([0.0, 0.25, 0.5, 0.75, 1.0])
    assert s == {"mean": 0.5, "std": pytest.approx(np.std([0, 0.25, 0.5, 0.75, 1.0])), "median": 0.5,
                 "p25": 0.25, "p75": 0.75, "n": 5}


def test_empty_is_nan_with_n_zero_and_nan_input_is_refused():
    s = performance_summary([])
    assert s["n"] == 0 and math.isnan(s["mean"])
    with pytest.raises(ValueError, match="not finite"):
        performance_summary([0.1, float("nan")])


@given(st.lists(st.floats(-10, 10), min_size=1, max_size=50))
def test_quartiles_are_ordered_and_bound_the_median(values):
    s = performance_summary(values)
    assert min(values) - 1e-9 <= s["p25"] <= s["median"] <= s["p75"] <= max(values) + 1e-9
    assert s["n"] == len(values)


def test_quartiles_interpolate_linearly_between_episodes_and_std_is_the_populations():
    s = performance_summary([4.0, 1.0, 3.0, 2.0])
    assert (s["p25"], s["median"], s["p75"]) == (1.75, 2.5, 3.25)
    assert performance_summary([0.0, 2.0])["std"] == 1.0  # ddof 0, as numpy's default: not sqrt(2)


def test_one_episode_has_no_spread():
    assert performance_summary([0.3]) == {"mean": 0.3, "std": 0.0, "median": 0.3, "p25": 0.3, "p75": 0.3, "n": 1}


@given(st.lists(st.floats(-1, 1), min_size=1, max_size=30), st.randoms())
def test_the_summary_does_not_depend_on_episode_order(values, rng):
    shuffled = list(values)
    rng.shuffle(shuffled)
    a, b = performance_summary(values), performance_summary(shuffled)
    assert a["n"] == b["n"] and all(a[k] == pytest.approx(b[k], abs=1e-12) for k in ("mean", "std", "median", "p25", "p75"))
