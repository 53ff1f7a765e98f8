"""The Python side the C kit is checked against: estimators ``paper`` and ``improved`` and
their assist commands, as one object with every output the C step fills in."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from ebike_viz.assist import assist_for
from ebike_viz.config import Config
from ebike_viz.estimators.base import SampleChunk
from ebike_viz.estimators.improved import ImprovedEstimator
from ebike_viz.estimators.paper import PaperObserver


def paper_reference(chunk: SampleChunk, config: Config | None = None,
                    observer: PaperObserver | None = None) -> SimpleNamespace:
    """The paper observer's estimates and its assist forces for ``chunk``."""
    config = config or Config()
    est = (observer or PaperObserver(config)).process(chunk)
    forces = assist_for(est, np.asarray(chunk.wheel_speed_mps, float), config)
    return SimpleNamespace(
        state=est.state, roll_rad=est.roll_rad, pitch_rad=est.pitch_rad,
        yaw_rate_radps=est.yaw_rate_radps, accel_mps2=est.accel_mps2, speed_mps=est.speed_mps,
        mass_N=forces.mass_N, gravity_N=forces.gravity_N, friction_N=forces.friction_N,
        demand_N=forces.demand_N, motor_force_N=forces.motor_force_N, restart=est.restart,
    )


def improved_reference(chunk: SampleChunk, config: Config | None = None,
                       estimator: ImprovedEstimator | None = None) -> SimpleNamespace:
    """The improved estimator's estimates, flags and assist forces for ``chunk``."""
    config = config or Config()
    est = (estimator or ImprovedEstimator(config)).process(chunk)
    forces = assist_for(est, np.asarray(chunk.wheel_speed_mps, float), config)
    return SimpleNamespace(
        gravity_mps2=est.gravity_mps2, a_lpf_mps2=est.a_lpf_mps2, speed_mps=est.speed_mps,
        roll_rad=est.roll_rad, pitch_rad=est.pitch_rad, yaw_rate_radps=est.yaw_rate_radps,
        accel_mps2=est.accel_mps2, mass_N=forces.mass_N, gravity_N=forces.gravity_N,
        friction_N=forces.friction_N, demand_N=forces.demand_N,
        motor_force_N=forces.motor_force_N, restart=est.restart, still=est.still,
        calibrating=est.calibrating,
    )
