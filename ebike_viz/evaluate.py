"""``ebike-viz evaluate``: the estimators on a recording against the simulator's truth.

Replays a recording (``.mcap``) or raw capture (``.bin``) through the same
pipeline as ``replay``, runs every chosen estimator on its samples and compares,
per estimated quantity, with the truth CSV written beside a simulated ride
(:mod:`ebike_viz.sim.truth`).  Samples are aligned on the firmware clock
(``fw_time_us``, exact even after lost frames, a clock wrap or a reboot) or,
in a truth file without it, on ``t_s`` (time since the first sample).  The
first ``skip_s`` seconds after every (re)start of an estimator are left out:
that is convergence, not tracking.  When the recording has ESTIMATE frames, the
firmware's own roll, pitch and acceleration are scored too.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np

from ebike_viz.assist import AssistForces
from ebike_viz.config import Config
from ebike_viz.errors import EvaluationError, SimulationError
from ebike_viz.estimators.base import DEFAULT_ESTIMATORS, Estimates
from ebike_viz.pipeline import run_pipeline
from ebike_viz.ride import RideBlock
from ebike_viz.sim.truth import Truth, read_truth_csv
from ebike_viz.sinks.base import Sink, SinkOptions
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
    estimators: dict[str, dict[str, ErrorStats]]  # estimator → quantity → error
    firmware: dict[str, ErrorStats] = field(default_factory=dict)
    bridge: dict[str, int] = field(default_factory=dict)

    @property
    def observer(self) -> dict[str, ErrorStats]:
        """The first estimator's errors (the paper's shadow by default)."""
        return next(iter(self.estimators.values()))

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
            "estimators": {name: {k: v.as_dict() for k, v in stats.items()}
                           for name, stats in self.estimators.items()},
            "firmware": {k: v.as_dict() for k, v in self.firmware.items()},
            "bridge": self.bridge,
        }

    def table(self) -> str:
        lines = [
            f"{self.recording} vs {self.truth}: {self.matched} of {self.samples} samples matched "
            f"(on {self.aligned_on}), {self.scored} scored after skipping {self.skip_s:g} s "
            "after each estimator start",
            f"{'quantity':<28}{'unit':<7}{'RMS error':>11}{'max error':>11}{'mean':>10}",
        ]
        rows = [(f"{k} ({name})", v) for name, stats in self.estimators.items()
                for k, v in stats.items()]
        rows += [(f"{k} (firmware)", v) for k, v in self.firmware.items()]
        for name, s in rows:
            lines.append(f"{name:<28}{s.unit:<7}{s.rms:>11.3f}{s.max:>11.3f}{s.mean:>10.3f}")
        return "\n".join(lines)


@dataclass(frozen=True, slots=True)
class Replay:
    samples: SensorSamples
    estimates: dict[str, Estimates]  # estimator → per sample
    assist: dict[str, AssistForces]
    firmware: EstimateSamples | None
    counters: dict[str, int]


class _Collect(Sink):
    """A pipeline sink that keeps every block (evaluate needs the whole ride at once)."""

    name = "collect"
    label = "evaluation"

    def __init__(self) -> None:
        self.blocks: list[RideBlock] = []

    @classmethod
    def open(cls, target: str, options: SinkOptions) -> _Collect:
        return cls()

    def write(self, block: RideBlock) -> None:
        self.blocks.append(block)

    def close(self) -> None:
        pass


def replay(path: str | Path, *, config: Config,
           estimators: Sequence[str] = DEFAULT_ESTIMATORS, protocol: str | None = None) -> Replay:
    """The ride through the same pipeline as ``ebike-viz replay`` (decoder and estimators)."""
    collect = _Collect()
    try:
        summary = run_pipeline(ReplaySource(path, protocol=protocol), config=config,
                               sinks=[collect], estimators=estimators)
    except RecordingError as exc:
        raise EvaluationError(str(exc)) from None
    blocks = [b for b in collect.blocks if len(b)]
    samples = SensorSamples.concat([b.samples for b in blocks])
    est = {name: Estimates.concat([b.estimates[name] for b in blocks]) for name in estimators}
    forces = {name: AssistForces.concat([b.assist[name] for b in blocks]) for name in estimators}
    firmware = [b.firmware for b in collect.blocks if len(b.firmware)]
    return Replay(samples, est, forces, EstimateSamples.concat(firmware) if firmware else None,
                  summary.counters)


def evaluate_recording(
    recording: str | Path, truth: str | Path, *, config: Config | None = None,
    skip_s: float = DEFAULT_SKIP_S, estimators: Sequence[str] = DEFAULT_ESTIMATORS,
    protocol: str | None = None,
) -> Evaluation:
    """Score the estimators (and the device's estimates) on ``recording`` against ``truth``."""
    config = config or Config()
    if not skip_s >= 0:
        raise EvaluationError(f"skip must be a non-negative number of seconds, not {skip_s!r}")
    try:
        table = read_truth_csv(truth)
    except SimulationError as exc:
        raise EvaluationError(str(exc)) from None
    rec = replay(recording, config=config, estimators=estimators, protocol=protocol)
    samples = rec.samples
    if len(samples) == 0:
        raise EvaluationError(f"{recording} holds no SENSOR samples to evaluate")
    rec_us = samples.time_ns // 1000
    row, aligned_on = align(rec_us, table)
    matched = row >= 0
    if not np.any(matched):
        raise EvaluationError(
            f"no sample of {recording} falls on a time of {truth}: were they made by the same simulation?"
        )
    scores: dict[str, dict[str, ErrorStats]] = {}
    first_scored = None
    for name, est in rec.estimates.items():
        # leave out the convergence after every (re)start of this estimator
        starts = np.flatnonzero(est.restart)
        since = rec_us - rec_us[starts[np.searchsorted(starts, np.arange(rec_us.size),
                                                       side="right") - 1]]
        scored = matched & (since >= skip_s * 1e6)
        if not np.any(scored):
            raise EvaluationError(
                f"nothing left to score after skipping {skip_s:g} s after each estimator start: "
                "the recording is too short, lower --skip"
            )
        first_scored = scored if first_scored is None else first_scored
        values = {
            "roll": est.roll_rad, "pitch": est.pitch_rad, "yaw_rate": est.yaw_rate_radps,
            "accel": est.accel_mps2, "speed": est.speed_mps,
            "motor_force": rec.assist[name].motor_force_N,
        }
        scores[name] = {q: _stats(values[q], table, row, scored, q) for q in QUANTITIES}
    assert first_scored is not None
    firmware = {}
    if rec.firmware is not None and len(rec.firmware):
        fw = rec.firmware
        fw_us = fw.time_ns // 1000
        pos = np.clip(np.searchsorted(rec_us, fw_us), 0, rec_us.size - 1)
        same = rec_us[pos] == fw_us
        fw_row = np.where(same, row[pos], -1)
        fw_scored = same & first_scored[pos]
        fw_values = {"roll": fw.roll_rad, "pitch": fw.pitch_rad, "accel": fw.accel_mps2,
                     "speed": fw.v_mps}
        if np.any(fw_scored):
            firmware = {q: _stats(v, table, fw_row, fw_scored, q) for q, v in fw_values.items()}
    return Evaluation(Path(recording), Path(truth), float(skip_s), len(samples),
                      int(np.count_nonzero(matched)), int(np.count_nonzero(first_scored)),
                      aligned_on, scores, firmware, rec.counters)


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
    estimators: Sequence[str] = DEFAULT_ESTIMATORS,
    protocol: str | None = None,
) -> int:
    """``ebike-viz evaluate RECORDING --truth TRUTH.csv [--json]``: print the error table; 0."""
    result = evaluate_recording(recording, truth, config=config, skip_s=skip_s,
                                estimators=estimators, protocol=protocol)
    out = stdout if stdout is not None else sys.stdout
    text = (json.dumps(_json_safe(result.as_dict()), allow_nan=False) if as_json
            else result.table())
    print(text, file=out, flush=True)
    return 0


def _json_safe(value: object) -> object:
    """NaN and ±inf become ``null``: JSON has no such numbers."""
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value
