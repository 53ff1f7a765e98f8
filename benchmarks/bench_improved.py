"""Speed of the improved estimator beside the paper's observer: batch, live chunks, start-up.

    .venv/bin/python benchmarks/bench_improved.py [--hours 1] [--rate 1000]

* batch: one hour at 1 kHz (3.6 M samples) in one ``process`` call, equal and
  jittered steps (the improved estimator's loop is the same for both);
* live: p50/p99 of one 10-sample ``process`` call, 2000 calls;
* start-up: a fresh interpreter that imports the estimator, builds it and
  processes one 10-sample chunk, timed from outside (wall clock of the whole
  process) and inside (import to first result).  For the improved estimator
  with numba's cache cold (an empty ``NUMBA_CACHE_DIR``: it compiles) and warm
  (the same directory again: it loads the compiled code).

Inputs are synthetic (noise around a level ride at 5 m/s).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from ebike_viz.config import Config
from ebike_viz.estimators.improved import ImprovedEstimator
from ebike_viz.estimators.paper import PaperObserver

ROOT = Path(__file__).resolve().parents[1]

STARTUP = """
import time
t0 = time.perf_counter()
import numpy as np
from types import SimpleNamespace
from ebike_viz.config import Config
{import_line}
n = 10
chunk = SimpleNamespace(time_ns=np.arange(1, n + 1, dtype=np.int64) * 5_000_000,
                        segment=np.zeros(n, np.int32), accel_mps2=np.tile([0.0, 0.0, 9.81], (n, 1)),
                        gyro_radps=np.zeros((n, 3)), wheel_speed_mps=np.zeros(n),
                        status=np.zeros(n, np.uint8))
est = {cls}(Config())
est.process(chunk)
print(time.perf_counter() - t0)
"""


def ride(n: int, rate: int, *, jitter: bool, seed: int = 0) -> SimpleNamespace:
    rng = np.random.default_rng(seed)
    period = 1_000_000_000 // rate
    steps = rng.choice([period - 1000, period, period + 1000], n) if jitter else np.full(n, period)
    speed = 5.0 + rng.normal(0, 0.2, n)
    return SimpleNamespace(
        time_ns=np.cumsum(steps).astype(np.int64),
        segment=np.zeros(n, np.int32),
        accel_mps2=np.array([0.3, 0.0, 9.81]) + rng.normal(0, 0.8, (n, 3)),
        gyro_radps=rng.normal(0, 0.05, (n, 3)),
        wheel_speed_mps=speed,
        status=np.zeros(n, np.uint8),
    )


def make(kind: str):
    return ImprovedEstimator(Config()) if kind == "improved" else PaperObserver(Config())


def batch(kind: str, n: int, rate: int, repeat: int) -> None:
    for jitter in (False, True):
        chunk = ride(n, rate, jitter=jitter)
        make(kind).process(ride(10, rate, jitter=jitter))  # compile/load outside the timing
        times = []
        for _ in range(repeat):
            est = make(kind)
            t0 = time.perf_counter()
            out = est.process(chunk)
            times.append(time.perf_counter() - t0)
            del out
        best = min(times)
        label = "jittered steps" if jitter else "equal steps   "
        print(f"  batch, {label}: {n} samples in {best:.2f} s (first run {times[0]:.2f} s) = "
              f"{n / best / 1e6:.2f} M samples/s")


def live(kind: str, rate: int) -> None:
    chunk = ride(20_010, rate, jitter=False)
    est = make(kind)
    lat = []
    for i in range(0, 20_000, 10):
        part = SimpleNamespace(**{k: v[i : i + 10] for k, v in vars(chunk).items()})
        t0 = time.perf_counter()
        est.process(part)
        lat.append(time.perf_counter() - t0)
    lat_us = np.array(lat[10:]) * 1e6
    print(f"  live, 10-sample chunks: p50 {np.percentile(lat_us, 50):.0f} us, "
          f"p99 {np.percentile(lat_us, 99):.0f} us, max {lat_us.max():.0f} us")


def startup(kind: str, env: dict[str, str], label: str, *, repeat: int = 1) -> None:
    if kind == "improved":
        code = STARTUP.format(
            import_line="from ebike_viz.estimators.improved import ImprovedEstimator",
            cls="ImprovedEstimator")
    else:
        code = STARTUP.format(import_line="from ebike_viz.estimators.paper import PaperObserver",
                              cls="PaperObserver")
    walls, inner = [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        done = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, check=True,
                              capture_output=True, text=True)
        walls.append(time.perf_counter() - t0)
        inner.append(float(done.stdout))
    runs = f" (median of {repeat})" if repeat > 1 else ""
    print(f"  start-up, {label}{runs}: {np.median(walls):.2f} s for the process, "
          f"{np.median(inner):.2f} s from the first import to the first result")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--rate", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    n = int(args.hours * 3600 * args.rate)
    for kind in ("improved", "paper"):
        print(f"{kind}:")
        batch(kind, n, args.rate, args.repeat)
        live(kind, args.rate)
        env = dict(os.environ)
        if kind == "improved":
            with tempfile.TemporaryDirectory() as cache:
                env["NUMBA_CACHE_DIR"] = cache
                startup(kind, env, "numba cache cold")
                startup(kind, env, "numba cache warm", repeat=5)
        else:
            startup(kind, env, "no compilation", repeat=5)


if __name__ == "__main__":
    main()
