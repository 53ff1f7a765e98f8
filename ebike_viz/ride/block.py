"""A :class:`RideBlock`: everything one pipeline step produced, for every output."""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from ebike_viz.assist import AssistForces
from ebike_viz.estimators.base import Estimates, EstimatorStatus
from firmware_bridge.decoders import DeviceInfo, Series, TimedMessage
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
    """The samples of one step, each estimator's estimates and assist command for each of
    them, the device's own estimates (as received and matched to the samples), text
    messages, link events and the decoder's counters."""

    samples: SensorSamples
    estimates: Mapping[str, Estimates]  # estimator name → one row per sample, in run order
    assist: Mapping[str, AssistForces]  # estimator name → its shadow command, per sample
    firmware_at_samples: EstimateSamples  # the device's estimates per sample, NaN where none
    firmware: EstimateSamples  # the device's estimates as received
    t0_ns: int  # firmware time of the ride's first sample: t_s = (time_ns − t0_ns)/1e9
    logs: tuple[TimedMessage, ...] = ()
    hellos: tuple[TimedMessage, ...] = ()
    events: tuple[RideEvent, ...] = ()
    reboots_ns: tuple[int, ...] = ()  # firmware times where a reboot started a new segment
    series: tuple[Series, ...] = ()  # extra device values
    status: Mapping[str, EstimatorStatus] = field(default_factory=dict)  # at the block's end
    counters: dict[str, int] = field(default_factory=dict)
    device: DeviceInfo | None = None  # what the device last said about itself
    wall_from_mono_ns: int | None = None  # live: host wall-clock ns = host monotonic ns + this

    def __len__(self) -> int:
        return len(self.samples)

    def t_s(self) -> np.ndarray:
        return (self.samples.time_ns - self.t0_ns) * 1e-9

    @property
    def primary(self) -> str | None:
        """The first estimator's name (it drives the dead-reckoned track), None if none run."""
        return next(iter(self.estimates), None)

    def slices(self, slice_ns: int) -> list[RideBlock]:
        """Cut into pieces of at most ``slice_ns`` of ride time (for paced replay).

        Messages, device estimates and series go with the piece their time falls in;
        events and reboots with the first piece.
        """
        t = self.samples.time_ns
        if len(t) < 2 or t[-1] - t[0] <= slice_ns:
            return [self]
        edges = np.arange(t[0], t[-1], slice_ns)[1:]
        cuts = [0, *np.searchsorted(t, edges).tolist(), len(t)]
        out = []
        for i, (lo, hi) in enumerate(itertools.pairwise(cuts)):
            if lo == hi:
                continue
            first = i == 0
            t_lo = -(1 << 62) if first else int(t[lo])
            t_hi = int(t[hi]) if hi < len(t) else (1 << 62)

            def within(time_ns: np.ndarray, t_lo: int = t_lo, t_hi: int = t_hi) -> np.ndarray:
                return (time_ns >= t_lo) & (time_ns < t_hi)

            def messages(items: tuple[TimedMessage, ...], t_lo: int = t_lo, t_hi: int = t_hi
                         ) -> tuple[TimedMessage, ...]:
                return tuple(m for m in items if t_lo <= m.time_us * 1000 < t_hi)

            rows = slice(lo, hi)
            out.append(replace(
                self,
                samples=self.samples.select(rows),
                estimates={k: v.select(rows) for k, v in self.estimates.items()},
                assist={k: v.select(rows) for k, v in self.assist.items()},
                firmware_at_samples=self.firmware_at_samples.select(rows),
                firmware=self.firmware.select(within(self.firmware.time_ns)),
                logs=messages(self.logs), hellos=messages(self.hellos),
                series=tuple(_select_series(s, within(s.time_ns)) for s in self.series),
                events=self.events if first else (),
                reboots_ns=self.reboots_ns if first else (),
            ))
        return out


def _select_series(s: Series, mask: np.ndarray) -> Series:
    return Series(s.name, s.time_ns[mask], {k: v[mask] for k, v in s.columns.items()})
