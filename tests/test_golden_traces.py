"""The estimator's traces equal the golden ones to the bit (tests/golden_traces.py)."""

import numpy as np
import pytest
from golden_traces import SCENARIOS, golden_path, record


@pytest.mark.parametrize("name", SCENARIOS)
def test_trace_equals_the_golden_trace_bit_for_bit(name):
    with np.load(golden_path(name), allow_pickle=False) as golden:
        expected = dict(golden)
    trace = record(name)
    assert sorted(trace) == sorted(expected)
    for key, value in expected.items():
        np.testing.assert_array_equal(trace[key], value, err_msg=f"{name}: {key}")
