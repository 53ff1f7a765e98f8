"""Road geometry over distance: heading curvature κ(s) and slope ψ(s), smooth and analytic.

A route is a list of segments.  Over a segment of length L the heading turns by
Δφ with curvature κ = (Δφ/L)·(1 − cos 2πu), u = (s − s₀)/L (zero at both ends,
so κ and κ′ are continuous), and the slope moves from the previous segment's
value to the segment's own over a ramp with the quintic smoothstep
6u⁵ − 15u⁴ + 10u³ (ψ, ψ′ and ψ″ continuous).  Past the last segment the road
goes straight on at the last slope, or, for a repeating route, starts again
(the first segment then ramps from the last segment's slope).  Pure numpy; docs/simulator.md has the math.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TWO_PI = 2.0 * np.pi


@dataclass(frozen=True, slots=True)
class Segment:
    """One stretch of road: length m, heading change rad (+ left), slope at its end rad."""

    length_m: float
    turn_rad: float
    slope_rad: float
    ramp_m: float


@dataclass(frozen=True, slots=True)
class RoadPoint:
    """Road geometry at distances s (arrays): heading rad, curvature 1/m, slope rad."""

    heading_rad: np.ndarray  # φ(s), 0 at the start, + counter-clockwise
    curvature_1pm: np.ndarray  # κ = dφ/ds
    dcurvature_1pm2: np.ndarray  # dκ/ds
    slope_rad: np.ndarray  # ψ(s), + uphill
    dslope_1pm: np.ndarray  # dψ/ds
    d2slope_1pm2: np.ndarray  # d²ψ/ds²


class Route:
    """Evaluate a list of :class:`Segment` at any distances, vectorised."""

    def __init__(self, segments: list[Segment] | tuple[Segment, ...], *, repeat: bool = False) -> None:
        self.repeat = repeat
        if not segments:
            segments = [Segment(1.0, 0.0, 0.0, 1.0)]
        self.segments = tuple(segments)
        lengths = np.array([seg.length_m for seg in self.segments], float)
        self._start = np.concatenate([[0.0], np.cumsum(lengths)[:-1]])
        self._length = lengths
        self._turn = np.array([seg.turn_rad for seg in self.segments], float)
        self._heading0 = np.concatenate([[0.0], np.cumsum(self._turn)[:-1]])
        self._slope_end = np.array([seg.slope_rad for seg in self.segments], float)
        self._slope_start = np.concatenate([[0.0], self._slope_end[:-1]])
        self._slope_start_lap = self._slope_start.copy()  # laps after the first
        self._slope_start_lap[0] = self._slope_end[-1]
        self._ramp = np.minimum([seg.ramp_m for seg in self.segments], lengths)

    @property
    def length_m(self) -> float:
        return float(self._start[-1] + self._length[-1])

    def at(self, s_m: np.ndarray) -> RoadPoint:
        """Geometry at distances ``s_m`` (m, ≥ 0) along the road."""
        s = np.asarray(s_m, float)
        lap = np.zeros(s.shape)
        if self.repeat:
            lap = np.floor(s / self.length_m)
            s = s - lap * self.length_m
        i = np.clip(np.searchsorted(self._start, s, side="right") - 1, 0, len(self.segments) - 1)
        length = self._length[i]
        local = s - self._start[i]
        beyond = local > length  # past the end of the last segment: straight on
        u = np.clip(local / length, 0.0, 1.0)
        k0 = self._turn[i] / length
        cos_u, sin_u = np.cos(TWO_PI * u), np.sin(TWO_PI * u)
        curvature = np.where(beyond, 0.0, k0 * (1.0 - cos_u))
        dcurvature = np.where(beyond, 0.0, k0 * TWO_PI / length * sin_u)
        heading = self._heading0[i] + lap * np.sum(self._turn) + np.where(
            beyond, self._turn[i], k0 * (u * length - length / TWO_PI * sin_u)
        )
        ramp = self._ramp[i]
        r = np.clip(local / ramp, 0.0, 1.0)
        start = np.where(lap > 0, self._slope_start_lap[i], self._slope_start[i])
        delta = self._slope_end[i] - start
        inside = (local >= 0) & (local < ramp)
        slope = start + delta * r**3 * (10.0 - 15.0 * r + 6.0 * r * r)
        dslope = np.where(inside, delta * 30.0 * r * r * (1.0 - r) ** 2 / ramp, 0.0)
        d2slope = np.where(
            inside, delta * 60.0 * r * (1.0 - r) * (1.0 - 2.0 * r) / (ramp * ramp), 0.0
        )
        return RoadPoint(heading, curvature, dcurvature, slope, dslope, d2slope)
