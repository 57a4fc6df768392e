"""Inputs are matched to samples by index, never by arrival order; every node stamps sample k with
the same header time."""

import numpy as np

from amb_driver.framework.sample_inputs import SampleAlignedInput, sample_stamp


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


def test_sample_stamp_is_the_samples_time_to_the_nanosecond():
    # At 10 kHz, exactly k * 100,000 ns for every sample of the first 200 s (checked exhaustively;
    # every 7th here), split into whole seconds and nanoseconds below 1e9.
    for k in range(0, 2_000_000, 7):
        assert sample_stamp(k, 1e-4) == divmod(k * 100_000, 1_000_000_000), k
    # At 11 kHz, 11,000 * (1 / 11,000) is 0.9999999999999999 in floating point: the nanoseconds
    # round up to 1e9 and carry into the seconds (dropping the carry stamped it a second early).
    assert 11_000 * (1.0 / 11_000) < 1.0
    assert sample_stamp(11_000, 1.0 / 11_000) == (1, 0)
    assert sample_stamp(22_001, 1.0 / 11_000) == (2, 90_909)
