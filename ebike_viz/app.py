"""The two jobs riders run: a live session and a replay.  The CLI calls these; so can tests."""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from ebike_viz.config import Config
from ebike_viz.pipeline import Progress, Sink, Summary, run_pipeline
from ebike_viz.ride import RideBlock
from ebike_viz.sinks.csv_sink import CsvSink
from ebike_viz.sinks.rerun_sink import RerunSink, ViewerTarget
from ebike_viz.sources import LiveSource, ReplaySource, SimulatedPort, default_record_dir
from firmware_bridge.errors import RecordingError

Say = Callable[[str], None]


def _open_outputs(*, save: Path | None, csv: Path | None, viewer: ViewerTarget | None,
                  live: bool, say: Say) -> list[Sink]:
    sinks: list[Sink] = []
    for path in (save, csv):
        if path is not None and path.is_dir():
            raise RecordingError(f"{path} is a folder: give a file name")
    try:
        if csv is not None:
            sinks.append(CsvSink(csv))
        if save is not None or viewer is not None:
            sinks.append(RerunSink(save=save, viewer=viewer, live=live, say=say))
    except OSError as exc:
        raise RecordingError(f"cannot write {exc.filename}: {exc.strerror}") from None
    return sinks


def _outputs_written(sinks: list[Sink]) -> list[Path]:
    out = []
    for s in sinks:
        path = getattr(s, "path", None) or getattr(s, "save_path", None)
        if path is not None:
            out.append(Path(path))
    return out


def run_replay(
    path: str | Path,
    *,
    config: Config,
    speed: float | None = 1.0,
    viewer: ViewerTarget | None = None,
    save: Path | None = None,
    csv: Path | None = None,
    say: Say = print,
) -> int:
    """Replay a recording or raw capture; returns the exit code (0)."""
    source = ReplaySource(path)
    sinks = _open_outputs(save=save, csv=csv, viewer=viewer, live=False, say=say)
    if not sinks:
        say("no output chosen (--no-viewer without --save or --csv): only the summary is printed")
    progress = Progress("replay") if speed is None else None
    stop = threading.Event()
    from ebike_viz.cli import install_stop_handler

    install_stop_handler(stop)
    summary = run_pipeline(source, config=config, sinks=sinks, speed=speed, progress=progress,
                           stop=stop)
    summary.outputs = _outputs_written(sinks)
    print(summary.text())
    return 0


def run_live(
    *,
    port: str | None,
    simulate: str | None = None,
    baud: int = 921600,
    config: Config,
    viewer: ViewerTarget | None = None,
    save: Path | None = None,
    record: bool = True,
    record_dir: Path | None = None,
    duration_s: float | None = None,
    rate_hz: float = 200,
    seed: int = 0,
    say: Say = print,
    stop: threading.Event | None = None,
) -> int:
    """A live session on ``port`` (or the in-process simulator); returns the exit code."""
    stop = stop or threading.Event()
    sim = None
    if simulate is not None:
        sim = SimulatedPort(simulate, config=config, rate_hz=rate_hz, seed=seed,
                            duration_s=duration_s)
        port = sim.path
        say(f"simulator streaming scenario {simulate!r} on {port}")
    assert port is not None
    folder = (record_dir or default_record_dir()) if record else None
    source = LiveSource(port, baud=baud, record_dir=folder, config=config,
                        extra_metadata={"simulated_scenario": simulate} if simulate else None)
    try:
        sinks = _open_outputs(save=save, csv=None, viewer=viewer, live=True, say=say)
    except RecordingError:
        source.close()
        raise
    rec_text = f", recording to {source.recording_path}" if source.recording_path else \
        " (not recording)"
    say(f"live: {source.description}{rec_text}; Ctrl-C to stop")
    from ebike_viz.cli import install_stop_handler

    install_stop_handler(stop)
    status = _StatusLine(say) if sys.stderr.isatty() else None

    def on_block(block: RideBlock) -> None:
        if sim is not None and sim.done():
            stop.set()  # the simulated ride is over
        for event in block.events:
            if event.kind == "link_down" and not stop.is_set():
                kept = ", the recording stays open" if source.recording_path else ""
                say(f"{event.text}; retrying{kept}")
            elif event.kind == "link_up":
                say(event.text)
        if status is not None:
            status.update(block)

    try:
        summary: Summary = run_pipeline(source, config=config, sinks=sinks, duration_s=duration_s,
                                        stop=stop, on_block=on_block)
    finally:
        source.close()
        if sim is not None:
            sim.stop()
    summary.outputs = _outputs_written(sinks)
    print(summary.text())
    return 0


class _StatusLine:
    """Every few seconds on a terminal: samples, link health."""

    def __init__(self, say: Say, every_s: float = 5.0) -> None:
        self.say = say
        self.every_s = every_s
        self._next = time.monotonic() + every_s
        self._samples = 0

    def update(self, block: RideBlock) -> None:
        self._samples += len(block)
        now = time.monotonic()
        if now >= self._next:
            self._next = now + self.every_s
            c = block.counters
            self.say(f"{self._samples} samples, {c.get('lost_frames', 0)} lost, "
                     f"{c.get('bad_frames', 0)} bad frames")
