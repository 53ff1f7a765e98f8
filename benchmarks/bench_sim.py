"""Simulator generation speed: samples/s for a one-hour capture, per assist mode.

    .venv/bin/python benchmarks/bench_sim.py [--hours 1] [--rate 200] [--scenario commute]
                                             [--closed-loop-minutes 5] [--out FILE.bin]

The open-loop capture (assist off: physics, sensors, framing, no observer) is
what the bridge's decode benchmark needs; ``--out`` keeps it.  The closed
loops (assist from the true state, and the firmware's observer) re-run
windows of the ride until the motor force is consistent, so they are timed on
a shorter ride and reported per sample.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from ebike_viz.sim import simulate


def bench(scenario: str, *, duration_s: float, rate: int, mode: str) -> tuple[float, int, int]:
    start = time.perf_counter()
    sim = simulate(scenario, duration_s=duration_s, rate_hz=rate, assist_mode=mode, seed=1)
    elapsed = time.perf_counter() - start
    return elapsed, sim.ride.n, len(sim.stream.data)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=1.0)
    parser.add_argument("--rate", type=int, default=200)
    parser.add_argument("--scenario", default="commute")
    parser.add_argument("--closed-loop-minutes", type=float, default=5.0)
    parser.add_argument("--out", type=Path, help="also write the open-loop capture here (.bin)")
    args = parser.parse_args()

    hours = args.hours
    print(f"scenario {args.scenario}, {args.rate} Hz")
    elapsed, n, size = bench(args.scenario, duration_s=hours * 3600, rate=args.rate, mode="off")
    print(f"  assist off       {hours:g} h: {elapsed:6.2f} s, {n / elapsed:10,.0f} samples/s, "
          f"{size / 1e6:6.1f} MB ({size / 1e6 / elapsed:.1f} MB/s)")
    minutes = args.closed_loop_minutes
    for mode in ("truth", "observer"):
        elapsed, n, _ = bench(args.scenario, duration_s=minutes * 60, rate=args.rate, mode=mode)
        print(f"  assist {mode:<9} {minutes:g} min: {elapsed:6.2f} s, {n / elapsed:10,.0f} samples/s "
              f"(1 h ≈ {3600 * args.rate / (n / elapsed):.0f} s)")
    if args.out is not None:
        sim = simulate(args.scenario, duration_s=hours * 3600, rate_hz=args.rate,
                       assist_mode="off", seed=1)
        args.out.write_bytes(sim.stream.data)
        print(f"  wrote {args.out}")


if __name__ == "__main__":
    main()
