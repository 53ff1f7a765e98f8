"""What flows from the pipeline to its sinks, and its per-sample table.

A :class:`RideBlock` is everything one pipeline step produced: the SENSOR
samples, the shadow observer's estimates for each of them, the firmware's
own ESTIMATE values matched to them, LOG and HELLO frames, link events and the
decoder's counters.  :func:`sample_columns` turns a block into the table of
the CSV export (degrees and deg/s at this edge; SI inside), which the Rerun
sink plots too, so both outputs carry the same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ebike_viz.observer import Estimates
from firmware_bridge.framing import TimedMessage
from firmware_bridge.samples import EstimateSamples, SensorSamples


@dataclass(frozen=True, slots=True)
class RideEvent:
    """A link or recording event (link down/up, notes), with host clocks (−1 unknown)."""

    kind: str
    host_mono_ns: int
    host_wall_ns: int
    text: str


@dataclass(frozen=True, slots=True)
class RideBlock:
    samples: SensorSamples
    shadow: Estimates  # one row per sample
    fw_roll_rad: np.ndarray  # firmware ESTIMATE matched to each sample, NaN where none
    fw_pitch_rad: np.ndarray
    firmware: EstimateSamples  # ESTIMATE frames as received
    t0_ns: int  # firmware time of the ride's first SENSOR sample: t_s = (time_ns − t0_ns)/1e9
    logs: tuple[TimedMessage, ...] = ()
    hellos: tuple[TimedMessage, ...] = ()
    events: tuple[RideEvent, ...] = ()
    reboots_ns: tuple[int, ...] = ()  # firmware times where a reboot started a new segment
    counters: dict[str, int] = field(default_factory=dict)
    wall_from_mono_ns: int | None = None  # live: host wall-clock ns = host monotonic ns + this

    def __len__(self) -> int:
        return len(self.samples)

    def t_s(self) -> np.ndarray:
        return (self.samples.time_ns - self.t0_ns) * 1e-9


def sample_columns(block: RideBlock) -> dict[str, np.ndarray]:
    """The per-sample export table of a block: CSV columns, in order."""
    s, e = block.samples, block.shadow
    deg = np.degrees
    cols: dict[str, np.ndarray] = {
        "t_s": block.t_s(),
        "roll_deg": deg(e.roll_rad),
        "pitch_deg": deg(e.pitch_rad),
        "yaw_rate_dps": deg(e.yaw_rate_radps),
        "accel_mps2": e.accel_mps2,
        "speed_mps": e.speed_mps,
        "motor_force_N": e.motor_force_N,
        "fw_motor_force_N": s.fw_motor_force_N,
        "mass_comp_N": e.mass_N,
        "gravity_comp_N": e.gravity_N,
        "friction_comp_N": e.friction_N,
        "demand_N": e.demand_N,
        "force_diff_N": e.motor_force_N - s.fw_motor_force_N,
        "fw_roll_deg": deg(block.fw_roll_rad),
        "fw_pitch_deg": deg(block.fw_pitch_rad),
        "wheel_speed_mps": s.speed_mps,
        "accel_fwd_mps2": s.accel_mps2[:, 0],
        "accel_left_mps2": s.accel_mps2[:, 1],
        "accel_up_mps2": s.accel_mps2[:, 2],
        "gyro_fwd_dps": deg(s.gyro_radps[:, 0]),
        "gyro_left_dps": deg(s.gyro_radps[:, 1]),
        "gyro_up_dps": deg(s.gyro_radps[:, 2]),
        "g_s1_mps2": e.state[:, 0],
        "g_s2_mps2": e.state[:, 1],
        "g_s3_mps2": e.state[:, 2],
        "a_lpf_mps2": e.state[:, 3],
        "status": s.status,
        "segment": s.segment,
        "seq": s.seq,
        "observer_restart": e.restart.astype(np.uint8),
    }
    return cols


def match_firmware_estimates(
    samples: SensorSamples, firmware: EstimateSamples
) -> tuple[np.ndarray, np.ndarray]:
    """Firmware roll and pitch for each sample (same t_us), NaN where none arrived."""
    n = len(samples)
    roll = np.full(n, np.nan)
    pitch = np.full(n, np.nan)
    if n and len(firmware):
        idx = np.searchsorted(samples.time_ns, firmware.time_ns)
        ok = idx < n
        ok[ok] = samples.time_ns[idx[ok]] == firmware.time_ns[ok]
        roll[idx[ok]] = firmware.roll_rad[ok]
        pitch[idx[ok]] = firmware.pitch_rad[ok]
    return roll, pitch


class EstimateAligner:
    """Holds back samples whose ESTIMATE frame may still be on its way.

    The firmware sends ESTIMATE after the SENSOR sample it was computed from,
    so a read can end between the two.  Once a stream has carried ESTIMATE
    frames, samples newer than the newest ESTIMATE wait for the next read (at
    most ``hold_ns`` of firmware time); then they go out unmatched (NaN).
    """

    def __init__(self, *, hold_ns: int = 200_000_000) -> None:
        self.hold_ns = hold_ns
        self.expect = False
        self._samples: list[SensorSamples] = []
        self._estimates: list[EstimateSamples] = []

    def push(self, samples: SensorSamples, estimates: EstimateSamples, *, flush: bool = False
             ) -> tuple[SensorSamples, np.ndarray, np.ndarray]:
        """Add a read's samples and estimates; return ``(released samples, fw roll, fw pitch)``."""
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
        roll, pitch = match_firmware_estimates(released, est)
        self._samples = [held] if len(held) else []
        if k and len(est):
            keep = est.time_ns > released.time_ns[-1]
            est = est.select(keep)
        self._estimates = [est] if len(est) else []
        return released, roll, pitch
