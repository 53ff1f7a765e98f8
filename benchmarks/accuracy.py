"""Accuracy of the estimators against truth: simulated rides and real IMU data.

    .venv/bin/python benchmarks/accuracy.py [--estimators LIST] [--report DIR]

Prints the accuracy table and the targets of issue 10 (point 7) over the
standard data sets of :mod:`ebike_viz.report` (the same code, data and scoring
as ``ebike-viz evaluate --report``, which writes docs/accuracy.md):

* ``paper ride``: simulator scenario ``paper``, 200 Hz, seed 1 (tuning);
* ``commute, faults``: ``recordings/commute-faults.bin`` (dropped frames, bit
  flips, garbage, a reboot, a disconnect), decoded by the bridge (tuning: it
  showed the start-up averaging and the in-motion bias were needed);
* ``paper ride, tilted mount``: scenario ``paper``, seed 2, with the IMU turned
  2° in roll and 3° in pitch on the bike (held out);
* ``dublin, faults``: scenario ``dublin`` (a real ride's profile), 200 Hz,
  seed 7, 0.5 % frames dropped, a reboot and a disconnect (held out);
* ``RepoIMU`` (tuning) and ``BROAD trial 10`` (held out): ``recordings/real/``.

Estimators: ``paper,improved`` plus the AHRS baselines (``madgwick``,
``mahony``, ``fusion``, :mod:`ebike_viz.baselines`) that are installed
(``pip install -e '.[eval]'``).  RMS / max error of roll, pitch (°), yaw rate
(°/s), longitudinal acceleration (m/s²) and assist force (N, eq. 2 with the
limits) where the truth has them; the first 10 s of a ride and 5 s of real
data are skipped.  The real data have no wheel: speed 0, not stale;
``improved`` is given the identity mount there.  ``--report DIR`` also writes
DIR/accuracy.md and its plots (matplotlib).
"""

from __future__ import annotations

import argparse
import time

from ebike_viz.baselines import available_baselines
from ebike_viz.config import Config
from ebike_viz.report import (
    results_table,
    run_datasets,
    standard_datasets,
    targets,
    targets_table,
    write_report,
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--estimators", default=",".join(["paper", "improved",
                                                      *available_baselines()]))
    ap.add_argument("--report", metavar="DIR", help="also write DIR/accuracy.md and plots")
    args = ap.parse_args()
    names = [n.strip() for n in args.estimators.split(",") if n.strip()]
    t0 = time.perf_counter()
    if args.report:
        command = f"python benchmarks/accuracy.py --estimators {','.join(names)} --report DIR"
        md, _, results = write_report(args.report, estimators=names, command=command)
    else:
        results = run_datasets(standard_datasets(), config=Config(), estimators=names)
    print("RMS / max error; rides skip 10 s, real data 5 s\n")
    print(results_table(results))
    print("\n" + targets_table(targets(results)))
    if args.report:
        print(f"\nwrote {md}")
    print(f"\n({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
