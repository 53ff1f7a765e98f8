"""VESC packet framing: ``0x02 len payload crc16 0x03`` or ``0x03 len16 payload crc16 0x03``.

The CRC is CRC-16/XMODEM (poly 0x1021, init 0, no reflection, no final xor)
over the payload, big-endian on the wire.  :class:`PacketParser` accepts the
byte stream cut anywhere; on a bad start byte, length, CRC or end byte it
advances one byte and retries, as the firmware does, and counts the damage.
"""

from __future__ import annotations

from dataclasses import dataclass

SHORT_START = 0x02
LONG_START = 0x03
END = 0x03
#: The firmware's largest payload (bytes).
MAX_PAYLOAD = 512


def _table() -> tuple[int, ...]:
    out = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
        out.append(crc & 0xFFFF)
    return tuple(out)


_CRC_TABLE = _table()


def crc16(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/XMODEM of ``data`` (check value of b"123456789": 0x31C3)."""
    crc = 0
    table = _CRC_TABLE
    for b in bytes(data):
        crc = ((crc << 8) & 0xFFFF) ^ table[(crc >> 8) ^ b]
    return crc


def encode_packet(payload: bytes) -> bytes:
    """Frame one payload (1–65535 bytes): short form up to 255 bytes, long form above."""
    n = len(payload)
    if not 1 <= n <= 0xFFFF:
        raise ValueError(f"a VESC payload has 1 to 65535 bytes, not {n}")
    head = bytes((SHORT_START, n)) if n <= 255 else bytes((LONG_START, n >> 8, n & 0xFF))
    return head + payload + crc16(payload).to_bytes(2, "big") + bytes((END,))


@dataclass(slots=True)
class PacketCounters:
    """Running totals of a :class:`PacketParser`."""

    bytes_seen: int = 0
    packets: int = 0
    bad_crc: int = 0
    bad_length: int = 0  # a length of 0, over the limit, or a long packet shorter than 256
    bad_end: int = 0
    skipped_bytes: int = 0  # bytes passed over while resynchronising (not a start byte)


class PacketParser:
    """Incremental parser: ``feed(bytes) -> list[(payload, end_offset)]``.

    ``end_offset`` is the stream offset just past the packet's end byte, so a
    caller can map each packet to the read that completed it.
    """

    def __init__(self, *, max_payload: int = MAX_PAYLOAD) -> None:
        self.max_payload = max_payload
        self.counters = PacketCounters()
        self._buf = bytearray()
        self._base = 0  # stream offset of _buf[0]

    @property
    def pending_bytes(self) -> int:
        return len(self._buf)

    @property
    def offset(self) -> int:
        """Stream offset of the next byte to be fed."""
        return self._base + len(self._buf)

    def feed(self, data: bytes | bytearray | memoryview) -> list[tuple[bytes, int]]:
        c = self.counters
        c.bytes_seen += len(data)
        buf = self._buf
        buf += data
        out: list[tuple[bytes, int]] = []
        i = 0
        n = len(buf)
        while i < n:
            start = buf[i]
            if start == SHORT_START:
                head = 2
                if n - i < head:
                    break
                length = buf[i + 1]
                ok_len = 1 <= length <= self.max_payload
            elif start == LONG_START:
                head = 3
                if n - i < head:
                    break
                length = (buf[i + 1] << 8) | buf[i + 2]
                ok_len = 255 <= length <= self.max_payload  # shorter ones use the short form
            else:
                # skip to the next possible start byte in one step
                j = i + 1
                while j < n and buf[j] not in (SHORT_START, LONG_START):
                    j += 1
                c.skipped_bytes += j - i
                i = j
                continue
            if not ok_len:
                c.bad_length += 1
                i += 1
                continue
            total = head + length + 3
            if n - i < total:
                break
            payload = bytes(buf[i + head:i + head + length])
            crc = (buf[i + head + length] << 8) | buf[i + head + length + 1]
            if buf[i + total - 1] != END:
                c.bad_end += 1
                i += 1
                continue
            if crc16(payload) != crc:
                c.bad_crc += 1
                i += 1
                continue
            c.packets += 1
            out.append((payload, self._base + i + total))
            i += total
        del buf[:i]
        self._base += i
        return out

    def flush(self) -> int:
        """End of stream: drop an unfinished packet; returns its size."""
        size = len(self._buf)
        self._base += size
        self._buf.clear()
        return size


def split_packets(data: bytes) -> tuple[list[bytes], int]:
    """Every packet in ``data`` and the number of bytes that were not part of one."""
    parser = PacketParser(max_payload=0xFFFF)
    payloads = [p for p, _ in parser.feed(data)]
    rest = parser.flush()
    del rest  # an unfinished packet at the end counts as not framed
    return payloads, len(data) - sum(len(encode_packet(p)) for p in payloads)
