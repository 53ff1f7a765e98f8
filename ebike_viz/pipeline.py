"""The only module that knows every stage: source → decoder → observer → sinks.

Live and replay run the same loop.  A source yields reads; the
:class:`firmware_bridge.stream.TelemetryStream` decodes them; the
:class:`~ebike_viz.observer.ShadowObserver` estimates (shadow mode: nothing
is ever sent to the bike); each :class:`~ebike_viz.ride.RideBlock` goes to
every sink.  A sink that fails (viewer gone, disk full) is reported once and
dropped; decoding, estimation and the other sinks go on.  Live recordings are
written by the source's reader thread, so they never wait for any of this.
"""

from __future__ import annotations

import itertools
import logging
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, TextIO

import numpy as np

from ebike_viz.config import Config
from ebike_viz.observer import ShadowObserver
from ebike_viz.ride import EstimateAligner, RideBlock, RideEvent
from ebike_viz.sources import Input
from firmware_bridge.samples import EstimateSamples, SensorSamples
from firmware_bridge.stream import Telemetry, TelemetryStream

log = logging.getLogger(__name__)

#: Paced replay hands the sinks a slice about this often (wall clock).
PACE_SLICE_S = 0.05


class Sink(Protocol):
    def write(self, block: RideBlock) -> None: ...
    def close(self) -> None: ...


class PipelineSource(Protocol):
    live: bool
    description: str
    recording_path: Path | None

    def inputs(self) -> Iterator[Input]: ...
    def stop(self) -> None: ...
    @property
    def notes(self) -> list[str]: ...


@dataclass
class Summary:
    """What a run did, for the closing lines and for tests."""

    source: str
    samples: int = 0
    ride_s: float = 0.0
    sample_rate_hz: float = 0.0
    lost_frames: int = 0
    bad_frames: int = 0
    outages: int = 0
    recording: Path | None = None
    outputs: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    counters: dict[str, int] = field(default_factory=dict)
    stopped_by_user: bool = False

    def text(self) -> str:
        lines = [
            f"{self.source}: {self.samples} samples ({self.ride_s:.1f} s of ride"
            + (f" at {self.sample_rate_hz:.0f} Hz" if self.sample_rate_hz else "")
            + f"), {self.lost_frames} lost frames, {self.bad_frames} bad frames, "
            f"{self.outages} outages"
        ]
        if self.recording is not None:
            lines.append(f"recording: {self.recording}")
        lines += [f"wrote {p}" for p in self.outputs]
        lines += [f"note: {n}" for n in self.notes]
        return "\n".join(lines)


class Progress:
    """A one-line progress bar on stderr (a line per 10 % when stderr is not a terminal)."""

    def __init__(self, label: str, *, stream: TextIO | None = None) -> None:
        self.label = label
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self._last = 0.0
        self._decile = -1
        self._done = self._total = 0

    def update(self, done: int, total: int, ride_s: float, *, final: bool = False) -> None:
        if final:  # the end: whatever is left of the file (index, footer) is read too
            done = total = max(self._total, total)
        self._done, self._total = done, total
        frac = done / total if total else 1.0
        pct = int(frac * 100)  # floor: never show 100 % before the end
        now = time.monotonic()
        if self.tty:
            if final or now - self._last > 0.2:
                self._last = now
                bar = "#" * int(frac * 30)
                self.stream.write(f"\r{self.label} [{bar:<30}] {pct:3d}% "
                                  f"{done / 1e6:.1f}/{total / 1e6:.1f} MB, {ride_s:.0f} s of ride")
                if final:
                    self.stream.write("\n")
                self.stream.flush()
        elif int(frac * 10) > self._decile or (final and self._decile < 10):
            self._decile = int(frac * 10)
            self.stream.write(f"{self.label} {pct:3d}% {done / 1e6:.1f}/{total / 1e6:.1f} MB, "
                              f"{ride_s:.0f} s of ride\n")
            self.stream.flush()


