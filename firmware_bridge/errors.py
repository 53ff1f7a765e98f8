"""Errors raised by the bridge.

Corrupt bytes inside a stream are never raised: the decoder counts them.
What is raised is a problem the caller must act on::

    BridgeError
    ├── MountError(BridgeError, ValueError)      bad IMU mount string
    ├── PortError(BridgeError, OSError)          port missing, busy, not permitted
    └── RecordingError(BridgeError, ValueError)  a recording cannot be read or written

Messages say what was wrong and what to do; the CLI prints them as one line
and exits with code 2.
"""

from __future__ import annotations


class BridgeError(Exception):
    """Base of every error the bridge raises on purpose."""


class MountError(BridgeError, ValueError):
    """The IMU mount is not a proper rotation written as a signed axis permutation."""


class PortError(BridgeError, OSError):
    """A serial port or socket cannot be opened or used."""


class RecordingError(BridgeError, ValueError):
    """A file cannot be read as a recording or raw capture, or a recording cannot be written."""
