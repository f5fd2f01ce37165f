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
