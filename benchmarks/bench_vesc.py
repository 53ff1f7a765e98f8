"""VESC polling benchmark: the poll rate a live session reaches and its timing jitter.

A whole live session (``run_live(protocol="vesc")``: reader thread with the
poller, MCAP recording of both directions, decoding, the paper and improved
estimators; no viewer) against the simulated VESC on a pseudo-terminal, for
each link and requested rate.  The emulator paces its reply bytes at 10 bits
per byte for a UART at 115200 baud; "usb" (USB CDC) sends them at once (a pty
has no baud rate of its own).  From the recording: samples per second reached,
the interval between successive samples (host receive times, the sample
times of a polled VESC) and its jitter around the requested period, the
request → reply round trip (``/serial/tx`` → ``/serial/raw``), and timeouts.
Then the same figures for push mode (the controller's clock).

Prints figures only; nothing here asserts on timing.

    .venv/bin/python benchmarks/bench_vesc.py [--seconds 5] [--rates 50,100,200,500,1000]
"""

from __future__ import annotations

import argparse
import tempfile
import threading
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from ebike_viz.app import run_live
from ebike_viz.config import Config
from ebike_viz.sim.vesc import VescEmulator, VescRide, serve_vesc
from firmware_bridge.decoders import make_decoder
from firmware_bridge.recording import RAW_TOPIC, TX_TOPIC


def session(ride: VescRide, *, seconds: float, rate_hz: float, baud: int, push: bool,
            folder: Path) -> dict[str, float]:
    emulator = VescEmulator(ride)
    stop, ready, where = threading.Event(), threading.Event(), []
    thread = threading.Thread(target=serve_vesc, args=(emulator,), daemon=True, kwargs=dict(
        on_ready=lambda p: (where.append(p), ready.set()), stop=stop, line_baud=baud, push=push))
    thread.start()
    ready.wait(5)
    try:
        summary = run_live(port=where[0], protocol="vesc", config=Config(), record_dir=folder,
                           duration_s=seconds, poll_rate_hz=rate_hz)
    finally:
        stop.set()
        thread.join(5)
    assert summary.recording is not None
    tx: list[int] = []
    rx: list[tuple[int, bytes]] = []
    with summary.recording.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if channel.topic == TX_TOPIC:
                tx.append(message.publish_time)
            elif channel.topic == RAW_TOPIC:
                rx.append((message.publish_time, message.data))
    decoder = make_decoder("vesc")
    tel = decoder.feed_chunks([d for _, d in rx], [t for t, _ in rx])
    t = tel.samples.time_ns
    interval_ms = np.diff(t) * 1e-6
    period_ms = 1000.0 / (200.0 if push else rate_hz)
    rx_t = np.array([t for t, _ in rx], np.int64)
    tx_t = np.array(tx, np.int64)
    rtt_ms = np.array([])
    if tx_t.size and rx_t.size:
        nxt = np.searchsorted(rx_t, tx_t)
        ok = nxt < rx_t.size
        rtt_ms = (rx_t[nxt[ok]] - tx_t[ok]) * 1e-6
    span = (t[-1] - t[0]) * 1e-9 if t.size > 1 else 0.0
    return {
        "rate": (t.size - 1) / span if span else 0.0,
        "samples": float(t.size),
        "interval_mean": float(np.mean(interval_ms)) if interval_ms.size else np.nan,
        "jitter_std": float(np.std(interval_ms - period_ms)) if interval_ms.size else np.nan,
        "jitter_p99": float(np.percentile(np.abs(interval_ms - period_ms), 99))
        if interval_ms.size else np.nan,
        "rtt_p50": float(np.median(rtt_ms)) if rtt_ms.size else np.nan,
        "rtt_p99": float(np.percentile(rtt_ms, 99)) if rtt_ms.size else np.nan,
        "timeouts": float(summary.counters.get("reply_timeouts", 0)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--rates", default="50,100,200,500,1000")
    args = ap.parse_args()
    ride = VescRide.simulate("paper", duration_s=args.seconds * 3 + 10)
    rates = [float(r) for r in args.rates.split(",")]
    print(f"{'link':<11} {'asked Hz':>8} {'got Hz':>7} {'interval ms':>11} {'jitter sd ms':>12} "
          f"{'|jitter| p99':>12} {'rtt p50':>8} {'rtt p99':>8} {'timeouts':>8}")
    with tempfile.TemporaryDirectory() as tmp:
        for name, baud in (("usb", 0), ("uart115200", 115200)):
            for rate in rates:
                r = session(ride, seconds=args.seconds, rate_hz=rate, baud=baud, push=False,
                            folder=Path(tmp))
                print(f"{name:<11} {rate:>8.0f} {r['rate']:>7.1f} {r['interval_mean']:>11.2f} "
                      f"{r['jitter_std']:>12.2f} {r['jitter_p99']:>12.2f} {r['rtt_p50']:>8.2f} "
                      f"{r['rtt_p99']:>8.2f} {r['timeouts']:>8.0f}", flush=True)
        r = session(ride, seconds=args.seconds, rate_hz=50, baud=0, push=True, folder=Path(tmp))
        print(f"{'usb push':<11} {200:>8.0f} {r['rate']:>7.1f} {r['interval_mean']:>11.2f} "
              f"{r['jitter_std']:>12.2f} {r['jitter_p99']:>12.2f} {'-':>8} {'-':>8} "
              f"{r['timeouts']:>8.0f}  (controller clock)")


if __name__ == "__main__":
    main()
