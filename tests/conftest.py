"""Test-wide setup: rerun-sdk writes to ~/.config/rerun on import, so point it at a temp folder."""

from __future__ import annotations

import os
import tempfile

_HOME = tempfile.mkdtemp(prefix="ebike-viz-tests-")
os.environ["XDG_CONFIG_HOME"] = os.path.join(_HOME, "config")
os.environ["XDG_DATA_HOME"] = os.path.join(_HOME, "data")
os.environ.setdefault("RERUN_LOG_TIME", "0")
