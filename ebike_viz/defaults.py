"""Defaults the command line shows and the outputs use, defined once and cheap to import."""

from __future__ import annotations

#: Port of the viewer that ``live`` spawns (Rerun's own default).
DEFAULT_VIEWER_PORT = 9876