class _Guarded:
    """A sink whose failure is reported once and then skipped."""

    def __init__(self, sink: Sink, notes: list[str]) -> None:
        self.sink = sink
        self.notes = notes
        self.alive = True

    def write(self, block: RideBlock) -> None:
        if not self.alive:
            return
        try:
            self.sink.write(block)
        except Exception as exc:  # one broken output must not stop the others
            self._fail("stopped", exc)

    def close(self) -> None:
        try:
            self.sink.close()
        except Exception as exc:
            self._fail("could not finish", exc)

    def _fail(self, what: str, exc: Exception) -> None:
        self.alive = False
        name = getattr(self.sink, "name", type(self.sink).__name__)
        message = f"{name} {what}: {exc}"
        log.error(message)
        self.notes.append(message)


class _Pacer:
    """Hold slices back until their ride time has come (replay at ``speed`` × real time)."""

    def __init__(self, speed: float, stop: threading.Event) -> None:
        self.speed = speed
        self.stop = stop
        self._origin: tuple[float, int] | None = None

    def wait_until(self, time_ns: int) -> None:
        if self._origin is None:
            self._origin = (time.monotonic(), time_ns)
            return
        wall0, t0 = self._origin
        delay = wall0 + (time_ns - t0) * 1e-9 / self.speed - time.monotonic()
        if delay > 0:
            self.stop.wait(delay)


def run_pipeline(
    source: PipelineSource,
    *,
    config: Config,
    sinks: list[Sink],
    speed: float | None = None,
    duration_s: float | None = None,
    progress: Progress | None = None,
    stop: threading.Event | None = None,
    on_block: Callable[[RideBlock], None] | None = None,
) -> Summary:
    """Run ``source`` through decoder and observer into ``sinks``; return the summary.

    ``speed``: replay pacing (1.0 = real time); None runs as fast as possible.
    ``duration_s``: stop a live session after this many seconds.  ``stop``:
    set it (e.g. from a SIGINT handler) to end cleanly; queued data is still
    processed and everything is flushed.
    """
    stop = stop or threading.Event()
    summary = Summary(source.description, recording=getattr(source, "recording_path", None))
    guarded = [_Guarded(s, summary.notes) for s in sinks]
    stream = TelemetryStream(mount=config.imu_mount)
    observer = ShadowObserver(config)
    aligner = EstimateAligner()
    pacer = _Pacer(speed, stop) if speed else None
    state = _RunState()
    started = time.monotonic()

    def emit(tel: Telemetry, events: list[RideEvent], *, flush: bool = False) -> None:
        samples, fw_roll, fw_pitch = aligner.push(tel.samples, tel.estimates, flush=flush)
        if not (len(samples) or len(tel.estimates) or tel.logs or tel.hellos or events
                or tel.reboot_times_ns):
            return
        if state.t0_ns is None and len(samples):
            state.t0_ns = int(samples.time_ns[0])
        block = RideBlock(
            samples=samples,
            shadow=observer.process(samples),
            fw_roll_rad=fw_roll,
            fw_pitch_rad=fw_pitch,
            firmware=tel.estimates,
            t0_ns=state.t0_ns if state.t0_ns is not None else 0,
            logs=tel.logs,
            hellos=tel.hellos,
            events=tuple(events),
            reboots_ns=tel.reboot_times_ns,
            counters=stream.counters.as_dict(),
            wall_from_mono_ns=state.wall_from_mono,
        )
        for part in _slices(block, int(PACE_SLICE_S * speed * 1e9)) if pacer else [block]:
            if pacer and len(part):
                if stop.is_set():
                    break  # a paced replay stops at once, mid-block
                pacer.wait_until(int(part.samples.time_ns[-1]))
            state.note(part)
            for sink in guarded:
                sink.write(part)
            if on_block is not None:
                on_block(part)

    try:
        for inp in source.inputs():
            if inp.chunks and state.wall_from_mono is None:
                first = next((c for c in inp.chunks if c.host_wall_ns >= 0 and c.host_mono_ns >= 0),
                             None)
                if first is not None:
                    state.wall_from_mono = first.host_wall_ns - first.host_mono_ns
            tel = stream.feed_chunks([c.data for c in inp.chunks],
                                     [c.host_mono_ns for c in inp.chunks])
            emit(tel, [RideEvent(e.kind, e.host_mono_ns, e.host_wall_ns, e.text)
                       for e in inp.events])
            if progress is not None and inp.total_bytes:
                progress.update(inp.done_bytes, inp.total_bytes, state.ride_s)
            if stop.is_set() or (duration_s is not None
                                 and time.monotonic() - started >= duration_s):
                summary.stopped_by_user = stop.is_set()
                if not source.live:
                    break  # a file has nothing in flight: stop reading it here
                source.stop()  # a port: what was already read still comes through
    finally:
        tail = stream.flush()
        if tail and not source.live:
            summary.notes.append(
                f"the stream ends with a truncated frame ({tail} bytes after the last 0x00, "
                "dropped); everything before it was processed"
            )
        emit(_empty_telemetry(), [], flush=True)
        for sink in guarded:
            sink.close()
        if progress is not None:
            progress.update(0, 0, state.ride_s, final=True)

    c = stream.counters
    summary.samples = state.samples
    summary.ride_s = state.ride_s
    summary.sample_rate_hz = state.rate_hz()
    summary.lost_frames = c.lost_frames
    summary.bad_frames = c.bad_frames
    summary.outages = getattr(source, "outages", 0)
    summary.counters = c.as_dict()
    summary.notes[:0] = list(source.notes)
    return summary


