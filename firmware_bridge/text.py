"""Text from the device or a file, made safe to show.

Device names, LOG frames, recording metadata and event text come from
outside: a terminal must not take them as cursor moves or colour codes, and
a table must not grow forged rows from a newline in a device name.
:func:`printable` escapes what a terminal would act on and leaves ordinary
Unicode (accents, CJK, emoji) alone; :func:`scrub` only removes what no
encoder accepts (lone surrogates) and is for text that is stored or passed on.
"""

from __future__ import annotations

import math
import re
from typing import Any

#: Bidirectional overrides and isolates: they reorder what follows on the line.
_BIDI = "\u061c\u200e\u200f\u202a-\u202e\u2066-\u2069"
_UNSAFE = re.compile(f"[\x00-\x1f\x7f-\x9f{_BIDI}\u2028\u2029\ud800-\udfff]")
_SURROGATE = re.compile("[\ud800-\udfff]")


def _escape(match: re.Match[str]) -> str:
    code = ord(match.group())
    return f"\\x{code:02x}" if code <= 0xFF else f"\\u{code:04x}"


def printable(text: str) -> str:
    """``text`` with control characters (C0, DEL, C1, newlines, tabs), bidi controls and
    lone surrogates written as ``\\xNN`` / ``\\uNNNN``; everything else unchanged."""
    return _UNSAFE.sub(_escape, text)


def scrub(text: str) -> str:
    """``text`` with lone surrogates written as ``\\uNNNN`` so that it encodes as UTF-8."""
    return _SURROGATE.sub(_escape, text)


def scrub_value(value: Any, *, depth: int = 0) -> Any:
    """A JSON-like value with every string :func:`scrub`-bed and every non-finite float
    replaced by ``None`` (JSON has no NaN); containers nested deeper than 64 levels
    become their ``repr``-free placeholder ``"..."``."""
    if isinstance(value, str):
        return scrub(value)
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, bool | int) or value is None:
        return value
    if depth >= 64:
        return "..."
    if isinstance(value, dict):
        return {scrub(str(k)): scrub_value(v, depth=depth + 1) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [scrub_value(v, depth=depth + 1) for v in value]
    return scrub(str(value))


__all__ = ["printable", "scrub", "scrub_value"]
