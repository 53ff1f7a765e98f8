"""The whole app live at 1000 samples/s through a pty: CPU, latency, losses, memory over time.

    .venv/bin/python benchmarks/bench_live.py [--minutes 10] [--rate 1000]

The simulator streams a ride in real time into a pseudo-terminal from its own
process (`ebike-viz simulate --pty`, so its work is not counted).  A second
process runs the live pipeline exactly as `ebike-viz live --port PTY
--no-viewer --save X.rrd` does (recording on), with a hook that notes, for
every block handed to the sinks, the delay from the arrival of its oldest
bytes (the reader's receive time) to that logging call.  Printed: CPU of the
live process as % of one core, p50/p99/max latency, samples received vs
sent, lost/bad frames, and resident memory every minute.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

LIVE = r"""
import json, os, resource, sys, threading, time
import numpy as np
from ebike_viz.config import Config
from ebike_viz.pipeline import run_pipeline
from ebike_viz.sinks.rerun_sink import RerunSink
from ebike_viz.sources import LiveSource

port, rrd, rec_dir, seconds = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4])
config = Config()
source = LiveSource(port, record_dir=rec_dir, config=config)
sink = RerunSink(save=rrd, live=True)
latency, rss = [], []
t_start = time.monotonic()
next_rss = [t_start]

def rss_mb():
    return next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmRSS")) / 1024

def on_block(block):
    now = time.monotonic_ns()
    host = block.samples.host_ns
    if len(host) and host.min() >= 0:
        latency.append((now - int(host.min())) / 1e6)
    if time.monotonic() >= next_rss[0]:
        rss.append((round(time.monotonic() - t_start), rss_mb()))
        next_rss[0] += 60

usage0 = resource.getrusage(resource.RUSAGE_SELF)
t0 = time.monotonic()
summary = run_pipeline(source, config=config, sinks=[sink], duration_s=seconds, on_block=on_block)
wall = time.monotonic() - t0
usage1 = resource.getrusage(resource.RUSAGE_SELF)
source.close()
cpu = (usage1.ru_utime - usage0.ru_utime) + (usage1.ru_stime - usage0.ru_stime)
rss.append((round(time.monotonic() - t_start), rss_mb()))
lat = np.array(latency)
print("RESULT " + json.dumps({
    "wall_s": wall, "cpu_s": cpu, "samples": summary.samples, "lost": summary.lost_frames,
    "bad": summary.bad_frames, "p50_ms": float(np.percentile(lat, 50)),
    "p99_ms": float(np.percentile(lat, 99)), "max_ms": float(lat.max()), "blocks": len(lat),
    "rss": rss, "dropped_viewer_blocks": sink.dropped_blocks,
}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--rate", type=int, default=1000)
    args = ap.parse_args()
    ride_s = args.minutes * 60
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        print(f"simulating {ride_s:.0f} s at {args.rate} Hz ...", flush=True)
        sim = subprocess.Popen(
            [sys.executable, "-m", "ebike_viz", "simulate", "--scenario", "commute", "--rate",
             str(args.rate), "--duration", str(ride_s + 5), "--pty", "--assist", "truth"],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
        try:
            device = None
            while device is None:
                line = sim.stdout.readline()
                if not line:
                    raise SystemExit("the simulator stopped before opening its pty")
                match = re.search(r"(/dev/pts/\d+)", line)
                device = match.group(1) if match else None
            print(f"streaming on {device}; running the live pipeline for {ride_s:.0f} s", flush=True)
            proc = subprocess.run(
                [sys.executable, "-c", LIVE, device, str(tmp / "live.rrd"), str(tmp / "rec"),
                 str(ride_s)], capture_output=True, text=True, env=env)
        finally:
            sim.terminate()
            sim.wait(10)
        if "RESULT " not in proc.stdout:
            raise SystemExit(proc.stderr[-2000:])
        import json

        r = json.loads(proc.stdout.split("RESULT ", 1)[1])
        expected = r["wall_s"] * args.rate
        print(f"live pipeline, {r['wall_s']:.0f} s at {args.rate} samples/s:")
        print(f"  CPU {100 * r['cpu_s'] / r['wall_s']:.1f} % of one core (whole process: reader, "
              "recording, decoding, observer, Rerun file)")
        print(f"  latency arrival → logging call: p50 {r['p50_ms']:.1f} ms, p99 {r['p99_ms']:.1f} "
              f"ms, max {r['max_ms']:.1f} ms over {r['blocks']} blocks")
        print(f"  samples {r['samples']} (about {expected:.0f} sent while connected), lost "
              f"{r['lost']}, bad {r['bad']}, viewer blocks dropped {r['dropped_viewer_blocks']}")
        print("  resident memory (s, MB): " + ", ".join(f"{t}: {m:.0f}" for t, m in r["rss"]))


if __name__ == "__main__":
    main()
