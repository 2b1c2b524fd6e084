"""Splitting a recording by DUT (bench.data.recording.split_by_dut): each DUT's rows in time order, once,
for sorted, unsorted and empty recordings (an empty one used to recurse without end)."""

from __future__ import annotations

import numpy as np

from bench.data.recording import Recording, split_by_dut


def _rec(dut: list[int]) -> Recording:
    t = np.arange(len(dut), dtype=float)
    return Recording({"time_s": t, "dut": np.asarray(dut, dtype=float), "gyro_mv": 10.0 * t}, "test.csv", 10.0)


def test_each_dut_gets_its_own_rows_in_time_order_sorted_or_not():
    for dut in ([1, 1, 2, 2, 2, 3], [2, 1, 3, 2, 1, 2]):
        parts = split_by_dut(_rec(dut), [1, 2, 3])
        for c in (1, 2, 3):
            expect = [i for i, d in enumerate(dut) if d == c]
            assert parts[c]["time_s"].tolist() == expect, (dut, c)
            assert np.all(parts[c]["dut"] == c)


def test_an_empty_recording_splits_into_empty_parts():
    parts = split_by_dut(_rec([]), [1, 2])
    assert set(parts) == {1, 2} and all(len(p) == 0 for p in parts.values())


def test_a_dut_that_is_not_there_gets_no_rows():
    assert len(split_by_dut(_rec([1, 1]), [1, 5])[5]) == 0
