"""Observer throughput: a whole ride in one call, and the latency of live 10-sample chunks.

    .venv/bin/python benchmarks/bench_observer.py [--hours 1] [--rate 1000]

Inputs are synthetic (noise around a level ride); the observer does the same
work whatever the values.  Prints samples/s for equal steps and for jittered
steps (the general path), and p50/p99 of a 10-sample process() call.
"""

from __future__ import annotations

import argparse
import time
from types import SimpleNamespace

import numpy as np

from ebike_viz.config import Config
from ebike_viz.estimators.paper import PaperObserver


def ride(n: int, rate: int, *, jitter: bool, seed: int = 0) -> SimpleNamespace:
    rng = np.random.default_rng(seed)
    period = 1_000_000_000 // rate
    steps = rng.choice([period - 1000, period, period + 1000], n) if jitter else np.full(n, period)
    return SimpleNamespace(
        time_ns=np.cumsum(steps).astype(np.int64),
        segment=np.zeros(n, np.int32),
        accel_mps2=np.array([0.3, 0.0, 9.81]) + rng.normal(0, 0.8, (n, 3)),
        gyro_radps=rng.normal(0, 0.05, (n, 3)),
        wheel_speed_mps=5.0 + rng.normal(0, 0.2, n),
        status=np.zeros(n, np.uint8),
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--rate", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    n = int(args.hours * 3600 * args.rate)
    for jitter in (False, True):
        chunk = ride(n, args.rate, jitter=jitter)
        times = []
        for _ in range(args.repeat):
            obs = PaperObserver(Config())
            t0 = time.perf_counter()
            est = obs.process(chunk)
            times.append(time.perf_counter() - t0)
            del est
        best, first = min(times), times[0]
        label = "jittered steps" if jitter else "equal steps   "
        print(f"batch, {label}: {n} samples in {best:.2f} s (first run {first:.2f} s) = "
              f"{n / best / 1e6:.2f} M samples/s")
    chunk = ride(20_010, args.rate, jitter=False)
    obs = PaperObserver(Config())
    lat = []
    for i in range(0, 20_000, 10):
        part = SimpleNamespace(**{k: v[i : i + 10] for k, v in vars(chunk).items()})
        t0 = time.perf_counter()
        obs.process(part)
        lat.append(time.perf_counter() - t0)
    lat_us = np.array(lat[10:]) * 1e6
    print(f"live, 10-sample chunks: p50 {np.percentile(lat_us, 50):.0f} us, "
          f"p99 {np.percentile(lat_us, 99):.0f} us, max {lat_us.max():.0f} us")


if __name__ == "__main__":
    main()
