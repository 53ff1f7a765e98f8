"""SENSOR and ESTIMATE frames in SI units, in the bike frame.

The *bike frame* is forward / left / up (FLU), right-handed.  The IMU chip is
fixed to the bike in one of the 24 orientations that map chip axes onto bike
axes; the user writes it as a signed axis permutation, bike axis by bike axis:
``"+y,-x,+z"`` means bike forward = chip +y, left = chip −x, up = chip +z.
The default ``"+x,+y,+z"`` is the protocol's default mounting.

Conversion is vectorised over structured arrays; there is no per-sample loop.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from firmware_bridge import messages as msgs
from firmware_bridge.errors import MountError

DEFAULT_MOUNT = "+x,+y,+z"
_AXES = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True, slots=True)
class Mount:
    """IMU mount: ``bike = bike_from_chip @ chip``."""

    text: str
    bike_from_chip: np.ndarray  # (3, 3) signed permutation matrix, det +1

    @classmethod
    def parse(cls, text: str) -> Mount:
        """Parse ``"+y,-x,+z"``; raises :class:`MountError` unless it is a proper rotation."""
        parts = [p.strip().lower() for p in str(text).split(",")]
        hint = "write it as forward,left,up chip axes, e.g. +x,+y,+z or +y,-x,+z"
        if len(parts) != 3:
            raise MountError(f"mount {text!r} must name 3 chip axes ({hint})")
        matrix = np.zeros((3, 3))
        for row, part in enumerate(parts):
            sign = -1.0 if part.startswith("-") else 1.0
            axis = part.lstrip("+-")
            if axis not in _AXES or len(part) - len(axis) > 1:
                raise MountError(f"mount {text!r}: {part!r} is not one of ±x, ±y, ±z ({hint})")
            matrix[row, _AXES[axis]] = sign
        if sorted(p.lstrip("+-") for p in parts) != ["x", "y", "z"]:
            raise MountError(f"mount {text!r} uses a chip axis twice ({hint})")
        if round(np.linalg.det(matrix)) != 1:
            raise MountError(
                f"mount {text!r} is a mirror image, not a rotation: flip the sign of one axis ({hint})"
            )
        canonical = ",".join(("-" if p.startswith("-") else "+") + p.lstrip("+-") for p in parts)
        return cls(canonical, matrix)

    def to_bike(self, chip: np.ndarray) -> np.ndarray:
        """Rotate ``(n, 3)`` chip-axis vectors into the bike frame."""
        # a signed permutation: gather and flip, far cheaper than a (n,3)@(3,3) matmul
        axis = np.argmax(np.abs(self.bike_from_chip), axis=1)
        sign = self.bike_from_chip[np.arange(3), axis]
        return np.asarray(chip)[:, axis] * sign

    def to_chip(self, bike: np.ndarray) -> np.ndarray:
        """Rotate ``(n, 3)`` bike-frame vectors into chip axes."""
        return np.asarray(bike) @ self.bike_from_chip


@dataclass(frozen=True, slots=True)
class SensorSamples:
    """SENSOR samples in SI units; every field is an array over the samples."""

    time_ns: np.ndarray  # int64, firmware clock unwrapped (exact)
    segment: np.ndarray  # int32, +1 after every firmware reboot
    seq: np.ndarray  # int64 frame sequence number
    accel_mps2: np.ndarray  # (n, 3) specific force, bike frame FLU
    gyro_radps: np.ndarray  # (n, 3) angular rate, bike frame FLU
    speed_mps: np.ndarray  # wheel speed (0 when stale)
    wheel_ticks: np.ndarray  # int64 cumulative encoder edges (mod 2^16 as sent)
    fw_motor_force_N: np.ndarray  # assist force the firmware commanded
    status: np.ndarray  # uint8 Status bits
    host_ns: np.ndarray  # int64 host monotonic receive time, -1 when unknown
    lost_before: np.ndarray  # int64 frames lost (sequence gap) just before this sample
    bad_before: np.ndarray  # int64 bad frames received since the previous sample

    def __len__(self) -> int:
        return int(self.time_ns.shape[0])

    @property
    def t_s(self) -> np.ndarray:
        return self.time_ns * 1e-9

    def select(self, index: np.ndarray | slice) -> SensorSamples:
        return SensorSamples(*(getattr(self, f.name)[index] for f in fields(self)))

    @classmethod
    def empty(cls) -> SensorSamples:
        z = np.zeros(0)
        i = np.zeros(0, np.int64)
        return cls(i, np.zeros(0, np.int32), i, np.zeros((0, 3)), np.zeros((0, 3)), z, i, z,
                   np.zeros(0, np.uint8), i, i, i)

    @classmethod
    def concat(cls, parts: list[SensorSamples]) -> SensorSamples:
        if not parts:
            return cls.empty()
        if len(parts) == 1:
            return parts[0]
        return cls(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)))


@dataclass(frozen=True, slots=True)
class EstimateSamples:
    """The firmware's own ESTIMATE frames in SI units (paper sensor frame)."""

    time_ns: np.ndarray  # int64
    g_s_mps2: np.ndarray  # (n, 3) states x1..x3
    a_lpf_mps2: np.ndarray  # state x4
    v_mps: np.ndarray  # state x5
    accel_mps2: np.ndarray  # eq. (17)
    roll_rad: np.ndarray
    pitch_rad: np.ndarray

    def __len__(self) -> int:
        return int(self.time_ns.shape[0])

    @classmethod
    def empty(cls) -> EstimateSamples:
        z = np.zeros(0)
        return cls(np.zeros(0, np.int64), np.zeros((0, 3)), z, z, z, z, z)

    def select(self, index: np.ndarray | slice) -> EstimateSamples:
        return EstimateSamples(*(getattr(self, f.name)[index] for f in fields(self)))

    @classmethod
    def concat(cls, parts: list[EstimateSamples]) -> EstimateSamples:
        if len(parts) == 1:
            return parts[0]
        return cls(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)))


