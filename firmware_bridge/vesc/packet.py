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
            status, total = self._check(buf, i, n)
            if status == "skip":
                # not a start byte: skip to the next possible one in one step
                j = i + 1
                while j < n and buf[j] not in (SHORT_START, LONG_START):
                    j += 1
                c.skipped_bytes += j - i
                i = j
            elif status == "more":
                # A garbage start byte can announce a length that swallows the packets
                # after it.  If a complete, valid packet starts further on, the
                # candidate was garbage: resync there instead of waiting.
                resync = self._valid_after(buf, i, n)
                if resync is None:
                    break
                c.skipped_bytes += resync - i
                i = resync
            elif status == "ok":
                c.packets += 1
                head = 2 if buf[i] == SHORT_START else 3
                out.append((bytes(buf[i + head:i + total - 3]), self._base + i + total))
                i += total
            else:
                setattr(c, status, getattr(c, status) + 1)
                i += 1
        del buf[:i]
        self._base += i
        return out

    def _check(self, buf: bytearray, i: int, n: int) -> tuple[str, int]:
        """What starts at ``buf[i]``: ("ok", size), "more" (incomplete), "skip" (no start
        byte) or the name of the counter of its damage."""
        start = buf[i]
        if start == SHORT_START:
            head = 2
            if n - i < head:
                return "more", 0
            length = buf[i + 1]
            ok_len = 1 <= length <= self.max_payload
        elif start == LONG_START:
            head = 3
            if n - i < head:
                return "more", 0
            length = (buf[i + 1] << 8) | buf[i + 2]
            ok_len = 255 <= length <= self.max_payload  # shorter ones use the short form
        else:
            return "skip", 0
        if not ok_len:
            return "bad_length", 0
        total = head + length + 3
        if n - i < total:
            return "more", total
        if buf[i + total - 1] != END:
            return "bad_end", 0
        crc = (buf[i + head + length] << 8) | buf[i + head + length + 1]
        if crc16(buf[i + head:i + head + length]) != crc:
            return "bad_crc", 0
        return "ok", total

    def _valid_after(self, buf: bytearray, i: int, n: int) -> int | None:
        for j in range(i + 1, n):
            if buf[j] in (SHORT_START, LONG_START) and self._check(buf, j, n)[0] == "ok":
                return j
        return None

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
