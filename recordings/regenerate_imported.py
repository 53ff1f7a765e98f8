"""Regenerate the imported example ride: a synthetic GoPro export and its import.

    .venv/bin/python recordings/regenerate_imported.py

writes ``recordings/imported-gopro/`` (the ACCL, GYRO and GPS5 CSVs a GPMF extractor
would write for the simulated paper ride, 200 Hz, camera turned by a known rotation) and
``recordings/imported-gopro.mcap`` (``ebike-viz import`` of them).  No real GoPro file
went into it (recordings/README.md).
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests" / "ebike_viz" / "importers"))


def main() -> None:
    import synth

    from ebike_viz.cli import main as cli

    folder = HERE / "imported-gopro"
    ride = synth.simulated("paper", 200, 1)
    files = synth.write_gopro(folder, ride, seed=0, stem="GX010001")
    out = HERE / "imported-gopro.mcap"
    sys.exit(cli(["import", *map(str, files), "--out", str(out), "--force"]))


if __name__ == "__main__":
    main()
