"""Firmware clock: unwrap ``t_us`` (mod 2^32) into a monotonic microsecond axis.

Between consecutive frames the clock advances by ``(t_us[k] - t_us[k-1]) mod
2^32``; that is exact across any number of wraps as long as frames arrive at
least every 2^31 µs (35 min).  A step of 2^31 µs or more is the clock jumping
*backwards*: the firmware rebooted (its boot HELLO follows or is the frame
itself).  That starts a new *segment*; the new segment's clock counts from the
reboot, so its first frame lands ``t_us`` (time since boot) after the last
frame of the previous segment and dt never goes negative.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

WRAP_US = 1 << 32
BACKWARD_US = 1 << 31


@dataclass(frozen=True, slots=True)
class ClockTicks:
    """Result of :meth:`FirmwareClock.unwrap` for one batch of frames."""

    time_us: np.ndarray  # int64 unwrapped firmware time, µs
    segment: np.ndarray  # int32 segment index, +1 at every reboot
    new_segment: np.ndarray  # bool, True where a reboot starts a segment


class FirmwareClock:
    """Stateful unwrapper; feed it frames in stream order, in batches of any size."""

    def __init__(self) -> None:
        self._last_t_us: int | None = None
        self._last_time_us = 0
        self._segment = 0
        self.wraps = 0
        self.reboots = 0

    def unwrap(self, t_us: np.ndarray) -> ClockTicks:
        t = np.asarray(t_us, dtype=np.int64)
        n = t.size
        if n == 0:
            empty = np.zeros(0, np.int64)
            return ClockTicks(empty, np.zeros(0, np.int32), np.zeros(0, bool))
        prev = np.empty(n, np.int64)
        prev[1:] = t[:-1]
        if self._last_t_us is None:
            prev[0] = t[0]
            base = 0
        else:
            prev[0] = self._last_t_us
            base = self._last_time_us
        step = (t - prev) % WRAP_US
        backward = step >= BACKWARD_US
        step = np.where(backward, t, step)
        if self._last_t_us is None:
            step[0] = t[0]
        self.wraps += int(np.count_nonzero((t < prev) & ~backward))
        time_us = base + np.cumsum(step)
        segment = (self._segment + np.cumsum(backward)).astype(np.int32)
        self._last_t_us = int(t[-1])
        self._last_time_us = int(time_us[-1])
        self._segment = int(segment[-1])
        self.reboots += int(np.count_nonzero(backward))
        return ClockTicks(time_us, segment, backward)
