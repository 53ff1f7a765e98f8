"""Rigid-body kinematics of the bike and the IMU from the ride along the road.

Nothing here uses the observer's equations: the IMU signals are the exact
derivatives of a 3-D trajectory (docs/simulator.md, "Kinematics").

* The rear-wheel contact point P moves along the road: heading φ(s), slope
  ψ(s); its velocity is v·t̂, t̂ = (cψ·cφ, cψ·sφ, sψ) in the world frame
  (x east, y north, z up at the start).
* The bike frame (FLU, origin P) has attitude R = Rz(φ)·Ry(−ψ)·Rx(θ)
  (:func:`ebike_viz.frames.world_from_bike`): yaw → pitch → roll, with
  φ̇ = κ·v, φ̈ = κ′·v² + κ·a, ψ̇ = ψ′·v, ψ̈ = ψ″·v² + ψ′·a exact from the route,
  and the roll θ = θ_L + A·sin ϑ (lean plus the rider's sway at cadence
  frequency) with its rates from the loop's states (:mod:`ebike_viz.sim.dynamics`).
* Body rate ω from the Euler-angle rates, ω̇ its exact derivative.
* The IMU sits at r = (ℓ, 0, h) in the bike frame.  Its specific force is
  f = Rᵀ·P̈ + ω̇×r + ω×(ω×r) + Rᵀ·(0, 0, g) with Rᵀ·P̈ = Rx(θ)ᵀ·(a, v·cψ·φ̇, v·ψ̇).

Every function here is pointwise in time (causal): a window of samples gives
the same values as the whole ride.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ebike_viz.frames import GRAVITY_MPS2
from ebike_viz.sim.dynamics import Longitudinal
from ebike_viz.sim.route import Route


@dataclass(frozen=True, slots=True)
class Kinematics:
    """Attitude, rates and the ideal IMU signals, per sample; bike frame FLU unless noted."""

    roll_rad: np.ndarray  # θ, + leaning right
    pitch_rad: np.ndarray  # ψ, + nose up
    yaw_rad: np.ndarray  # φ, heading, + counter-clockwise from the start direction
    roll_rate_radps: np.ndarray  # θ̇
    pitch_rate_radps: np.ndarray  # ψ̇
    yaw_rate_radps: np.ndarray  # φ̇, + turning left
    gyro_radps: np.ndarray  # (n, 3) body rate ω
    angular_accel_radps2: np.ndarray  # (n, 3) ω̇
    specific_force_mps2: np.ndarray  # (n, 3) at the IMU


def body_rates(
    roll: np.ndarray, pitch: np.ndarray, roll_rate: np.ndarray, pitch_rate: np.ndarray,
    yaw_rate: np.ndarray, roll_acc: np.ndarray, pitch_acc: np.ndarray, yaw_acc: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Body rate ω and its derivative ω̇ (FLU, ``(n, 3)``) from the Euler angles and their rates.

    ω = (θ̇ + sψ·φ̇,  −cθ·ψ̇ + sθ·cψ·φ̇,  sθ·ψ̇ + cθ·cψ·φ̇) for R = Rz(φ)·Ry(−ψ)·Rx(θ).
    """
    st, ct, sp, cp = np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch)
    dr, dp, dy = roll_rate, pitch_rate, yaw_rate
    omega = np.stack([dr + sp * dy, -ct * dp + st * cp * dy, st * dp + ct * cp * dy], axis=-1)
    omega_dot = np.stack(
        [
            roll_acc + cp * dp * dy + sp * yaw_acc,
            st * dr * dp - ct * pitch_acc + ct * dr * cp * dy - st * sp * dp * dy
            + st * cp * yaw_acc,
            ct * dr * dp + st * pitch_acc - st * dr * cp * dy - ct * sp * dp * dy
            + ct * cp * yaw_acc,
        ],
        axis=-1,
    )
    return omega, omega_dot


def specific_force(
    roll: np.ndarray, pitch: np.ndarray, speed: np.ndarray, accel: np.ndarray,
    pitch_rate: np.ndarray, yaw_rate: np.ndarray, omega: np.ndarray, omega_dot: np.ndarray,
    lever_m: np.ndarray,
) -> np.ndarray:
    """Specific force (m/s², FLU, ``(n, 3)``) at the point ``lever_m`` = (ℓ, 0, h) of the bike frame."""
    st, ct, sp, cp = np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch)
    lateral = speed * cp * yaw_rate  # contact-point acceleration in the heading-pitch frame
    vertical = speed * pitch_rate
    g = GRAVITY_MPS2
    contact = np.stack(
        [accel + g * sp, ct * lateral + st * vertical + g * st * cp,
         -st * lateral + ct * vertical + g * ct * cp],
        axis=-1,
    )
    r = np.broadcast_to(np.asarray(lever_m, float), omega.shape)
    return contact + np.cross(omega_dot, r) + np.cross(omega, np.cross(omega, r))


def ride_kinematics(
    ride: Longitudinal, route: Route, *, lever_m: tuple[float, float, float]
) -> Kinematics:
    """Attitude and ideal IMU signals for ``ride`` on ``route``."""
    s, v, a = ride.distance_m, ride.speed_mps, ride.accel_mps2
    road = route.at(s)
    pitch = road.slope_rad
    yaw_rate = road.curvature_1pm * v
    yaw_acc = road.dcurvature_1pm2 * v * v + road.curvature_1pm * a
    pitch_rate = road.dslope_1pm * v
    pitch_acc = road.d2slope_1pm2 * v * v + road.dslope_1pm * a
    # θ = θ_L + A·sin ϑ and its first two derivatives
    sin_c, cos_c = np.sin(ride.crank_rad), np.cos(ride.crank_rad)
    amp, amp_rate, amp_acc = ride.sway_rad, ride.sway_rate_radps, ride.sway_accel_radps2
    crank_rate, crank_acc = ride.crank_rate_radps, ride.crank_accel_radps2
    roll = ride.lean_rad + amp * sin_c
    roll_rate = ride.lean_rate_radps + amp_rate * sin_c + amp * crank_rate * cos_c
    roll_acc = (
        ride.lean_accel_radps2 + amp_acc * sin_c + 2.0 * amp_rate * crank_rate * cos_c
        + amp * crank_acc * cos_c - amp * crank_rate**2 * sin_c
    )
    omega, omega_dot = body_rates(
        roll, pitch, roll_rate, pitch_rate, yaw_rate, roll_acc, pitch_acc, yaw_acc
    )
    force = specific_force(roll, pitch, v, a, pitch_rate, yaw_rate, omega, omega_dot,
                           np.asarray(lever_m, float))
    return Kinematics(roll, pitch, road.heading_rad, roll_rate, pitch_rate, yaw_rate, omega,
                      omega_dot, force)


def contact_position(distance_m: np.ndarray, route: Route) -> np.ndarray:
    """Position (m, ``(n, 3)``, world ENU from the start) of the contact point, integrated on the incline."""
    road = route.at(distance_m)
    cp = np.cos(road.slope_rad)
    tangent = np.stack([cp * np.cos(road.heading_rad), cp * np.sin(road.heading_rad),
                        np.sin(road.slope_rad)], axis=-1)
    position = np.zeros((distance_m.size, 3))
    if distance_m.size > 1:
        mid = 0.5 * (tangent[1:] + tangent[:-1])
        position[1:] = np.cumsum(np.diff(distance_m)[:, None] * mid, axis=0)
    return position
