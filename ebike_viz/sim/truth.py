"""The ground-truth CSV written beside every simulated capture, and its reader.

Columns, in order (docs/simulator.md, "Truth file"):

=====================  ==================================================================
t_s                    firmware time, s since the first SENSOR sample (unwrapped)
roll_deg               θ, + leaning right
pitch_deg              ψ, + nose up (the road slope)
yaw_rate_dps           φ̇ about the vertical, + turning left
accel_mps2             a = dv/dt of the rear-wheel contact point
speed_mps              v of the rear-wheel contact point
motor_force_N          eq. (2) on the true a, ψ and v with the configured limits
fw_time_us             firmware time as the bridge unwraps it (µs; for exact alignment)
segment                firmware boot segment
applied_motor_force_N  what the motor applied (the SENSOR frame's motor_force)
pedal_force_N          the rider's pedal force F_p (with the 2×cadence pulsing)
brake_force_N          braking force (≤ 0)
target_speed_mps       what the rider aimed for
grade_pct              road grade, 100·tan ψ
distance_m             along the road
east_m, north_m, up_m  contact point position from the start
=====================  ==================================================================

Rows are the samples the firmware took (none while it reboots).  A name
ending in ``.gz`` is written and read gzip-compressed.
"""

from __future__ import annotations

import csv
import gzip
import io
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np

from ebike_viz.errors import SimulationError
from ebike_viz.sim.kinematics import contact_position
from ebike_viz.sim.ride import SimulatedRide

REQUIRED = ("t_s", "roll_deg", "pitch_deg", "yaw_rate_dps", "accel_mps2", "speed_mps",
            "motor_force_N")
_FORMATS = {"t_s": "%.6f", "fw_time_us": "%d", "segment": "%d", "motor_force_N": "%.2f",
            "applied_motor_force_N": "%.1f", "pedal_force_N": "%.2f", "brake_force_N": "%.2f",
            "distance_m": "%.3f", "east_m": "%.3f", "north_m": "%.3f", "up_m": "%.3f"}


def truth_columns(ride: SimulatedRide) -> dict[str, np.ndarray]:
    """The truth table's columns over the samples the firmware took."""
    tl, r, k = ride.timeline, ride.ride, ride.kin
    sent = tl.sent
    position = contact_position(r.distance_m, ride.scenario.route)
    fw = tl.fw_time_us[sent]
    cols = {
        "t_s": (fw - fw[0]) * 1e-6,
        "roll_deg": np.degrees(k.roll_rad[sent]),
        "pitch_deg": np.degrees(k.pitch_rad[sent]),
        "yaw_rate_dps": np.degrees(k.yaw_rate_radps[sent]),
        "accel_mps2": r.accel_mps2[sent],
        "speed_mps": r.speed_mps[sent],
        "motor_force_N": ride.truth_motor_N[sent],
        "fw_time_us": fw,
        "segment": tl.segment[sent],
        "applied_motor_force_N": r.motor_N[sent],
        "pedal_force_N": r.pedal_N[sent],
        "brake_force_N": r.brake_N[sent],
        "target_speed_mps": ride.scenario.target_speed(tl.sample_us[sent] * 1e-6),
        "grade_pct": 100.0 * np.tan(k.pitch_rad[sent]),
        "distance_m": r.distance_m[sent],
        "east_m": position[sent, 0],
        "north_m": position[sent, 1],
        "up_m": position[sent, 2],
    }
    return cols


def write_truth_csv(path: str | Path, ride: SimulatedRide) -> Path:
    """Write the truth CSV; raises :class:`SimulationError` if the path cannot be written."""
    path = Path(path)
    cols = truth_columns(ride)
    names = list(cols)
    table = np.column_stack([cols[c] for c in names])
    fmt = [_FORMATS.get(c, "%.4f") for c in names]
    try:
        with _open(path, "w") as f:
            f.write(",".join(names) + "\n")
            np.savetxt(f, table, fmt=fmt, delimiter=",")
    except OSError as exc:
        raise SimulationError(f"cannot write truth file {path}: {exc.strerror or exc}") from None
    return path


@dataclass(frozen=True, slots=True)
class Truth:
    """A truth CSV read back: every column as a float array, by name."""

    path: Path
    columns: dict[str, np.ndarray]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def __len__(self) -> int:
        return int(self.columns["t_s"].size)


def read_truth_csv(path: str | Path) -> Truth:
    """Read a truth CSV; :class:`SimulationError` naming what is wrong with it."""
    path = Path(path)
    try:
        with _open(path, "r") as f:
            header = next(csv.reader([f.readline()]), [])
            header = [h.strip() for h in header]
            missing = [c for c in REQUIRED if c not in header]
            if missing:
                raise SimulationError(
                    f"truth file {path} lacks the column(s) {', '.join(missing)}; "
                    f"it needs {', '.join(REQUIRED)}"
                )
            try:
                table = np.loadtxt(f, delimiter=",", ndmin=2)
            except ValueError as exc:
                raise SimulationError(f"truth file {path} has a row that is not numbers: {exc}") from None
    except FileNotFoundError:
        raise SimulationError(f"truth file {path} does not exist") from None
    except (OSError, UnicodeDecodeError, EOFError) as exc:
        raise SimulationError(f"cannot read truth file {path}: {exc}") from None
    if table.shape[0] == 0:
        raise SimulationError(f"truth file {path} has no rows")
    if table.shape[1] != len(header):
        raise SimulationError(f"truth file {path}: rows have {table.shape[1]} values, the header {len(header)}")
    return Truth(path, {name: table[:, i] for i, name in enumerate(header)})


def _open(path: Path, mode: str) -> IO[str]:
    """A text file, gzip-compressed when the name ends in ``.gz`` (closed by the caller)."""
    if path.suffix == ".gz":
        # mtime=0 in the header: the same ride gives the same bytes
        raw = gzip.GzipFile(path, mode + "b", mtime=0)
        return io.TextIOWrapper(raw, encoding="utf-8", newline="")
    return open(path, mode, encoding="utf-8", newline="")
