"""Recordings: every live session in MCAP, and one reader for MCAP and raw captures.

File layout (docs/recording.md has the details)::

    magic, Header
    Schema/Channel "/events"           JSON, one message per link event or note
    Channel "/serial/raw"              application/octet-stream, one message per read
    Metadata "ebike-viz.session"       port, baud, app_version, config, start times
    Message ...                        log_time = host wall ns, publish_time = host monotonic ns
    DataEnd, summary, Footer, magic    only after a clean close

The writer is unchunked and flushes (``flush`` + ``os.fsync``) at least every
``flush_interval_s``, so after ``kill -9`` or a power cut the file holds every
record up to the last flush.  The reader never needs the summary: it scans
the data section record by record and stops, keeping everything before it,
at the first record that is cut short or does not parse.

Readers (:func:`open_source`) stream in bounded memory: ``iter_blocks()``
yields :class:`Block` objects of about ``block_bytes`` of file each.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import io
import json
import logging
import os
import struct
import threading
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Header, Metadata
from mcap.records import Message as McapMessage
from mcap.stream_reader import breakup_chunk
from mcap.writer import CompressionType, IndexType, Writer

from firmware_bridge.chunks import RawChunk
from firmware_bridge.errors import RecordingError
from firmware_bridge.framing import MAX_ENCODED, MIN_ENCODED

log = logging.getLogger(__name__)

MCAP_MAGIC = b"\x89MCAP0\r\n"
RAW_TOPIC = "/serial/raw"
RAW_ENCODING = "application/octet-stream"
EVENTS_TOPIC = "/events"
EVENTS_ENCODING = "json"
EVENTS_SCHEMA_NAME = "ebike_viz.Event"
EVENTS_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "ebike-viz event (link_up, link_down, note, ...)",
    "type": "object",
    "properties": {"kind": {"type": "string"}},
    "required": ["kind"],
}
METADATA_NAME = "ebike-viz.session"
PROFILE = ""  # no MCAP profile: raw bytes and JSON only
FORMAT = "ebike-viz-recording/1"

#: Default flush + fsync period of the writer (the guarantee is "at least once a second").
FLUSH_INTERVAL_S = 0.5
#: File bytes per :class:`Block` when reading.
BLOCK_BYTES = 2 << 20
#: A record claiming more than this is damage, not data (ours are a few kB).
MAX_RECORD_BYTES = 64 << 20
#: How much of a non-MCAP file is examined to decide whether it is a raw capture.
SNIFF_BYTES = 64 << 10

_RECORD_HEAD = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel_id, sequence, log_time, publish_time
_FOOTER_SIZE = _RECORD_HEAD.size + 20  # opcode+length, then summary_start, offset_start, crc
_VALID_OPCODES = frozenset(int(op) for op in Opcode)

#: Magic numbers of files people pick by mistake, so the error can name them.
_FOREIGN_MAGICS: tuple[tuple[bytes, str], ...] = (
    (b"\x89PNG", "PNG image"),
    (b"\xff\xd8\xff", "JPEG image"),
    (b"GIF8", "GIF image"),
    (b"%PDF", "PDF document"),
    (b"PK\x03\x04", "ZIP archive"),
    (b"\x1f\x8b", "gzip file"),
    (b"\x28\xb5\x2f\xfd", "zstd file"),
    (b"\x7fELF", "program (ELF)"),
    (b"RRF", "Rerun recording (.rrd)"),
    (b"SQLite format 3\0", "SQLite database"),
    (b"ULog\x01\x12\x35", "PX4 ULog"),
)


def app_version() -> str:
    try:
        return importlib_metadata.version("ebike-viz")
    except importlib_metadata.PackageNotFoundError:
        return "0+unknown"


# -- writing --------------------------------------------------------------------------------


class RecordingWriter:
    """Thread-safe, crash-safe MCAP writer for one live session.

    ``metadata`` should hold ``port``, ``baud``, ``app_version`` and
    ``config`` (the configuration text); the writer adds ``format``,
    ``start_wall_ns``, ``start_mono_ns`` and ``start_time_utc``.  Values are
    strings (others are converted with ``str``).

    The file is created exclusively: an existing file is never overwritten.
    A background thread flushes and fsyncs every ``flush_interval_s`` when
    something new was written; the fsync runs outside the write lock, so a
    slow disk does not hold up the reader thread.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        metadata: Mapping[str, object],
        flush_interval_s: float = FLUSH_INTERVAL_S,
    ) -> None:
        self.path = Path(path)
        self.flush_interval_s = flush_interval_s
        try:
            self._file = open(self.path, "xb")  # noqa: SIM115 (closed in close())
        except FileExistsError:
            raise RecordingError(
                f"{self.path} already exists: recordings are never overwritten, pick another name"
            ) from None
        except FileNotFoundError:
            raise RecordingError(
                f"folder {self.path.parent} does not exist: create it or choose another folder"
            ) from None
        except PermissionError:
            raise RecordingError(
                f"permission denied creating {self.path}: choose a folder you can write to"
            ) from None
        except OSError as exc:
            raise RecordingError(f"cannot create {self.path}: {exc.strerror or exc}") from None
        self._fileno = self._file.fileno()
        self._lock = threading.Lock()  # guards the MCAP writer and the file object
        self._sync_lock = threading.Lock()  # one fsync at a time; close waits for it
        self._closed = False
        self._dirty = False
        self.raw_messages = 0
        self.raw_bytes = 0
        self.events = 0
        self.start_mono_ns = time.monotonic_ns()
        self.start_wall_ns = time.time_ns()
        meta = {str(k): str(v) for k, v in metadata.items()}
        meta.setdefault("app_version", app_version())
        meta.update(
            format=FORMAT,
            start_wall_ns=str(self.start_wall_ns),
            start_mono_ns=str(self.start_mono_ns),
            start_time_utc=_iso_utc(self.start_wall_ns),
        )
        self.metadata = meta
        try:
            self._start_file(meta)
        except OSError as exc:
            self._file.close()
            raise RecordingError(f"cannot write {self.path}: {exc.strerror or exc}") from None
        self._dirty = True
        self.flush()
        self._stop_flusher = threading.Event()
        self._flusher = threading.Thread(
            target=self._flush_loop, name=f"recording-flush {self.path.name}", daemon=True
        )
        self._flusher.start()

    def _start_file(self, meta: dict[str, str]) -> None:
        # Unchunked and uncompressed: every record reaches the file as soon as it is
        # flushed, and a cut file is readable up to the cut (chunks would lose up to
        # a whole chunk, and the chunk index lives in the summary).
        self._mcap = Writer(
            self._file,
            compression=CompressionType.NONE,
            use_chunking=False,
            index_types=IndexType.ALL,
        )
        self._mcap.start(profile=PROFILE, library=f"ebike-viz {meta['app_version']}")
        schema_id = self._mcap.register_schema(
            EVENTS_SCHEMA_NAME, "jsonschema", json.dumps(EVENTS_SCHEMA).encode()
        )
        self._events_channel = self._mcap.register_channel(EVENTS_TOPIC, EVENTS_ENCODING, schema_id)
        self._raw_channel = self._mcap.register_channel(
            RAW_TOPIC,
            RAW_ENCODING,
            0,
            {
                "content": "bike telemetry wire protocol v1 byte stream, one message per read",
                "log_time": "host wall clock at the read, ns since the Unix epoch",
                "publish_time": "host monotonic clock at the read, ns (time.monotonic_ns)",
            },
        )
        # Last, because without chunking mcap's writer holds schema and channel records
        # in memory until the next metadata or message record pushes them out.
        self._mcap.add_metadata(METADATA_NAME, meta)

    def write_raw(self, host_mono_ns: int, host_wall_ns: int, data: bytes) -> None:
        """One read, bytes exactly as returned, with the host clocks of the read."""
        with self._lock:
            self._check_open()
            self._mcap.add_message(
                self._raw_channel,
                log_time=host_wall_ns,
                publish_time=host_mono_ns,
                data=bytes(data),
                sequence=self.raw_messages & 0xFFFFFFFF,
            )
            self.raw_messages += 1
            self.raw_bytes += len(data)
            self._dirty = True

    def write_event(
        self, host_wall_ns: int, kind: str, *, host_mono_ns: int | None = None, **fields: Any
    ) -> None:
        """One event as JSON ``{"kind": kind, **fields}``; ``publish_time`` = host monotonic ns."""
        mono = time.monotonic_ns() if host_mono_ns is None else host_mono_ns
        payload = json.dumps({"kind": str(kind), **fields}, default=str).encode()
        with self._lock:
            self._check_open()
            self._mcap.add_message(
                self._events_channel,
                log_time=host_wall_ns,
                publish_time=mono,
                data=payload,
                sequence=self.events & 0xFFFFFFFF,
            )
            self.events += 1
            self._dirty = True

    def note(self, text: str, **fields: Any) -> None:
        """Convenience: a ``note`` event stamped now."""
        self.write_event(time.time_ns(), "note", text=text, **fields)

    def flush(self) -> None:
        """Push everything written so far to the disk (flush + fsync) now."""
        with self._sync_lock:
            with self._lock:
                if self._closed:
                    return
                self._file.flush()
                self._dirty = False
            os.fsync(self._fileno)

    def close(self) -> None:
        """Write the summary and footer, fsync and close; safe to call twice."""
        flusher = getattr(self, "_flusher", None)
        if flusher is not None:
            self._stop_flusher.set()
            if flusher is not threading.current_thread():
                flusher.join()
        with self._sync_lock, self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._mcap.finish()
                self._file.flush()
                os.fsync(self._fileno)
            finally:
                self._file.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _check_open(self) -> None:
        if self._closed:
            raise RecordingError(f"recording {self.path} is closed")

    def _flush_loop(self) -> None:
        while not self._stop_flusher.wait(self.flush_interval_s):
            if not self._dirty:
                continue
            try:
                self.flush()
            except OSError as exc:  # disk trouble: say so, keep trying
                log.error("flushing %s failed: %s", self.path, exc)


