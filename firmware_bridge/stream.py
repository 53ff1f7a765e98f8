"""Bytes in, SI telemetry out: the decoder, the clock and the unit conversion together.

:class:`TelemetryStream` is what live sessions and replays both use.  Feed it
the chunks exactly as they were read (each with its host receive time); it
returns a :class:`Telemetry` batch per call.  A frame's host time is the
receive time of the read that delivered its 0x00 delimiter.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from firmware_bridge import messages as msgs
from firmware_bridge.framing import FrameCounters, FrameDecoder, TimedMessage
from firmware_bridge.samples import (
    EstimateSamples,
    Mount,
    SensorSamples,
    estimate_to_si,
    sensor_to_si,
)


@dataclass(frozen=True, slots=True)
class Telemetry:
    """What one ``feed`` produced, in stream order within each kind."""

    samples: SensorSamples
    estimates: EstimateSamples
    hellos: tuple[TimedMessage, ...] = ()
    logs: tuple[TimedMessage, ...] = ()
    reboot_times_ns: tuple[int, ...] = field(default=())

    def __len__(self) -> int:
        return len(self.samples)


@dataclass(slots=True)
class DeviceInfo:
    """What the latest HELLO said about the bike."""

    firmware_version: str = ""
    device_name: str = ""
    sample_rate_hz: int = 0
    wheel_circumference_mm: int = 0
    ticks_per_rev: int = 0
    sends_estimate: bool = False


class TelemetryStream:
    """Stateful byte-stream → SI telemetry converter."""

    def __init__(self, *, mount: Mount | str = "+x,+y,+z") -> None:
        self.mount = mount if isinstance(mount, Mount) else Mount.parse(mount)
        self.decoder = FrameDecoder()
        self.device = DeviceInfo()

    @property
    def counters(self) -> FrameCounters:
        return self.decoder.counters

    def feed(self, data: bytes, host_ns: int = -1) -> Telemetry:
        """Decode one read; every frame it completes gets ``host_ns``."""
        return self.feed_chunks([data], [host_ns])

    def feed_chunks(self, chunks: list[bytes], host_ns: list[int] | np.ndarray) -> Telemetry:
        """Decode several reads at once (replay); host times map back per frame."""
        start = self.decoder.offset
        batch = self.decoder.feed(b"".join(chunks))
        ends = start + np.cumsum([len(c) for c in chunks])
        host = np.asarray(host_ns, np.int64)
        if len(chunks) == 1:
            frame_host = np.full(batch.sensor.shape[0], host[0] if host.size else -1, np.int64)
        else:
            frame_host = host[np.searchsorted(ends, batch.sensor_end, side="right")]
        samples = sensor_to_si(
            batch.sensor, batch.sensor_time_us, batch.sensor_segment,
            mount=self.mount, host_ns=frame_host, lost_before=batch.sensor_lost,
            bad_before=batch.sensor_bad,
        )
        estimates = estimate_to_si(batch.estimate, batch.estimate_time_us)
        hellos = tuple(m for m in batch.others if isinstance(m.message, msgs.Hello))
        logs = tuple(m for m in batch.others if isinstance(m.message, msgs.Log))
        for h in hellos:
            self._note_hello(h.message)
        return Telemetry(
            samples, estimates, hellos, logs,
            tuple(t * 1000 for t in batch.reboot_times_us),
        )

    def flush(self) -> int:
        """End of stream; returns the size of an unterminated last frame (0 if none)."""
        return self.decoder.flush()

    def _note_hello(self, hello: msgs.Hello) -> None:
        self.device = DeviceInfo(
            hello.version_text, hello.device_name, hello.sample_rate_hz,
            hello.wheel_circumference_mm, hello.ticks_per_rev, hello.sends_estimate,
        )
