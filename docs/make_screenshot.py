"""Regenerate docs/screenshot.png: the viewer showing a shipped ride, rendered headless.

    apt-get install -y mesa-vulkan-drivers      # once: a software Vulkan renderer
    .venv/bin/python docs/make_screenshot.py [--rrd FILE.rrd] [--at SECONDS]

Without --rrd it first replays recordings/paper.mcap into a temporary .rrd.
The viewer runs headless on 127.0.0.1 (`rerun --headless --renderer vulkan`)
and is driven with rerun.experimental.ViewerClient.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            return
        except OSError:
            time.sleep(0.05)
    raise SystemExit(f"the headless viewer did not listen on port {port}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rrd", type=Path, help="recording to show (default: replay recordings/paper.mcap)")
    ap.add_argument("--at", type=float, default=100.0, help="firmware time to show, s (default 100)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "screenshot.png")
    args = ap.parse_args()

    from rerun.experimental import ViewerClient

    from ebike_viz.sinks.rerun_sink import rerun_executable

    with tempfile.TemporaryDirectory() as tmp:
        rrd = args.rrd
        if rrd is None:
            rrd = Path(tmp) / "paper.rrd"
            subprocess.run([sys.executable, "-m", "ebike_viz", "replay",
                            str(ROOT / "recordings" / "paper.mcap"), "--fast", "--no-viewer",
                            "--save", str(rrd)], check=True)
        port = free_port()
        viewer = subprocess.Popen(
            [rerun_executable(), "--headless", "--renderer", "vulkan", "--bind", "127.0.0.1",
             "--port", str(port), "--hide-welcome-screen"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            env=dict(os.environ, RERUN_APP_ONLY="true"),
        )
        try:
            wait_port(port)
            client = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
            client.open(str(rrd.resolve()))
            while True:
                state = client.get_state()
                if not state.loading and state.recordings and state.recordings[0].timelines:
                    break
                time.sleep(0.1)
            client.set_time("firmware_time", duration=args.at, play_state="paused")
            previous = None
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:  # wait until the picture stops changing
                digest = hashlib.sha1(client.take_screenshot(max_size=640)).hexdigest()
                if digest == previous:
                    break
                previous = digest
                time.sleep(0.5)
            args.out.parent.mkdir(parents=True, exist_ok=True)
            client.save_screenshot(str(args.out.resolve()))
            print(f"wrote {args.out}")
        finally:
            viewer.terminate()
            viewer.wait(10)


if __name__ == "__main__":
    main()