def default_recording_path(
    folder: str | os.PathLike[str], *, prefix: str = "ride", now: dt.datetime | None = None
) -> Path:
    """``folder/ride-YYYYmmdd-HHMMSS.mcap`` (local time), with ``-2``, ``-3``… if taken."""
    stamp = (now or dt.datetime.now()).strftime("%Y%m%d-%H%M%S")
    base = Path(folder) / f"{prefix}-{stamp}"
    candidate = base.with_suffix(".mcap")
    n = 2
    while candidate.exists():
        candidate = base.with_name(f"{base.name}-{n}.mcap")
        n += 1
    return candidate


def create_recording(
    folder: str | os.PathLike[str],
    *,
    metadata: Mapping[str, object],
    prefix: str = "ride",
    now: dt.datetime | None = None,
    flush_interval_s: float = FLUSH_INTERVAL_S,
) -> RecordingWriter:
    """A new :class:`RecordingWriter` under the default name; never overwrites, even racing."""
    for _ in range(1000):
        path = default_recording_path(folder, prefix=prefix, now=now)
        try:
            return RecordingWriter(path, metadata=metadata, flush_interval_s=flush_interval_s)
        except RecordingError:
            if not path.exists():
                raise
            # another session took the name between the check and the create: next one
    raise RecordingError(f"cannot find a free recording name in {folder}")


