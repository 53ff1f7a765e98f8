"""Text from a device or a file, made safe to print (placeholder until the full escaping lands)."""

from __future__ import annotations


def printable(text: str) -> str:
    """``text`` with control characters and lone surrogates escaped."""
    out = []
    for ch in text:
        code = ord(ch)
        if code < 0x20 or 0x7F <= code < 0xA0 or 0xD800 <= code < 0xE000:
            out.append(f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}")
        else:
            out.append(ch)
    return "".join(out)
