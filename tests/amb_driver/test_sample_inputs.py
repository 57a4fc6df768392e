"""Inputs are matched to samples by index, never by arrival order."""

import numpy as np

from amb_driver.sample_inputs import SampleAlignedInput


def test_out_of_order_arrival_is_matched_by_index():
    buf = SampleAlignedInput(4)
    buf.put(12, [2, 0, 0, 0])
    buf.put(10, [1, 0, 0, 0])
    assert buf.at(9)[0] == 0.0          # before the first value: zero
    assert buf.at(10)[0] == 1.0
    assert buf.at(11)[0] == 1.0         # held until the next value
    assert buf.at(12)[0] == 2.0
    assert buf.has(12) and not buf.has(11)


def test_resending_a_sample_replaces_it():
    buf = SampleAlignedInput(4)
    buf.put(5, [1, 1, 1, 1])
    buf.put(5, [2, 2, 2, 2])
    np.testing.assert_array_equal(buf.at(5), [2, 2, 2, 2])


def test_old_entries_are_dropped_but_the_value_in_force_stays():
    buf = SampleAlignedInput(1, keep=10)
    for k in range(100):
        buf.put(k, [k])
    assert buf.at(99)[0] == 99
    assert len(buf._samples) <= 11
    assert buf.at(99)[0] == 99