# -- reading --------------------------------------------------------------------------------


class SourceKind(StrEnum):
    MCAP = "mcap"  # this module's recordings (or any MCAP with a /serial/raw channel)
    RAW = "raw"  # raw capture: the bytes off the port, nothing added


class Integrity(StrEnum):
    """How a file ended."""

    CLEAN = "clean"  # closed properly: summary and footer present
    UNFINISHED = "unfinished"  # no summary/footer (killed, power cut): read by linear scan
    TRUNCATED = "truncated"  # the last record is cut short; it was dropped
    DAMAGED = "damaged"  # bytes that are no MCAP record (e.g. zeros after a power cut); scan stopped there


@dataclass(frozen=True, slots=True)
class RecordedEvent:
    """One event from the recording's events channel."""

    host_wall_ns: int
    host_mono_ns: int
    kind: str
    fields: dict[str, Any]


@dataclass(frozen=True, slots=True)
class Block:
    """A stretch of a file: its reads in order and the events among them.

    ``end_offset / Source.size_bytes`` is the progress of a replay.
    """

    chunks: list[RawChunk]
    events: list[RecordedEvent]
    start_offset: int
    end_offset: int

    @property
    def n_bytes(self) -> int:
        """Raw stream bytes in this block."""
        return sum(len(c.data) for c in self.chunks)

    def data(self) -> list[bytes]:
        return [c.data for c in self.chunks]

    def host_mono_ns(self) -> np.ndarray:
        return np.fromiter((c.host_mono_ns for c in self.chunks), np.int64, len(self.chunks))

    def host_wall_ns(self) -> np.ndarray:
        return np.fromiter((c.host_wall_ns for c in self.chunks), np.int64, len(self.chunks))


