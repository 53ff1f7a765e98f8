"""Dead reckoning: the bike's path from its speed, yaw rate and pitch (pure numpy).

Heading is the integral of the yaw rate, the step along the path is speed × dt,
split into horizontal and climb by the pitch.  A gap or a reboot (dt < 0 or
> 1 s) is not extrapolated across.  World frame: x east, y north, z up, the
ride starting at the origin heading east.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Steps longer than this are gaps: the track does not move across them.
MAX_STEP_S = 1.0


@dataclass(frozen=True, slots=True)
class TrackPoints:
    xyz_m: np.ndarray  # (n, 3) position, world frame
    heading_rad: np.ndarray  # (n,) counter-clockwise from east


@dataclass
class DeadReckoning:
    """The track so far; :meth:`advance` extends it by a block of samples."""

    heading_rad: float = 0.0
    pos_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    last_ns: int | None = None

    def advance(self, time_ns: np.ndarray, speed_mps: np.ndarray, yaw_rate_radps: np.ndarray,
                pitch_rad: np.ndarray) -> TrackPoints:
        t = np.asarray(time_ns, np.int64)
        if t.size == 0:
            return TrackPoints(np.zeros((0, 3)), np.zeros(0))
        prev = self.last_ns if self.last_ns is not None else int(t[0])
        dt = np.diff(t, prepend=prev) * 1e-9
        dt[(dt < 0) | (dt > MAX_STEP_S)] = 0.0
        heading = self.heading_rad + np.cumsum(yaw_rate_radps * dt)
        step = speed_mps * dt
        cp = np.cos(pitch_rad)
        xyz = self.pos_m + np.cumsum(np.column_stack([
            step * cp * np.cos(heading), step * cp * np.sin(heading), step * np.sin(pitch_rad),
        ]), axis=0)
        self.heading_rad, self.pos_m, self.last_ns = float(heading[-1]), xyz[-1].copy(), int(t[-1])
        return TrackPoints(xyz, heading)
