"""A block as the per-sample export table: the CSV columns, in order (Rerun plots the same numbers).

Degrees and deg/s at this edge; SI inside.  The paper's shadow keeps the
unprefixed columns it always had (``roll_deg`` … ``observer_restart``), in
their old order; every other estimator follows as a group of columns
prefixed with its name: ``<name>_roll_deg``, ``_pitch_deg``, ``_yaw_rate_dps``,
``_accel_mps2``, ``_speed_mps``, ``_motor_force_N`` and ``_restart``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ebike_viz.assist import AssistForces
from ebike_viz.estimators.base import Estimates
from ebike_viz.ride.block import RideBlock

#: The estimator whose columns carry no prefix: the firmware's shadow.
UNPREFIXED = "paper"

_deg = np.degrees
_Of = Callable[[Estimates, AssistForces, RideBlock], np.ndarray]

#: (column, of estimator) for one estimator's group, in CSV order.
ESTIMATOR_COLUMNS: list[tuple[str, _Of]] = [
    ("roll_deg", lambda e, a, b: _deg(e.roll_rad)),
    ("pitch_deg", lambda e, a, b: _deg(e.pitch_rad)),
    ("yaw_rate_dps", lambda e, a, b: _deg(e.yaw_rate_radps)),
    ("accel_mps2", lambda e, a, b: e.accel_mps2),
    ("speed_mps", lambda e, a, b: e.speed_mps),
    ("motor_force_N", lambda e, a, b: a.motor_force_N),
    ("mass_comp_N", lambda e, a, b: a.mass_N),
    ("gravity_comp_N", lambda e, a, b: a.gravity_N),
    ("friction_comp_N", lambda e, a, b: a.friction_N),
    ("demand_N", lambda e, a, b: a.demand_N),
    ("force_diff_N", lambda e, a, b: a.motor_force_N - b.samples.fw_motor_force_N),
    ("g_s1_mps2", lambda e, a, b: e.gravity_mps2[:, 0]),
    ("g_s2_mps2", lambda e, a, b: e.gravity_mps2[:, 1]),
    ("g_s3_mps2", lambda e, a, b: e.gravity_mps2[:, 2]),
    ("a_lpf_mps2", lambda e, a, b: e.a_lpf_mps2),
    ("restart", lambda e, a, b: e.restart.astype(np.uint8)),
]
_BY_NAME = dict(ESTIMATOR_COLUMNS)
#: The group of every estimator but the paper's shadow: what compares estimators (the
#: paper's full group keeps its states and force parts; one CSV cell costs the same for all).
OTHER_COLUMNS = ("roll_deg", "pitch_deg", "yaw_rate_dps", "accel_mps2", "speed_mps",
                 "motor_force_N", "restart")

#: Columns of every table, from the samples and the device's own estimates.
COMMON_COLUMNS: dict[str, Callable[[RideBlock], np.ndarray]] = {
    "t_s": lambda b: b.t_s(),
    "fw_motor_force_N": lambda b: b.samples.fw_motor_force_N,
    "fw_roll_deg": lambda b: _deg(b.firmware_at_samples.roll_rad),
    "fw_pitch_deg": lambda b: _deg(b.firmware_at_samples.pitch_rad),
    "wheel_speed_mps": lambda b: b.samples.wheel_speed_mps,
    "accel_fwd_mps2": lambda b: b.samples.accel_mps2[:, 0],
    "accel_left_mps2": lambda b: b.samples.accel_mps2[:, 1],
    "accel_up_mps2": lambda b: b.samples.accel_mps2[:, 2],
    "gyro_fwd_dps": lambda b: _deg(b.samples.gyro_radps[:, 0]),
    "gyro_left_dps": lambda b: _deg(b.samples.gyro_radps[:, 1]),
    "gyro_up_dps": lambda b: _deg(b.samples.gyro_radps[:, 2]),
    "status": lambda b: b.samples.status,
    "segment": lambda b: b.samples.segment,
    "seq": lambda b: b.samples.seq,
}

#: The table's head: ("", common column) or (UNPREFIXED, its column) — the order the CSV
#: always had.  The paper's ``restart`` is called ``observer_restart`` there.
_HEAD = [
    ("", "t_s"), ("paper", "roll_deg"), ("paper", "pitch_deg"), ("paper", "yaw_rate_dps"),
    ("paper", "accel_mps2"), ("paper", "speed_mps"), ("paper", "motor_force_N"),
    ("", "fw_motor_force_N"), ("paper", "mass_comp_N"), ("paper", "gravity_comp_N"),
    ("paper", "friction_comp_N"), ("paper", "demand_N"), ("paper", "force_diff_N"),
    ("", "fw_roll_deg"), ("", "fw_pitch_deg"), ("", "wheel_speed_mps"),
    ("", "accel_fwd_mps2"), ("", "accel_left_mps2"), ("", "accel_up_mps2"),
    ("", "gyro_fwd_dps"), ("", "gyro_left_dps"), ("", "gyro_up_dps"),
    ("paper", "g_s1_mps2"), ("paper", "g_s2_mps2"), ("paper", "g_s3_mps2"),
    ("paper", "a_lpf_mps2"), ("", "status"), ("", "segment"), ("", "seq"),
    ("paper", "restart"),
]


def column_name(estimator: str, column: str) -> str:
    """The CSV name of an estimator's column."""
    if estimator == UNPREFIXED:
        return "observer_restart" if column == "restart" else column
    return f"{estimator}_{column}"


def sample_columns(block: RideBlock) -> dict[str, np.ndarray]:
    """The per-sample export table of a block: CSV columns, in order."""
    cols: dict[str, np.ndarray] = {}
    for group, name in _HEAD:
        if not group:
            cols[name] = COMMON_COLUMNS[name](block)
        elif group in block.estimates:
            cols[column_name(group, name)] = _BY_NAME[name](
                block.estimates[group], block.assist[group], block)
    for estimator, est in block.estimates.items():
        if estimator == UNPREFIXED:
            continue
        forces = block.assist[estimator]
        for name in OTHER_COLUMNS:
            cols[column_name(estimator, name)] = _BY_NAME[name](est, forces, block)
    return cols
