"""The device's own estimates matched to the samples they were computed from."""

from __future__ import annotations

import numpy as np

from firmware_bridge.samples import EstimateSamples, SensorSamples


def match_firmware_estimates(samples: SensorSamples, firmware: EstimateSamples) -> EstimateSamples:
    """One row per sample: the device's estimate with the same firmware time, NaN where none."""
    n = len(samples)
    out = {
        "g_s_mps2": np.full((n, 3), np.nan), "a_lpf_mps2": np.full(n, np.nan),
        "v_mps": np.full(n, np.nan), "accel_mps2": np.full(n, np.nan),
        "roll_rad": np.full(n, np.nan), "pitch_rad": np.full(n, np.nan),
    }
    if n and len(firmware):
        idx = np.searchsorted(samples.time_ns, firmware.time_ns)
        ok = idx < n
        ok[ok] = samples.time_ns[idx[ok]] == firmware.time_ns[ok]
        for name, column in out.items():
            column[idx[ok]] = getattr(firmware, name)[ok]
    return EstimateSamples(time_ns=samples.time_ns.copy(), **out)


class EstimateAligner:
    """Holds back samples whose device estimate may still be on its way.

    The firmware sends ESTIMATE after the SENSOR sample it was computed from,
    so a read can end between the two.  Once a stream has carried estimates,
    samples newer than the newest estimate wait for the next read (at most
    ``hold_ns`` of firmware time); then they go out unmatched (NaN).
    """

    def __init__(self, *, hold_ns: int = 200_000_000) -> None:
        self.hold_ns = hold_ns
        self.expect = False
        self._samples: list[SensorSamples] = []
        self._estimates: list[EstimateSamples] = []

    def push(self, samples: SensorSamples, estimates: EstimateSamples, *, flush: bool = False
             ) -> tuple[SensorSamples, EstimateSamples]:
        """Add a read's samples and estimates; return ``(released samples, matched estimates)``."""
        self.expect = self.expect or len(estimates) > 0
        pending = SensorSamples.concat([*self._samples, samples])
        est = EstimateSamples.concat([*self._estimates, estimates])
        if flush or not self.expect or not len(pending):
            k = len(pending)
        else:
            newest_est = int(est.time_ns.max()) if len(est) else -(1 << 62)
            cutoff = max(newest_est, int(pending.time_ns[-1]) - self.hold_ns)
            k = int(np.searchsorted(pending.time_ns, cutoff, side="right"))
        released = pending.select(slice(0, k))
        held = pending.select(slice(k, None))
        matched = match_firmware_estimates(released, est)
        self._samples = [held] if len(held) else []
        if k and len(est):
            est = est.select(est.time_ns > released.time_ns[-1])
        self._estimates = [est] if len(est) else []
        return released, matched
