"""Import a one-hour, 200 Hz phone log (Sensor Logger zip export) and print time and memory.

The log is generated: the paper ride repeated for an hour, written as a Sensor Logger
Android export (TotalAcceleration, Gyroscope, Location at 1 Hz).  Target: ≤ 10 s, ≤ 500 MB.

    .venv/bin/python benchmarks/bench_import.py
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "ebike_viz" / "importers"))


def main() -> None:
    import synth

    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        ride = synth.simulated("paper", 200, 1, 3600.0)
        src = synth.write_sensor_logger(folder, ride, platform="android", as_zip=True)
        out = folder / "hour.mcap"
        # the child reports its own peak RSS, VmHWM (Linux): ru_maxrss would keep the peak
        # of this process, which it was forked from, across the exec
        child = ("import re, sys; from ebike_viz.cli import main; rc = main(sys.argv[1:]); "
                 "print(re.search(r'VmHWM:\\s+(\\d+)', open('/proc/self/status').read())[1], "
                 "file=sys.stderr); sys.exit(rc)")
        cmd = [sys.executable, "-c", child, "import", str(src), "--out", str(out)]
        t0 = time.perf_counter()
        done = subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              text=True)
        wall = time.perf_counter() - t0
        peak_mb = int(done.stderr.strip().splitlines()[-1]) / 1024  # Linux: kB
        print(f"import of a 1 h 200 Hz Sensor Logger zip ({src.stat().st_size / 1e6:.0f} MB, "
              f"{len(ride.t_s)} samples): {wall:.2f} s wall, peak RSS {peak_mb:.0f} MB, "
              f"recording {out.stat().st_size / 1e6:.1f} MB")


if __name__ == "__main__":
    main()
