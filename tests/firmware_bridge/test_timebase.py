from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from firmware_bridge.timebase import WRAP_US, FirmwareClock


@given(st.integers(0, WRAP_US - 1), st.lists(st.integers(1, 10_000_000), min_size=1, max_size=200),
       st.integers(1, 50))
def test_unwraps_across_any_number_of_wraps_in_any_batches(start, steps, batch):
    truth = start + np.cumsum([0, *steps])
    wire = truth % WRAP_US
    clock = FirmwareClock()
    out = np.concatenate(
        [clock.unwrap(wire[i : i + batch]).time_us for i in range(0, len(wire), batch)]
    )
    np.testing.assert_array_equal(out, truth)
    assert clock.wraps == int(truth[-1] // WRAP_US - truth[0] // WRAP_US)
    assert clock.reboots == 0


def test_many_wraps_stay_exact():
    step = 2_000_000_000  # 33 min between frames (< 2^31 µs), 30 times: 14 wraps
    truth = 4_000_000_000 + step * np.arange(31, dtype=np.int64)
    out = FirmwareClock().unwrap(truth % WRAP_US).time_us
    np.testing.assert_array_equal(out, truth)


def test_reboot_starts_a_segment_without_negative_dt():
    t = np.array([10_000_000, 10_005_000, 10_010_000, 300, 5_300, 10_300], np.int64)
    ticks = FirmwareClock().unwrap(t)
    assert ticks.segment.tolist() == [0, 0, 0, 1, 1, 1]
    assert np.all(np.diff(ticks.time_us) > 0)
    # the new segment counts from the reboot: first frame lands t_us after the last one
    assert ticks.time_us[3] == 10_010_000 + 300
