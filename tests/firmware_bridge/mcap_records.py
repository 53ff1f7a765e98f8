"""Hand-built MCAP records, for files the ``mcap`` writer would never produce.

Every builder returns the full record (opcode, u64 length, body) so that a
test can drop, repeat, reorder or damage records one by one and join them
into a file with :func:`mcap_file`.  Layouts follow the MCAP specification
(https://mcap.dev/spec): strings and byte arrays are u32-length-prefixed,
maps carry a u32 byte length, integers are little-endian.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterable, Mapping
from pathlib import Path

import lz4.frame
import zstandard
from mcap.opcode import Opcode

MAGIC = b"\x89MCAP0\r\n"
RAW_TOPIC = "/serial/raw"
EVENTS_TOPIC = "/events"


def text(s: str | bytes) -> bytes:
    b = s.encode("utf-8", "surrogatepass") if isinstance(s, str) else s
    return struct.pack("<I", len(b)) + b


def string_map(m: Mapping[str | bytes, str | bytes]) -> bytes:
    body = b"".join(text(k) + text(v) for k, v in m.items())
    return struct.pack("<I", len(body)) + body


def record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


def header(library: str = "hand-built", profile: str = "") -> bytes:
    return record(Opcode.HEADER, text(profile) + text(library))


def schema(schema_id: int, name: str = "ebike_viz.Event", encoding: str = "jsonschema",
           data: bytes = b"{}") -> bytes:
    return record(Opcode.SCHEMA, struct.pack("<H", schema_id) + text(name) + text(encoding)
                  + struct.pack("<I", len(data)) + data)


def channel(channel_id: int, topic: str | bytes, encoding: str = "application/octet-stream",
            schema_id: int = 0, metadata: Mapping[str | bytes, str | bytes] | None = None) -> bytes:
    return record(Opcode.CHANNEL, struct.pack("<HH", channel_id, schema_id) + text(topic)
                  + text(encoding) + string_map(metadata or {}))


def message_head(channel_id: int, sequence: int, log_time: int, publish_time: int) -> bytes:
    return struct.pack("<HIQQ", channel_id, sequence, log_time, publish_time)


def message(channel_id: int, data: bytes, *, sequence: int = 0, log_time: int = 1,
            publish_time: int = 1) -> bytes:
    return record(Opcode.MESSAGE, message_head(channel_id, sequence, log_time, publish_time) + data)


def metadata(name: str | bytes, m: Mapping[str | bytes, str | bytes]) -> bytes:
    return record(Opcode.METADATA, text(name) + string_map(m))


def compress(data: bytes, compression: str) -> bytes:
    if compression == "zstd":
        return zstandard.ZstdCompressor().compress(data)
    if compression == "lz4":
        return lz4.frame.compress(data)
    return data


def chunk_record(compressed: bytes, *, compression: str, uncompressed_size: int,
                 uncompressed_crc: int, start: int = 0, end: int = 0) -> bytes:
    return record(Opcode.CHUNK, struct.pack("<QQQI", start, end, uncompressed_size,
                                            uncompressed_crc)
                  + text(compression) + struct.pack("<Q", len(compressed)) + compressed)


def chunk(records: Iterable[bytes], compression: str = "zstd", *, crc: bool = True) -> bytes:
    inner = b"".join(records)
    return chunk_record(compress(inner, compression), compression=compression,
                        uncompressed_size=len(inner),
                        uncompressed_crc=zlib.crc32(inner) if crc else 0)


def data_end(crc: int = 0) -> bytes:
    return record(Opcode.DATA_END, struct.pack("<I", crc))


def footer() -> bytes:
    return record(Opcode.FOOTER, struct.pack("<QQI", 0, 0, 0))


def mcap_file(records: Iterable[bytes], *, close: bool = True) -> bytes:
    """Magic, the records, and (``close``) DataEnd with the data-section CRC, Footer, magic."""
    data = MAGIC + b"".join(records)
    if not close:
        return data
    return data + data_end(zlib.crc32(data)) + footer() + MAGIC


def zero_bomb(path: Path, uncompressed_bytes: int, *, compression: str = "zstd",
              piece: int = 1 << 20) -> None:
    """A small file whose one chunk holds one /serial/raw message of ``uncompressed_bytes``
    zeros, compressed without ever holding the zeros in memory."""
    head = message_head(1, 0, 1_700_000_000 * 10**9, 5 * 10**9)
    inner_head = struct.pack("<BQ", Opcode.MESSAGE, len(head) + uncompressed_bytes) + head
    total = len(inner_head) + uncompressed_bytes
    crc = zlib.crc32(inner_head)
    zeros = bytes(piece)
    out: list[bytes] = []
    if compression == "zstd":
        comp = zstandard.ZstdCompressor().compressobj(size=total)
        out.append(comp.compress(inner_head))
        left = uncompressed_bytes
        while left:
            n = min(piece, left)
            out.append(comp.compress(zeros[:n]))
            crc = zlib.crc32(zeros[:n], crc)
            left -= n
        out.append(comp.flush())
    else:
        comp = lz4.frame.LZ4FrameCompressor()
        out.append(comp.begin())
        out.append(comp.compress(inner_head))
        left = uncompressed_bytes
        while left:
            n = min(piece, left)
            out.append(comp.compress(zeros[:n]))
            crc = zlib.crc32(zeros[:n], crc)
            left -= n
        out.append(comp.flush())
    compressed = b"".join(out)
    path.write_bytes(mcap_file([
        header(), channel(1, RAW_TOPIC),
        chunk_record(compressed, compression=compression, uncompressed_size=total,
                     uncompressed_crc=crc),
    ]))


def big_message_file(path: Path, n_bytes: int) -> None:
    """An unchunked file with one /serial/raw message of ``n_bytes`` zeros, written in pieces."""
    with open(path, "wb") as f:
        f.write(MAGIC + header() + channel(1, RAW_TOPIC))
        head = message_head(1, 0, 1_700_000_000 * 10**9, 5 * 10**9)
        f.write(struct.pack("<BQ", Opcode.MESSAGE, len(head) + n_bytes) + head)
        left = n_bytes
        zeros = bytes(1 << 20)
        while left:
            n = min(len(zeros), left)
            f.write(zeros[:n])
            left -= n