@dataclass
class _RunState:
    t0_ns: int | None = None
    last_ns: int | None = None
    samples: int = 0
    wall_from_mono: int | None = None

    def note(self, block: RideBlock) -> None:
        n = len(block.samples)
        if n:
            self.samples += n
            self.last_ns = int(block.samples.time_ns[-1])

    @property
    def ride_s(self) -> float:
        if self.t0_ns is None or self.last_ns is None:
            return 0.0
        return (self.last_ns - self.t0_ns) * 1e-9

    def rate_hz(self) -> float:
        return (self.samples - 1) / self.ride_s if self.ride_s > 0 else 0.0


def _empty_telemetry() -> Telemetry:
    return Telemetry(SensorSamples.empty(), EstimateSamples.empty())


def _slices(block: RideBlock, slice_ns: int) -> list[RideBlock]:
    """Cut a block into pieces of at most ``slice_ns`` of ride time (for paced replay)."""
    t = block.samples.time_ns
    if len(t) < 2 or t[-1] - t[0] <= slice_ns:
        return [block]
    edges = np.arange(t[0], t[-1], slice_ns)[1:]
    cuts = [0, *np.searchsorted(t, edges).tolist(), len(t)]
    out = []
    for i, (lo, hi) in enumerate(itertools.pairwise(cuts)):
        if lo == hi:
            continue
        t_lo = int(t[lo])
        t_hi = int(t[hi]) if hi < len(t) else (1 << 62)
        first = i == 0

        def within(time_ns: int, t_lo: int = t_lo, t_hi: int = t_hi, first: bool = first) -> bool:
            return (first or time_ns >= t_lo) and time_ns < t_hi

        fw = block.firmware
        fw_sel = np.array([within(int(x)) for x in fw.time_ns], bool)
        out.append(RideBlock(
            samples=block.samples.select(slice(lo, hi)),
            shadow=block.shadow.select(slice(lo, hi)),
            fw_roll_rad=block.fw_roll_rad[lo:hi],
            fw_pitch_rad=block.fw_pitch_rad[lo:hi],
            firmware=fw.select(fw_sel),
            t0_ns=block.t0_ns,
            logs=tuple(m for m in block.logs if within(m.time_us * 1000)),
            hellos=tuple(m for m in block.hellos if within(m.time_us * 1000)),
            events=block.events if first else (),
            reboots_ns=block.reboots_ns if first else (),
            counters=block.counters,
            wall_from_mono_ns=block.wall_from_mono_ns,
        ))
    return out