@dataclass
class Source:
    """A recording or raw capture opened for replay (see :func:`open_source`).

    ``integrity`` is known for certain once ``iter_blocks()`` has run to the
    end; before that an unclosed MCAP file shows ``UNFINISHED`` and
    ``TRUNCATED``/``DAMAGED`` appear only when the scan reaches the damage.
    """

    path: Path
    kind: SourceKind
    size_bytes: int
    metadata: dict[str, str] = field(default_factory=dict)
    closed_cleanly: bool = True
    integrity: Integrity = Integrity.CLEAN
    damage: str | None = None  # what the scan found at the end, in words
    damage_offset: int | None = None  # file offset where the readable data ends
    other_metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    library: str = ""
    block_bytes: int = BLOCK_BYTES

    @property
    def recovered(self) -> bool:
        """The file was not closed cleanly; what it holds was recovered by a linear scan."""
        return self.kind is SourceKind.MCAP and not self.closed_cleanly

    def iter_blocks(self) -> Iterator[Block]:
        if self.kind is SourceKind.RAW:
            return self._raw_blocks()
        return self._mcap_blocks()

    def chunks(self) -> Iterator[RawChunk]:
        """Every read in order (convenience over ``iter_blocks``)."""
        for block in self.iter_blocks():
            yield from block.chunks

    def events(self) -> list[RecordedEvent]:
        """All events (one pass over the file)."""
        return [e for block in self.iter_blocks() for e in block.events]

    def raw_bytes(self) -> bytes:
        """The whole byte stream at once (for tests and small files)."""
        return b"".join(c.data for c in self.chunks())

    # -- raw captures -------------------------------------------------------------------

    def _raw_blocks(self) -> Iterator[Block]:
        with _open_for_reading(self.path) as f:
            offset = 0
            while data := f.read(self.block_bytes):
                yield Block([RawChunk(-1, -1, data)], [], offset, offset + len(data))
                offset += len(data)

    # -- MCAP ------------------------------------------------------------------------------

    def _mcap_blocks(self) -> Iterator[Block]:
        state = _ScanState()
        start = len(MCAP_MAGIC)
        scanner = _RecordScanner(self.path, self.size_bytes, self.block_bytes)
        damage: tuple[Integrity, str] | None = None
        for offset, opcode, body in scanner:
            if opcode in (Opcode.DATA_END, Opcode.FOOTER):
                break
            try:
                self._take(opcode, body, state)
            except (McapError, RecordingError, ValueError, struct.error) as exc:
                damage = (Integrity.DAMAGED, f"unreadable record at byte {offset} ({exc}); kept everything before it")
                break
            if scanner.position - start >= self.block_bytes:
                yield Block(state.chunks, state.events, start, scanner.position)
                state.chunks, state.events, start = [], [], scanner.position
        end = scanner.position if damage is None else offset
        if state.chunks or state.events:
            yield Block(state.chunks, state.events, start, end)
        damage = damage or scanner.damage
        if damage is not None:
            self.integrity, self.damage = damage
            self.damage_offset = end
            log.info("%s: %s", self.path, self.damage)  # the caller tells the user (Source.damage)

    def _take(self, opcode: int, body: bytes, state: _ScanState) -> None:
        """Add one record's content to ``state``."""
        if opcode == Opcode.MESSAGE:
            channel_id, _seq, log_time, publish_time = _MESSAGE_HEAD.unpack_from(body)
            if channel_id in state.raw_channels:
                state.chunks.append(RawChunk(publish_time, log_time, body[_MESSAGE_HEAD.size :]))
            elif channel_id in state.event_channels:
                state.events.append(_decode_event(log_time, publish_time, body[_MESSAGE_HEAD.size :]))
        elif opcode == Opcode.CHANNEL:
            self._note_channel(_parse(Channel, body), state)
        elif opcode == Opcode.METADATA:
            self._note_metadata(_parse(Metadata, body))
        elif opcode == Opcode.CHUNK:
            # Not written by this module; other MCAP tools (e.g. `mcap convert`) chunk.
            for record in breakup_chunk(_parse(Chunk, body)):
                if isinstance(record, Channel):
                    self._note_channel(record, state)
                elif isinstance(record, McapMessage):
                    if record.channel_id in state.raw_channels:
                        state.chunks.append(RawChunk(record.publish_time, record.log_time, record.data))
                    elif record.channel_id in state.event_channels:
                        state.events.append(
                            _decode_event(record.log_time, record.publish_time, record.data)
                        )

    @staticmethod
    def _note_channel(channel: Channel, state: _ScanState) -> None:
        if channel.topic == RAW_TOPIC:
            state.raw_channels.add(channel.id)
        elif channel.topic == EVENTS_TOPIC and channel.message_encoding == EVENTS_ENCODING:
            state.event_channels.add(channel.id)

    def _note_metadata(self, record: Metadata) -> None:
        if record.name == METADATA_NAME:
            self.metadata.update(record.metadata)
        else:
            self.other_metadata[record.name] = dict(record.metadata)


