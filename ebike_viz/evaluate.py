"""``ebike-viz evaluate``: the observer on a recording against the simulator's truth.

Replays a recording (``.mcap``) or raw capture (``.bin``) through the bridge,
runs :class:`ebike_viz.observer.ShadowObserver` on its samples and compares,
per estimated quantity, with the truth CSV written beside a simulated ride
(:mod:`ebike_viz.sim.truth`).  Samples are aligned on the firmware clock
(``fw_time_us``, exact even after lost frames, a clock wrap or a reboot) or,
in a truth file without it, on ``t_s`` (time since the first sample).  The
first ``skip_s`` seconds after every observer (re)start are left out: that is
convergence, not tracking.  When the recording has ESTIMATE frames, the
firmware's own roll, pitch and acceleration are scored too.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np

from ebike_viz.config import Config
from ebike_viz.observer import Estimates
from ebike_viz.pipeline import run_pipeline
from ebike_viz.ride import RideBlock
from ebike_viz.sim.errors import SimulationError
from ebike_viz.sim.truth import Truth, read_truth_csv
from ebike_viz.sources import ReplaySource
from firmware_bridge.errors import RecordingError
from firmware_bridge.samples import EstimateSamples, SensorSamples
from firmware_bridge.timebase import WRAP_US

DEFAULT_SKIP_S = 5.0

#: quantity → (unit, truth column, scale from the observer's SI value to the unit)
QUANTITIES = {
    "roll": ("deg", "roll_deg", np.degrees(1.0)),
    "pitch": ("deg", "pitch_deg", np.degrees(1.0)),
    "yaw_rate": ("deg/s", "yaw_rate_dps", np.degrees(1.0)),
    "accel": ("m/s²", "accel_mps2", 1.0),
    "speed": ("m/s", "speed_mps", 1.0),
    "motor_force": ("N", "motor_force_N", 1.0),
}


class EvaluationError(ValueError):
    """A recording or truth file that cannot be evaluated; one line saying why."""


@dataclass(frozen=True, slots=True)
class ErrorStats:
    unit: str
    rms: float
    max: float  # largest |error|
    mean: float  # bias

    def as_dict(self) -> dict[str, float | str]:
        return {"unit": self.unit, "rms": self.rms, "max": self.max, "mean": self.mean}


@dataclass(frozen=True, slots=True)
class Evaluation:
    recording: Path
    truth: Path
    skip_s: float
    samples: int  # SENSOR samples decoded from the recording
    matched: int  # of those, found in the truth file
    scored: int  # matched and past the convergence skip
    aligned_on: str  # "fw_time_us" or "t_s"
    observer: dict[str, ErrorStats]
    firmware: dict[str, ErrorStats] = field(default_factory=dict)
    bridge: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, object]:
        return {
            "recording": str(self.recording),
            "truth": str(self.truth),
            "skip_s": self.skip_s,
            "samples": self.samples,
            "matched": self.matched,
            "scored": self.scored,
            "aligned_on": self.aligned_on,
            "observer": {k: v.as_dict() for k, v in self.observer.items()},
            "firmware": {k: v.as_dict() for k, v in self.firmware.items()},
            "bridge": self.bridge,
        }

    def table(self) -> str:
        lines = [
            f"{self.recording} vs {self.truth}: {self.matched} of {self.samples} samples matched "
            f"(on {self.aligned_on}), {self.scored} scored after skipping {self.skip_s:g} s "
            "after each observer start",
            f"{'quantity':<22}{'unit':<7}{'RMS error':>11}{'max error':>11}{'mean':>10}",
        ]
        rows = [(k, v) for k, v in self.observer.items()]
        rows += [(f"{k} (firmware)", v) for k, v in self.firmware.items()]
        for name, s in rows:
            lines.append(f"{name:<22}{s.unit:<7}{s.rms:>11.3f}{s.max:>11.3f}{s.mean:>10.3f}")
        return "\n".join(lines)


@dataclass(frozen=True, slots=True)
class Replay:
    samples: SensorSamples
    shadow: Estimates
    estimates: EstimateSamples
    counters: dict[str, int]


class _Collect:
    """A pipeline sink that keeps every block (evaluate needs the whole ride at once)."""

    def __init__(self) -> None:
        self.blocks: list[RideBlock] = []

    def write(self, block: RideBlock) -> None:
        self.blocks.append(block)

    def close(self) -> None:
        pass


def replay(path: str | Path, *, config: Config) -> Replay:
    """The ride through the same pipeline as ``ebike-viz replay`` (decoder and observer)."""
    collect = _Collect()
    try:
        summary = run_pipeline(ReplaySource(path), config=config, sinks=[collect])
    except RecordingError as exc:
        raise EvaluationError(str(exc)) from None
    blocks = [b for b in collect.blocks if len(b)]
    samples = SensorSamples.concat([b.samples for b in blocks])
    shadow = Estimates.concat([b.shadow for b in blocks]) if blocks else None
    firmware = [b.firmware for b in collect.blocks if len(b.firmware)]
    estimates = EstimateSamples.concat(firmware) if firmware else None
    return Replay(samples, shadow, estimates, summary.counters)


def evaluate_recording(
    recording: str | Path, truth: str | Path, *, config: Config | None = None,
    skip_s: float = DEFAULT_SKIP_S,
) -> Evaluation:
    """Score the observer (and the firmware's ESTIMATE frames) on ``recording`` against ``truth``."""
    config = config or Config()
    if not skip_s >= 0:
        raise EvaluationError(f"skip must be a non-negative number of seconds, not {skip_s!r}")
    try:
        table = read_truth_csv(truth)
    except SimulationError as exc:
        raise EvaluationError(str(exc)) from None
    rec = replay(recording, config=config)
    samples = rec.samples
    if len(samples) == 0:
        raise EvaluationError(f"{recording} holds no SENSOR samples to evaluate")
    est = rec.shadow
    rec_us = samples.time_ns // 1000
    row, aligned_on = align(rec_us, table)
    matched = row >= 0
    if not np.any(matched):
        raise EvaluationError(
            f"no sample of {recording} falls on a time of {truth}: were they made by the same simulation?"
        )
    # leave out the convergence after every observer (re)start
    starts = np.flatnonzero(est.restart)
    since = rec_us - rec_us[starts[np.searchsorted(starts, np.arange(rec_us.size), side="right") - 1]]
    scored = matched & (since >= skip_s * 1e6)
    if not np.any(scored):
        raise EvaluationError(
            f"nothing left to score after skipping {skip_s:g} s after each observer start: "
            "the recording is too short, lower --skip"
        )
    values = {
        "roll": est.roll_rad, "pitch": est.pitch_rad, "yaw_rate": est.yaw_rate_radps,
        "accel": est.accel_mps2, "speed": est.speed_mps, "motor_force": est.motor_force_N,
    }
    observer = {q: _stats(values[q], table, row, scored, q) for q in QUANTITIES}
    firmware = {}
    if rec.estimates is not None and len(rec.estimates):
        fw = rec.estimates
        fw_us = fw.time_ns // 1000
        pos = np.clip(np.searchsorted(rec_us, fw_us), 0, rec_us.size - 1)
        same = rec_us[pos] == fw_us
        fw_row = np.where(same, row[pos], -1)
        fw_scored = same & scored[pos]
        fw_values = {"roll": fw.roll_rad, "pitch": fw.pitch_rad, "accel": fw.accel_mps2,
                     "speed": fw.v_mps}
        if np.any(fw_scored):
            firmware = {q: _stats(v, table, fw_row, fw_scored, q) for q, v in fw_values.items()}
    return Evaluation(Path(recording), Path(truth), float(skip_s), len(samples),
                      int(np.count_nonzero(matched)), int(np.count_nonzero(scored)), aligned_on,
                      observer, firmware, rec.counters)


def align(rec_us: np.ndarray, table: Truth) -> tuple[np.ndarray, str]:
    """Truth row of every recorded sample (−1 where none), and what the match used."""
    if "fw_time_us" in table.columns:
        fw = table["fw_time_us"].astype(np.int64)
        # the bridge starts counting at the first frame it saw: fix the whole 2^32 wraps
        first = np.flatnonzero((fw - rec_us[0]) % WRAP_US == 0)
        if first.size == 0:
            return np.full(rec_us.size, -1), "fw_time_us"
        want = rec_us + (fw[first[0]] - rec_us[0])
        pos = np.clip(np.searchsorted(fw, want), 0, fw.size - 1)
        return np.where(fw[pos] == want, pos, -1), "fw_time_us"
    t = table["t_s"]
    rec_t = (rec_us - rec_us[0]) * 1e-6
    pos = np.clip(np.searchsorted(t, rec_t), 1, t.size - 1)
    nearer = np.where(np.abs(t[pos - 1] - rec_t) <= np.abs(t[pos] - rec_t), pos - 1, pos)
    tol = 0.5 * float(np.median(np.diff(t))) if t.size > 1 else 1e-3
    return np.where(np.abs(t[nearer] - rec_t) <= tol, nearer, -1), "t_s"


def _stats(value: np.ndarray, table: Truth, row: np.ndarray, use: np.ndarray, q: str) -> ErrorStats:
    unit, column, scale = QUANTITIES[q]
    err = value[use] * scale - table[column][row[use]]
    return ErrorStats(unit, float(np.sqrt(np.mean(err * err))), float(np.max(np.abs(err))),
                      float(np.mean(err)))


def run_evaluate(
    recording: str | Path,
    truth: str | Path,
    *,
    config: Config | None = None,
    skip_s: float = DEFAULT_SKIP_S,
    as_json: bool = False,
    stdout: TextIO | None = None,
) -> int:
    """``ebike-viz evaluate RECORDING --truth TRUTH.csv [--json]``: print the error table; 0."""
    result = evaluate_recording(recording, truth, config=config, skip_s=skip_s)
    out = stdout if stdout is not None else sys.stdout
    text = json.dumps(result.as_dict(), indent=None) if as_json else result.table()
    print(text, file=out, flush=True)
    return 0
