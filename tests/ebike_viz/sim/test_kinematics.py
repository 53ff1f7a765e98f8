"""The IMU signals against closed forms and against numerical differentiation of the 3-D motion."""

from __future__ import annotations

import numpy as np
import pytest

from ebike_viz.frames import GRAVITY_MPS2 as G
from ebike_viz.frames import paper_accel, paper_gyro, world_from_bike
from ebike_viz.sim import simulate
from ebike_viz.sim.kinematics import body_rates, specific_force
from ebike_viz.sim.route import Route, Segment

LEVER = np.array([0.5, 0.0, 0.55])


def _still(pitch: float, roll: float = 0.0, n: int = 4) -> dict[str, np.ndarray]:
    z = np.zeros(n)
    return dict(roll=z + roll, pitch=z + pitch, speed=z, accel=z, pitch_rate=z, yaw_rate=z)


def test_still_on_a_slope_reads_gravity_only() -> None:
    psi = np.radians(6.0)
    k = _still(psi)
    w, wd = body_rates(k["roll"], k["pitch"], *(np.zeros(4),) * 6)
    f = specific_force(**k, omega=w, omega_dot=wd, lever_m=LEVER)
    assert np.allclose(w, 0)
    assert np.allclose(f, [G * np.sin(psi), 0.0, G * np.cos(psi)])


def test_still_leaning_right_puts_gravity_on_the_left_axis() -> None:
    theta = np.radians(10.0)
    k = _still(0.0, theta)
    w, wd = body_rates(k["roll"], k["pitch"], *(np.zeros(4),) * 6)
    f = specific_force(**k, omega=w, omega_dot=wd, lever_m=LEVER)
    assert np.allclose(f, [0.0, G * np.sin(theta), G * np.cos(theta)])


def test_constant_acceleration_on_the_level() -> None:
    n = 5
    z = np.zeros(n)
    w, wd = body_rates(z, z, z, z, z, z, z, z)
    f = specific_force(z, z, np.linspace(0, 4, n), z + 1.5, z, z, w, wd, LEVER)
    assert np.allclose(f, [1.5, 0.0, G])


def test_steady_balanced_right_turn() -> None:
    v, radius = 5.0, 15.0
    yaw_rate = -v / radius  # right turn
    theta = np.arctan(-v * yaw_rate / G)  # leans right
    assert theta > 0
    one = np.ones(1)
    w, wd = body_rates(theta * one, 0 * one, 0 * one, 0 * one, yaw_rate * one, 0 * one, 0 * one,
                       0 * one)
    assert np.allclose(w, [[0.0, np.sin(theta) * yaw_rate, np.cos(theta) * yaw_rate]])
    assert np.allclose(wd, 0)
    # at the contact point the turn is balanced: no lateral specific force, up reads g / cos θ
    f0 = specific_force(theta * one, 0 * one, v * one, 0 * one, 0 * one, yaw_rate * one, w, wd,
                        np.zeros(3))
    assert np.allclose(f0, [[0.0, 0.0, G / np.cos(theta)]])
    # the IMU ahead of the axle also feels the centripetal pull towards the turn's centre
    f = specific_force(theta * one, 0 * one, v * one, 0 * one, 0 * one, yaw_rate * one, w, wd,
                       LEVER)
    assert f[0, 0] == pytest.approx(-LEVER[0] * yaw_rate**2, rel=1e-9)


def _trajectory(t: np.ndarray) -> dict[str, np.ndarray]:
    """A smooth ride with everything moving at once, closed-form Euler angles and speed."""
    v = 5.0 + 1.5 * np.sin(0.7 * t)
    a = 1.05 * np.cos(0.7 * t)
    yaw = 0.3 * np.sin(0.5 * t) + 0.1 * t
    yaw_rate = 0.15 * np.cos(0.5 * t) + 0.1
    yaw_acc = -0.075 * np.sin(0.5 * t)
    pitch = 0.05 * np.sin(0.9 * t)
    pitch_rate = 0.045 * np.cos(0.9 * t)
    pitch_acc = -0.0405 * np.sin(0.9 * t)
    roll = 0.2 * np.sin(1.3 * t) + 0.05
    roll_rate = 0.26 * np.cos(1.3 * t)
    roll_acc = -0.338 * np.sin(1.3 * t)
    return dict(v=v, a=a, yaw=yaw, yaw_rate=yaw_rate, yaw_acc=yaw_acc, pitch=pitch,
                pitch_rate=pitch_rate, pitch_acc=pitch_acc, roll=roll, roll_rate=roll_rate,
                roll_acc=roll_acc)


