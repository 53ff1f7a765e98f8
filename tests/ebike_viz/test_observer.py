from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from ebike_viz.assist import assist_for
from ebike_viz.config import Config, ObserverConfig, config_from_dict
from ebike_viz.estimators.base import Estimates
from ebike_viz.estimators.paper import PaperObserver, butterworth_poles, design_gains, n_matrix
from ebike_viz.frames import GRAVITY_MPS2, paper_accel, paper_gyro
from tests.ebike_viz.observer_reference import chunk_of as make_chunk
from tests.ebike_viz.observer_reference import (
    continuous_observer,
    random_ride,
    rk4_observer,
    slice_chunk,
    still_specific_force,
)

G = GRAVITY_MPS2


def sorted_poles(values):
    return np.array(sorted(np.asarray(values), key=lambda z: (round(z.real, 9), z.imag)))


@pytest.mark.parametrize(("alpha", "radius"), [(1.0, 1.0), (2.0, 0.7), (0.5, 3.0)])
def test_gains_place_butterworth_poles(alpha, radius):
    g = design_gains(alpha, radius, 0.5)
    np.testing.assert_allclose(
        sorted_poles(np.linalg.eigvals(g.La)), sorted_poles(butterworth_poles(2, radius)), atol=1e-12
    )
    np.testing.assert_allclose(
        sorted_poles(np.linalg.eigvals(n_matrix(alpha) + g.Lb @ np.array([[1, -1, 0], [0, 0, 1]]))),
        sorted_poles(butterworth_poles(3, radius)),
        atol=1e-9,
    )
    # The full error dynamics (15) are block upper-triangular: their eigenvalues are
    # the union of both patterns whatever ω1, ω2.
    E = g.error_matrix(0.7, -0.4)
    np.testing.assert_allclose(
        sorted_poles(np.linalg.eigvals(E)),
        sorted_poles(np.concatenate([butterworth_poles(2, radius), butterworth_poles(3, radius)])),
        atol=1e-9,
    )


def test_butterworth_poles_are_the_textbook_ones():
    np.testing.assert_allclose(
        sorted_poles(butterworth_poles(3, 1.0)),
        sorted_poles([-1, -0.5 - 0.8660254037844386j, -0.5 + 0.8660254037844386j]),
    )
    assert np.all(np.abs(butterworth_poles(5, 2.0)) == pytest.approx(2.0))


def test_error_dynamics_of_the_paper_match_the_gains():
    """A + L·C of the paper, built from A, L_Ω, L̄, C, equals [[L̄_a, M], [0, N + L̄_b R]]."""
    g = design_gains(1.0, 1.0, 0.5)
    w = np.array([0.3, -0.2, 0.5])
    f = continuous_observer(g, np.zeros(3), w, 0.0)
    # the affine map's linear part, column by column
    base = f(np.zeros(5))
    linear = np.column_stack([f(np.eye(5)[i]) - base for i in range(5)])
    np.testing.assert_allclose(linear, g.error_matrix(w[0], w[1]), atol=1e-12)


@pytest.mark.parametrize("steps_us", [(5000,), (5000, 5001, 4999, 20000), (1000, 1000, 3333)])
def test_discrete_update_matches_fine_step_integration(steps_us):
    rng = np.random.default_rng(7)
    chunk = random_ride(rng, 240, step_us=steps_us)
    est = PaperObserver(Config()).process(chunk)
    ref = rk4_observer(chunk, design_gains(1.0, 1.0, 0.5), est.state[0])
    np.testing.assert_allclose(est.state, ref, atol=1e-10)