@dataclass
class _ScanState:
    raw_channels: set[int] = field(default_factory=set)
    event_channels: set[int] = field(default_factory=set)
    chunks: list[RawChunk] = field(default_factory=list)
    events: list[RecordedEvent] = field(default_factory=list)


def open_source(path: str | os.PathLike[str], *, block_bytes: int = BLOCK_BYTES) -> Source:
    """Open a recording (``.mcap``) or a raw capture (``.bin``, or any plain byte stream).

    Raises :class:`RecordingError` with a one-line message for a missing or
    unreadable path, an empty file, and a file that is neither MCAP nor
    looks like the bike's byte stream (a PNG, only zeros, no frame
    delimiters).  A cut or unclosed MCAP file is not an error: it is read up
    to the damage and flagged (:attr:`Source.integrity`).
    """
    p = Path(path)
    with _open_for_reading(p) as f:
        size = os.fstat(f.fileno()).st_size
        head = f.read(SNIFF_BYTES)
        if not head:
            raise RecordingError(f"{p} is empty (0 bytes): nothing was recorded in it, pick another file")
        if head.startswith(MCAP_MAGIC):
            return _open_mcap(p, f, size, block_bytes)
        if len(head) < len(MCAP_MAGIC) and MCAP_MAGIC.startswith(head):
            raise RecordingError(
                f"{p} is an MCAP recording cut after {len(head)} bytes, before any data: nothing to replay"
            )
        for magic, name in _FOREIGN_MAGICS:
            if head.startswith(magic):
                raise RecordingError(
                    f"{p} is a {name}, not a recording: pass an .mcap recording or a .bin raw capture"
                )
        _check_raw_capture(p, f, head, size)
    return Source(p, SourceKind.RAW, size, block_bytes=block_bytes)


def _open_mcap(p: Path, f: io.BufferedReader, size: int, block_bytes: int) -> Source:
    source = Source(p, SourceKind.MCAP, size, block_bytes=block_bytes)
    source.closed_cleanly = _has_footer(f, size)
    source.integrity = Integrity.CLEAN if source.closed_cleanly else Integrity.UNFINISHED
    # Header and session metadata come first; read them without scanning the whole file.
    scanner = _RecordScanner(p, size, 1 << 16)
    for _offset, opcode, body in scanner:
        try:
            if opcode == Opcode.HEADER:
                source.library = _parse(Header, body).library
            elif opcode == Opcode.METADATA:
                source._note_metadata(_parse(Metadata, body))
        except (McapError, RecordingError, ValueError, struct.error):
            break  # the full scan in iter_blocks() reports the damage
        if opcode in (Opcode.MESSAGE, Opcode.CHUNK, Opcode.DATA_END, Opcode.FOOTER):
            break
        if scanner.position > 1 << 20:
            break
    return source


def _has_footer(f: io.BufferedReader, size: int) -> bool:
    if size < 2 * len(MCAP_MAGIC) + _FOOTER_SIZE:
        return False
    f.seek(size - len(MCAP_MAGIC) - _FOOTER_SIZE)
    tail = f.read(_FOOTER_SIZE + len(MCAP_MAGIC))
    opcode, length = _RECORD_HEAD.unpack_from(tail)
    return opcode == Opcode.FOOTER and length == 20 and tail.endswith(MCAP_MAGIC)


def _check_raw_capture(p: Path, f: io.BufferedReader, head: bytes, size: int) -> None:
    """Reject files that cannot be the bike's byte stream (see :func:`open_source`)."""
    window = head
    if not any(window):
        f.seek(0)
        while block := f.read(1 << 20):
            if any(block):
                nz = next(i for i, b in enumerate(block) if b)
                window = block[nz:][:SNIFF_BYTES]
                break
        else:
            raise RecordingError(
                f"{p} contains only zero bytes ({size} bytes): it is not a recording or raw capture "
                "(a disk or copy failure?)"
            )
    arr = np.frombuffer(window, np.uint8)
    zeros = np.flatnonzero(arr == 0)
    if zeros.size:
        runs = np.diff(np.concatenate([[-1], zeros])) - 1
        if np.any((runs >= MIN_ENCODED) & (runs <= MAX_ENCODED)):
            return
    raise RecordingError(
        f"{p} is not a recording: no frame-shaped bytes (runs of {MIN_ENCODED}-{MAX_ENCODED} "
        "non-zero bytes between 0x00 delimiters) in its first "
        f"{len(window) // 1024 or len(window)} {'KiB' if len(window) >= 1024 else 'bytes'}; "
        "pass an .mcap recording or a .bin raw capture of the serial port"
    )