def test_imu_signals_match_numerical_derivatives_of_the_motion() -> None:
    """Gyro = vee(Rᵀ·Ṙ) and specific force = Rᵀ·(p̈ − g) of p = P + R·r, by finite differences."""
    h = 1e-4
    t = np.arange(0.0, 6.0, h)
    x = _trajectory(t)
    R = world_from_bike(x["roll"], x["pitch"], x["yaw"])
    tangent = R[:, :, 0]  # the bike's forward axis is the contact point's direction of motion
    P = np.concatenate([[np.zeros(3)], np.cumsum(0.5 * (x["v"][1:, None] * tangent[1:]
                                                       + x["v"][:-1, None] * tangent[:-1]) * h, axis=0)])
    p = P + R @ LEVER
    p_dd = (p[4:] - 2 * p[2:-2] + p[:-4]) / (4 * h * h)
    R_dot = (R[3:-1] - R[1:-3]) / (2 * h)
    omega_num = np.einsum("nji,njk->nik", R[2:-2], R_dot)  # skew(ω) = Rᵀ·Ṙ
    omega_num = np.stack([omega_num[:, 2, 1], omega_num[:, 0, 2], omega_num[:, 1, 0]], axis=-1)

    w, wd = body_rates(x["roll"], x["pitch"], x["roll_rate"], x["pitch_rate"], x["yaw_rate"],
                       x["roll_acc"], x["pitch_acc"], x["yaw_acc"])
    f = specific_force(x["roll"], x["pitch"], x["v"], x["a"], x["pitch_rate"], x["yaw_rate"], w,
                       wd, LEVER)
    f_num = np.einsum("nji,nj->ni", R[2:-2], p_dd + np.array([0.0, 0.0, G]))
    sel = slice(None, None, 50)
    assert np.allclose(w[2:-2][sel], omega_num[sel], atol=1e-6)
    assert np.allclose(f[2:-2][sel][10:-10], f_num[sel][10:-10], atol=2e-3)
    wd_num = (w[4:] - w[:-4]) / (4 * h)
    assert np.allclose(wd[2:-2][sel], wd_num[sel], atol=1e-5)


def test_route_heading_and_slope_are_smooth_and_add_up() -> None:
    route = Route([Segment(100, 0.0, 0.0, 20), Segment(20, -np.pi / 2, 0.0, 20),
                   Segment(200, 0.0, np.arctan(0.06), 25)])
    s = np.linspace(0, 400, 40001)
    road = route.at(s)
    assert road.heading_rad[-1] == pytest.approx(-np.pi / 2)
    assert road.slope_rad[-1] == pytest.approx(np.arctan(0.06))
    # derivatives are the derivatives (and nothing jumps)
    ds = s[1] - s[0]
    assert np.allclose(np.gradient(road.heading_rad, ds), road.curvature_1pm, atol=1e-4)
    assert np.allclose(np.gradient(road.curvature_1pm, ds), road.dcurvature_1pm2, atol=1e-3)
    assert np.allclose(np.gradient(road.slope_rad, ds), road.dslope_1pm, atol=1e-5)
    assert np.allclose(np.gradient(road.dslope_1pm, ds), road.d2slope_1pm2, atol=1e-4)
    assert np.max(np.abs(np.diff(road.slope_rad))) < 1e-4


def test_repeating_route_ramps_back_instead_of_jumping() -> None:
    route = Route([Segment(100, np.pi, np.arctan(0.05), 20)], repeat=True)
    s = np.linspace(0, 300, 30001)
    road = route.at(s)
    assert np.max(np.abs(np.diff(road.slope_rad))) < 1e-4
    assert road.heading_rad[-1] == pytest.approx(3 * np.pi)


def test_the_signals_carry_what_the_papers_model_ignores() -> None:
    """Residual of eq. (5) with the paper's centrifugal model on the true states: not zero."""
    sim = simulate("paper", duration_s=70, rate_hz=100, seed=1, assist_mode="off")
    k, r = sim.ride.kin, sim.ride.ride
    a_s = paper_accel(k.specific_force_mps2)
    w1 = paper_gyro(k.gyro_radps)[:, 0]
    th, ps = k.roll_rad, k.pitch_rad
    g_s = np.stack([-G * np.cos(th) * np.cos(ps), G * np.sin(th) * np.cos(ps), -G * np.sin(ps)], -1)
    ell = 0.5
    model = g_s + np.stack([0 * w1, r.speed_mps * w1, -r.accel_mps2 + ell * w1**2], -1)
    residual = a_s - model
    turning = np.abs(k.yaw_rate_radps) > 0.2
    # a_cx: in a balanced turn the up axis reads about g / cos θ, which the paper drops
    assert np.max(np.abs(residual[turning, 0])) > 0.2
    # sideways: the IMU's height times the roll acceleration (sway), and ℓ·φ̈ entering a turn
    assert np.sqrt(np.mean(residual[:, 1] ** 2)) > 0.1
    # the yaw rate is not ω1 while leaning
    assert np.max(np.abs(w1 - k.yaw_rate_radps)[turning]) > 0.01
