"""A one-line progress bar on stderr, for long replays (the CLI creates it, the pipeline feeds it)."""

from __future__ import annotations

import sys
import time
from typing import TextIO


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