@contextlib.contextmanager
def _open_for_reading(p: Path) -> Iterator[io.BufferedReader]:
    try:
        f = open(p, "rb")  # noqa: SIM115 (closed below)
    except FileNotFoundError:
        raise RecordingError(f"no such file: {p}") from None
    except IsADirectoryError:
        raise RecordingError(f"{p} is a folder, not a file: pass an .mcap recording or a .bin capture") from None
    except PermissionError:
        raise RecordingError(f"permission denied reading {p}: check the file's permissions") from None
    except OSError as exc:
        raise RecordingError(f"cannot read {p}: {exc.strerror or exc}") from None
    with f:
        yield f


class _RecordScanner:
    """Linear scan of MCAP records after the magic: yields ``(offset, opcode, body)``.

    Reads the file in pieces of ``read_bytes``; memory stays at one piece
    plus one record.  Stops at the end of the file, at a record cut short or
    at bytes that are no record, and says which in ``damage``.
    ``position`` is the offset just after the last good record.
    """

    def __init__(self, path: Path, size: int, read_bytes: int) -> None:
        self.path = path
        self.size = size
        self.read_bytes = max(read_bytes, 1 << 12)
        self.position = len(MCAP_MAGIC)
        self.damage: tuple[Integrity, str] | None = None

    def __iter__(self) -> Iterator[tuple[int, int, bytes]]:
        with _open_for_reading(self.path) as f:
            f.seek(self.position)
            buf = b""
            pos = 0  # index in buf of the next record
            head = _RECORD_HEAD.size
            while True:
                if len(buf) - pos < head:
                    buf = buf[pos:] + f.read(self.read_bytes)
                    pos = 0
                    if len(buf) < head:
                        if buf:
                            self._cut(len(buf))
                        return
                opcode, length = _RECORD_HEAD.unpack_from(buf, pos)
                if (opcode not in _VALID_OPCODES and opcode < 0x80) or length > MAX_RECORD_BYTES:
                    self.damage = (
                        Integrity.DAMAGED,
                        f"no valid MCAP record at byte {self.position} (opcode 0x{opcode:02x}, "
                        f"length {length}); kept everything before it",
                    )
                    return
                end = pos + head + length
                if end > len(buf):
                    buf = buf[pos:] + f.read(max(self.read_bytes, head + length - (len(buf) - pos)))
                    pos = 0
                    end = head + length
                    if end > len(buf):
                        self._cut(len(buf))
                        return
                body = buf[pos + head : end]
                offset = self.position
                pos = end
                self.position += head + length
                if opcode == Opcode.MESSAGE and length < _MESSAGE_HEAD.size:
                    self.damage = (Integrity.DAMAGED, f"malformed message record at byte {offset}")
                    return
                yield offset, opcode, body

    def _cut(self, n_left: int) -> None:
        self.damage = (
            Integrity.TRUNCATED,
            f"file ends inside a record at byte {self.position} ({n_left} bytes of it dropped)",
        )


def _parse(record_type: Any, body: bytes) -> Any:
    """Parse one record body with the mcap library's own reader."""
    try:
        return record_type.read(ReadDataStream(io.BytesIO(body)))
    except EndOfFile:
        raise RecordingError(f"{record_type.__name__} record is too short") from None


def _decode_event(log_time: int, publish_time: int, data: bytes) -> RecordedEvent:
    try:
        obj = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError):
        obj = {"kind": "unreadable", "data": data.hex()}
    if not isinstance(obj, dict):
        obj = {"kind": "unreadable", "value": obj}
    kind = str(obj.pop("kind", ""))
    return RecordedEvent(log_time, publish_time, kind, obj)


def _iso_utc(wall_ns: int) -> str:
    return dt.datetime.fromtimestamp(wall_ns / 1e9, dt.UTC).isoformat(timespec="milliseconds")


__all__ = [
    "EVENTS_TOPIC",
    "FLUSH_INTERVAL_S",
    "METADATA_NAME",
    "RAW_TOPIC",
    "Block",
    "Integrity",
    "RecordedEvent",
    "RecordingWriter",
    "Source",
    "SourceKind",
    "create_recording",
    "default_recording_path",
    "open_source",
]