def test_fast_poles_and_long_steps_match_too():
    rng = np.random.default_rng(8)
    cfg = Config(observer=ObserverConfig(alpha_rad_s=4.0, pole_radius_rad_s=8.0))
    chunk = random_ride(rng, 120, step_us=(20000, 50000))
    est = PaperObserver(cfg).process(chunk)
    ref = rk4_observer(chunk, design_gains(4.0, 8.0, 0.5), est.state[0], substeps=400)
    np.testing.assert_allclose(est.state, ref, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(
    sizes=st.lists(st.integers(1, 700), min_size=1, max_size=40),
    seed=st.integers(0, 2**16),
    jitter=st.booleans(),
)
def test_chunking_does_not_change_the_estimates(sizes, seed, jitter):
    rng = np.random.default_rng(seed)
    n = 2500
    chunk = random_ride(rng, n, step_us=(1000, 1001, 999) if jitter else (1000,))
    whole = PaperObserver(Config()).process(chunk)
    obs = PaperObserver(Config())
    parts, i, k = [], 0, 0
    while i < n:
        size = sizes[k % len(sizes)]
        parts.append(obs.process(slice_chunk(chunk, slice(i, i + size))))
        i += size
        k += 1
    for name in ("state", "roll_rad", "pitch_rad", "yaw_rate_radps", "accel_mps2"):
        got = np.concatenate([getattr(p, name) for p in parts])
        np.testing.assert_allclose(got, getattr(whole, name), atol=1e-9, rtol=0, err_msg=name)
    np.testing.assert_allclose(
        assist_for(Estimates.concat(parts), chunk.wheel_speed_mps, Config()).motor_force_N,
        assist_for(whole, chunk.wheel_speed_mps, Config()).motor_force_N, atol=1e-6, rtol=0)


def test_one_sample_at_a_time_equals_one_chunk():
    rng = np.random.default_rng(3)
    chunk = random_ride(rng, 400, step_us=(2000, 2001))
    whole = PaperObserver(Config()).process(chunk)
    obs = PaperObserver(Config())
    single = np.concatenate([obs.process(slice_chunk(chunk, slice(i, i + 1))).state for i in range(400)])
    np.testing.assert_allclose(single, whole.state, atol=1e-9, rtol=0)


def test_long_ride_in_one_call_equals_blocks():
    """More samples than one internal block, across cumulative-product blocks too."""
    rng = np.random.default_rng(11)
    chunk = random_ride(rng, 40_000, step_us=(1000, 1002))
    whole = PaperObserver(Config()).process(chunk)
    obs = PaperObserver(Config())
    parts = [obs.process(slice_chunk(chunk, slice(i, i + 3001))).state for i in range(0, 40_000, 3001)]
    np.testing.assert_allclose(np.concatenate(parts), whole.state, atol=1e-9, rtol=0)


def test_initialises_from_the_first_accelerometer_sample():
    f = still_specific_force(0.05, 0.1)
    chunk = make_chunk([0], f, [0, 0, 0], [1.5])
    est = PaperObserver(Config()).process(chunk)
    np.testing.assert_allclose(est.state[0], [*paper_accel(f[None])[0], 0.0, 1.5])
    assert est.restart[0]


def test_gap_within_limit_is_bridged_exactly():
    rng = np.random.default_rng(5)
    chunk = random_ride(rng, 200, step_us=(5000,))
    chunk.time_ns[120:] += 300_000_000  # 0.3 s of lost frames before sample 120
    est = PaperObserver(Config()).process(chunk)
    assert not est.restart[1:].any()
    ref = rk4_observer(chunk, design_gains(1.0, 1.0, 0.5), est.state[0], substeps=60)
    np.testing.assert_allclose(est.state, ref, atol=1e-9)


def test_gap_beyond_limit_and_reboot_restart_the_observer():
    rng = np.random.default_rng(6)
    chunk = random_ride(rng, 300, step_us=(5000,))
    chunk.time_ns[100:] += 2_000_000_000  # 2 s outage > max_gap_s = 0.5
    chunk.segment[200:] = 1  # firmware reboot
    est = PaperObserver(Config()).process(chunk)
    assert np.flatnonzero(est.restart).tolist() == [0, 100, 200]
    a_s = paper_accel(chunk.accel_mps2[200])
    w1 = paper_gyro(chunk.gyro_radps[200])[0]
    v = chunk.wheel_speed_mps[200]
    expected = [a_s[0], a_s[1] - v * w1, a_s[2] - 0.5 * w1 * w1, 0.0, v]
    np.testing.assert_allclose(est.state[200], expected)


def test_still_on_a_constant_slope():
    slope = np.radians(4.0)
    f = still_specific_force(0.0, slope)
    n = 200 * 30
    chunk = make_chunk(np.arange(n) * 5_000_000, f, [0, 0, 0], [0.0])
    obs = PaperObserver(Config())
    obs.set_state([-G, 0, 0, 0, 0], time_ns=-5_000_000)  # starts believing it is level
    est = obs.process(chunk)
    assert np.degrees(est.pitch_rad[-1]) == pytest.approx(4.0, abs=1e-4)
    assert est.roll_rad[-1] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(est.state[-1], [*paper_accel(f[None])[0], 0, 0], atol=1e-5)
    assert est.accel_mps2[-1] == pytest.approx(0.0, abs=1e-5)
    # gravity compensation M'·g·sin ψ (no assist when still: min speed)
    forces = assist_for(est, chunk.wheel_speed_mps, Config())
    assert forces.gravity_N[-1] == pytest.approx(0.9 * 96 * G * np.sin(slope), rel=1e-5)
    assert forces.motor_force_N[-1] == 0.0


def test_constant_acceleration_on_level_ground():
    a = 0.8
    n = 200 * 40
    t = np.arange(n) * 5_000_000
    speed = 1.0 + a * t * 1e-9
    chunk = make_chunk(t, [a, 0.0, G], [0, 0, 0], speed)
    est = PaperObserver(Config()).process(chunk)
    tail = slice(-200, None)
    np.testing.assert_allclose(est.accel_mps2[tail], a, atol=1e-5)  # held-input ramp offset
    np.testing.assert_allclose(est.state[tail, 3], a, atol=1e-4)  # a_lpf → a
    np.testing.assert_allclose(est.pitch_rad[tail], 0.0, atol=1e-6)
    # the wheel speed is held at its end-of-interval value: v̂ leads a ramp by a·h/2
    np.testing.assert_allclose(est.speed_mps[tail], speed[tail] + a * 0.0025, atol=1e-4)
    expected_mass = 0.244 * 96 * a
    forces = assist_for(est, chunk.wheel_speed_mps, Config())
    np.testing.assert_allclose(forces.mass_N[tail], expected_mass, rtol=1e-5)


def steady_turn_inputs(v: float, yaw_rate: float, ell: float):
    """A steady level turn with the balance lean, IMU on the ground ℓ ahead of the contact point."""
    lean = -np.arctan(v * yaw_rate / G)  # roll > 0 = leaning right; a left turn leans left
    # specific force in the heading frame (forward, left, up): centripetal acceleration of the
    # IMU point (radius vector from the turn centre) minus gravity
    f_level = np.array([-ell * yaw_rate**2, v * yaw_rate, G])
    c, s = np.cos(lean), np.sin(lean)
    bike_from_level = np.array([[1, 0, 0], [0, c, s], [0, -s, c]])  # Rx(lean)ᵀ
    return lean, bike_from_level @ f_level, bike_from_level @ np.array([0, 0, yaw_rate])


def test_steady_turn_with_matching_lean_reaches_the_paper_models_equilibrium():
    v, r, ell = 5.0, 0.5, 0.5
    lean, f, w = steady_turn_inputs(v, r, ell)
    n = 200 * 60
    chunk = make_chunk(np.arange(n) * 5_000_000, f, w, [v])
    est = PaperObserver(Config()).process(chunk)
    # Equilibrium of eq. (11) for these held inputs: solve A x + û + L(Cx + v̂ − y) = 0.
    fun = continuous_observer(design_gains(1.0, 1.0, ell), paper_accel(f[None])[0],
                              paper_gyro(w[None])[0], v)
    base = fun(np.zeros(5))
    jac = np.column_stack([fun(np.eye(5)[i]) - base for i in range(5)])
    x_eq = np.linalg.solve(jac, -base)
    np.testing.assert_allclose(est.state[-1], x_eq, atol=1e-6)
    # yaw rate by eq. (16) is right; the lean is under-estimated by the centrifugal term along
    # X_s that the paper's â_c leaves out (≈ 0.8° here) — a model error, bounded:
    assert est.yaw_rate_radps[-1] == pytest.approx(r, rel=2e-3)
    roll_err = np.degrees(est.roll_rad[-1] - lean)
    assert 0.3 < abs(roll_err) < 1.5
    assert np.sign(est.roll_rad[-1]) == np.sign(lean) == -1  # left turn, leaning left
    # the same omission biases ĝ3 through the ω2·m1 − ω1·m2 rotation term (≈ 0.4° here)
    assert abs(np.degrees(est.pitch_rad[-1])) < 0.6


def test_errors_decay_at_the_designed_rate():
    """Start wrong on consistent still data; the error follows expm((A0 + L̄C)·t)·x̃0."""
    f = still_specific_force(0.1, 0.05)
    w = np.zeros(3)
    truth = np.array([*paper_accel(f[None])[0], 0.0, 0.0])
    n = 100 * 20
    t = np.arange(1, n + 1) * 10_000_000
    chunk = make_chunk(t, f, w, [0.0])
    obs = PaperObserver(Config())
    x0 = truth + np.array([0.5, -0.8, 1.0, 0.3, -0.4])
    obs.set_state(x0, time_ns=0)
    est = obs.process(chunk)
    err = est.state - truth
    E = design_gains(1.0, 1.0, 0.5).error_matrix(0.0, 0.0)
    for k in (50, 500, 1999):
        expected = scipy.linalg.expm(E * t[k] * 1e-9) @ (x0 - truth)
        np.testing.assert_allclose(err[k], expected, atol=1e-9)
    # slowest designed pole: Re = −ω_o/2 for the 3rd-order pattern
    norms = np.linalg.norm(err, axis=1)
    assert norms[-1] < 10 * norms[0] * np.exp(-0.5 * 20)


def test_pitching_up_is_followed_through_the_gyro():
    """g_s rotating under the gyro (eq. 4): consistent data starting right stays right."""
    n, dt, rate = 2000, 0.005, 0.15
    pitch = rate * dt * np.arange(n)  # nose up at 0.15 rad/s: a negative turn about "left"
    accel = np.array([still_specific_force(0.0, p) for p in pitch])
    chunk = make_chunk(np.arange(n) * 5_000_000, accel, [0.0, -rate, 0.0], [0.0])
    est = PaperObserver(Config()).process(chunk)
    np.testing.assert_allclose(est.pitch_rad, pitch, atol=1e-3)
    np.testing.assert_allclose(est.roll_rad, 0.0, atol=1e-4)  # L̄_a couples g1 lag into g2


def test_assist_ratio_at_the_stability_bound_is_rejected():
    with pytest.raises(ValueError, match="assist_ratio"):
        config_from_dict({"assist": {"assist_ratio": 26 / 96}})


def test_observer_module_is_pure():
    code = (
        "import sys, ebike_viz.estimators.paper, ebike_viz.assist, ebike_viz.frames;"
        "bad = [m for m in ('serial', 'rerun', 'mcap', 'firmware_bridge.transport',"
        " 'firmware_bridge.recording') if m in sys.modules];"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
