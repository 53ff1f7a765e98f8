"""Power-assist command of the paper's eq. (2), with the limits a real controller needs.

    F_m = η·M·a  −  M′·x̂3  +  f_r·M′·√(g² − x̂3²),     M′ = fraction·M

the mass, gravity and friction compensations (section V: x̂3 = −g·sin ψ is the
third observer state).  The paper's command is unbounded; a motor is not, so
:func:`assist_command` also applies, in this order: no assist below a minimum
wheel speed, no negative (regenerative) force unless allowed, and a maximum
force.  Pure numpy: arrays in, arrays out.  See docs/observer.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ebike_viz.config import AssistConfig, BikeConfig, Config
from ebike_viz.estimators.base import Estimates
from ebike_viz.frames import GRAVITY_MPS2
from firmware_bridge.columns import ColumnBatch, column


@dataclass(frozen=True, slots=True)
class AssistForces(ColumnBatch):
    """Per-sample assist force, newtons."""

    mass_N: np.ndarray = column()  # η·M·a
    gravity_N: np.ndarray = column()  # −M′·x̂3
    friction_N: np.ndarray = column()  # f_r·M′·√(g² − x̂3²)
    demand_N: np.ndarray = column()  # the sum, eq. (2)
    motor_force_N: np.ndarray = column()  # the command after the limits


def assist_command(
    accel_mps2: np.ndarray,
    g_s3_mps2: np.ndarray,
    speed_mps: np.ndarray,
    *,
    assist: AssistConfig,
    bike: BikeConfig,
) -> AssistForces:
    """Eq. (2) from the longitudinal acceleration (eq. 17) and x̂3, then the limits."""
    accel = np.asarray(accel_mps2, float)
    x3 = np.asarray(g_s3_mps2, float)
    total = bike.total_mass_kg
    comp = assist.compensation_mass_fraction * total
    mass = assist.assist_ratio * total * accel
    gravity = -comp * x3
    friction = assist.rolling_coeff * comp * np.sqrt(np.maximum(GRAVITY_MPS2**2 - x3 * x3, 0.0))
    demand = mass + gravity + friction
    command = np.where(np.asarray(speed_mps) >= assist.min_speed_mps, demand, 0.0)
    lower = -assist.max_force_N if assist.allow_regen else 0.0
    command = np.clip(command, lower, assist.max_force_N)
    return AssistForces(mass, gravity, friction, demand, command)


def assist_for(estimates: Estimates, wheel_speed_mps: np.ndarray, config: Config) -> AssistForces:
    """The shadow command of any estimator: eq. (2) from its acceleration and ĝ3.

    The one place the assist command is computed; every estimator gets its own.
    """
    return assist_command(estimates.accel_mps2, estimates.gravity_mps2[:, 2], wheel_speed_mps,
                          assist=config.assist, bike=config.bike)