def sensor_to_si(
    records: np.ndarray,
    time_us: np.ndarray,
    segment: np.ndarray,
    *,
    mount: Mount,
    host_ns: np.ndarray | None = None,
    lost_before: np.ndarray | None = None,
    bad_before: np.ndarray | None = None,
) -> SensorSamples:
    """Convert ``SENSOR_DTYPE`` records to SI units in the bike frame.

    Each frame's own full-scale codes are applied, so a range change mid-ride
    is handled sample by sample.
    """
    ranges = records["ranges"]
    acc_scale = msgs.ACCEL_MPS2_PER_COUNT[ranges & 0x3]
    gyr_scale = msgs.GYRO_RADPS_PER_COUNT[(ranges >> 2) & 0x3]
    accel_chip = records["acc"] * acc_scale[:, None]
    gyro_chip = records["gyr"] * gyr_scale[:, None]
    n = records.shape[0]
    return SensorSamples(
        time_ns=np.asarray(time_us, np.int64) * 1000,
        segment=np.asarray(segment, np.int32),
        seq=records["seq"].astype(np.int64),
        accel_mps2=mount.to_bike(accel_chip),
        gyro_radps=mount.to_bike(gyro_chip),
        speed_mps=records["wheel_speed"] * 1e-3,
        wheel_ticks=records["wheel_ticks"].astype(np.int64),
        fw_motor_force_N=records["motor_force"] * 0.1,
        status=records["status"].copy(),
        host_ns=np.full(n, -1, np.int64) if host_ns is None else np.asarray(host_ns, np.int64),
        lost_before=np.zeros(n, np.int64) if lost_before is None else np.asarray(lost_before),
        bad_before=np.zeros(n, np.int64) if bad_before is None else np.asarray(bad_before),
    )


def estimate_to_si(records: np.ndarray, time_us: np.ndarray) -> EstimateSamples:
    """Convert ``ESTIMATE_DTYPE`` records to SI units (radians for angles)."""
    cdeg = np.pi / 18000.0
    return EstimateSamples(
        time_ns=np.asarray(time_us, np.int64) * 1000,
        g_s_mps2=records["g_s"] * 1e-3,
        a_lpf_mps2=records["a_lpf"] * 1e-3,
        v_mps=records["v"] * 1e-3,
        accel_mps2=records["accel"] * 1e-3,
        roll_rad=records["roll"] * cdeg,
        pitch_rad=records["pitch"] * cdeg,
    )
