"""``ebike-viz inspect``: what a recording or raw capture holds, without the observer.

One streamed pass over the file (bounded memory): frame counts per type, bad
and lost frames, the SENSOR time span and measured rate, what the HELLO and
LOG frames said, and how the file ended.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from firmware_bridge import messages as msgs
from firmware_bridge.decoders.ebike_v1 import EbikeV1Decoder
from firmware_bridge.recording import SourceKind, open_source

#: LOG texts kept in the summary (the first ones; the count is always exact).
MAX_LOG_MESSAGES = 1000


@dataclass
class Inspection:
    path: Path
    kind: str
    size_bytes: int
    counters: dict[str, int]
    duration_s: float
    sample_rate_hz: float
    segments: int
    firmware_version: str = ""
    device_name: str = ""
    nominal_rate_hz: int = 0
    sends_estimate: bool = False
    log_messages: list[str] = field(default_factory=list)
    events: list[str] = field(default_factory=list)
    metadata: dict[str, str] = field(default_factory=dict)
    integrity: str = "clean"
    damage: str | None = None
    truncated_tail_bytes: int = 0

    @property
    def problem(self) -> str | None:
        """A one-line reason this input is damaged, or None."""
        if self.counters["frames_seen"] == 0 and not self.truncated_tail_bytes:
            return f"{self.path} holds no telemetry frames: is it a capture of the bike's port?"
        if self.counters["good_frames"] == 0:
            return (f"{self.path} holds no valid frames ({self.counters['bad_frames']} bad): "
                    "check the baud rate and that the device speaks protocol v1")
        if self.kind == SourceKind.RAW.value and self.truncated_tail_bytes:
            return (f"{self.path} ends with a truncated frame ({self.truncated_tail_bytes} bytes "
                    "after the last 0x00, not counted); the frames before it are intact")
        return None

    def as_dict(self) -> dict[str, Any]:
        c = self.counters
        return {
            "path": str(self.path),
            "kind": self.kind,
            "size_bytes": self.size_bytes,
            "sensor": c["sensor"],
            "hello": c["hello"],
            "estimate": c["estimate"],
            "log": c["log"],
            "unknown_type": c["unknown_type"],
            "bad_frames": c["bad_frames"],
            "lost_frames": c["lost_frames"],
            "duration_s": self.duration_s,
            "sample_rate_hz": self.sample_rate_hz,
            "firmware_version": self.firmware_version,
            "device_name": self.device_name,
            "log_messages": self.log_messages,
            "nominal_rate_hz": self.nominal_rate_hz,
            "sends_estimate": self.sends_estimate,
            "bad_by_reason": {k: c[k] for k in
                              ("bad_cobs", "bad_crc", "bad_length", "bad_version", "bad_range")},
            "duplicate_frames": c["duplicate_frames"],
            "reboots": c["reboots"],
            "clock_wraps": c["clock_wraps"],
            "segments": self.segments,
            "bytes": c["bytes_seen"],
            "truncated_tail_bytes": self.truncated_tail_bytes,
            "integrity": self.integrity,
            "damage": self.damage,
            "events": self.events,
            "metadata": self.metadata,
        }

    def to_json(self) -> str:
        return json.dumps(self.as_dict())

    def table(self) -> str:
        d = self.as_dict()
        rows = [
            ("file", f"{d['path']} ({d['kind']}, {d['size_bytes']:,} bytes, {d['integrity']})"),
            ("device", f"{d['device_name'] or '?'} firmware {d['firmware_version'] or '?'}"
             + (f", nominal {d['nominal_rate_hz']} Hz" if d["nominal_rate_hz"] else "")
             + (", sends ESTIMATE" if d["sends_estimate"] else "")),
            ("duration", f"{d['duration_s']:.3f} s of SENSOR samples"),
            ("sample rate", f"{d['sample_rate_hz']:.2f} Hz measured"),
            ("frames", f"sensor {d['sensor']}, estimate {d['estimate']}, hello {d['hello']}, "
                       f"log {d['log']}, unknown type {d['unknown_type']}"),
            ("bad frames", f"{d['bad_frames']}  (" + ", ".join(
                f"{k[4:]} {v}" for k, v in d["bad_by_reason"].items()) + ")"),
            ("lost frames", f"{d['lost_frames']} by sequence gaps, {d['duplicate_frames']} duplicates"),
            ("clock", f"{d['clock_wraps']} wraps, {d['reboots']} reboots "
                      f"({d['segments']} segments)"),
        ]
        if d["truncated_tail_bytes"]:
            rows.append(("tail", f"{d['truncated_tail_bytes']} bytes of a truncated last frame"))
        if d["damage"]:
            rows.append(("damage", d["damage"]))
        for key in ("port", "baud", "start_time_utc", "app_version"):
            if key in d["metadata"]:
                rows.append((key.replace("_", " "), d["metadata"][key]))
        if d["events"]:
            rows.append(("events", f"{len(d['events'])}: " + "; ".join(d["events"][:5])
                         + (" ..." if len(d["events"]) > 5 else "")))
        width = max(len(k) for k, _ in rows)
        lines = [f"{k:<{width}}  {v}" for k, v in rows]
        if d["log_messages"]:
            lines.append(f"{'log':<{width}}  {d['log']} messages:")
            lines += [f"{'':<{width}}    {m}" for m in d["log_messages"][:20]]
            if len(d["log_messages"]) > 20:
                lines.append(f"{'':<{width}}    ... ({len(d['log_messages']) - 20} more)")
        return "\n".join(lines)


def inspect_path(path: str | Path) -> Inspection:
    """Summarise a recording or raw capture.

    Raises :class:`firmware_bridge.errors.RecordingError` if it cannot be read.
    """
    source = open_source(path)
    stream = EbikeV1Decoder()
    first_ns = last_ns = None
    n_samples = 0
    segments: set[int] = set()
    logs: list[str] = []
    events: list[str] = []
    for block in source.iter_blocks():
        tel = stream.feed_chunks(block.data(), block.host_mono_ns())
        s = tel.samples
        if len(s):
            first_ns = int(s.time_ns[0]) if first_ns is None else first_ns
            last_ns = int(s.time_ns[-1])
            n_samples += len(s)
            segments.update(np.unique(s.segment).tolist())
        for m in tel.logs:
            if len(logs) < MAX_LOG_MESSAGES:
                level = _level_name(m.message.level)
                logs.append(f"[{level}] {m.message.text}")
        events += [f"{e.kind} " + ", ".join(f"{k}={v}" for k, v in e.fields.items()
                                            if k != "host_mono_ns") for e in block.events]
    tail = stream.frames.pending_bytes
    counters = stream.counters.as_dict()
    counters["frames_seen"] = stream.counters.frames_seen
    span = (last_ns - first_ns) * 1e-9 if first_ns is not None and last_ns is not None else 0.0
    rate = (n_samples - 1) / span if span > 0 else 0.0
    dev = stream.device
    return Inspection(
        path=source.path, kind=source.kind.value, size_bytes=source.size_bytes,
        counters=counters, duration_s=span, sample_rate_hz=rate, segments=len(segments),
        firmware_version=dev.firmware_version, device_name=dev.device_name,
        nominal_rate_hz=dev.sample_rate_hz, sends_estimate=dev.sends_estimate,
        log_messages=logs, events=events, metadata=dict(source.metadata),
        integrity=source.integrity.value, damage=source.damage, truncated_tail_bytes=tail,
    )


def _level_name(level: int) -> str:
    try:
        return msgs.LogLevel(level).name.lower()
    except ValueError:
        return f"level {level}"

