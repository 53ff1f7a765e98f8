"""The sign conventions of docs/observer.md, checked from physical situations."""

from __future__ import annotations

import numpy as np
import pytest

from ebike_viz.config import Config
from ebike_viz.estimators.paper import PaperObserver
from ebike_viz.frames import (
    GRAVITY_MPS2,
    paper_accel,
    paper_gyro,
    roll_pitch_from_gravity,
    world_from_bike,
    yaw_rate,
)
from tests.ebike_viz.observer_reference import chunk_of, still_specific_force


def settle(accel, gyro, seconds=40.0):
    n = int(seconds * 200)
    chunk = chunk_of(np.arange(n) * 5_000_000, accel, gyro, [0.0])
    return PaperObserver(Config()).process(chunk)


def test_still_and_level_gives_minus_g_on_x_s():
    # an accelerometer lying still and level reads +1 g up (protocol.md)
    a_s = paper_accel(np.array([[0.0, 0.0, GRAVITY_MPS2]]))[0]
    np.testing.assert_allclose(a_s, [-GRAVITY_MPS2, 0.0, 0.0])


def test_nose_up_five_degrees_gives_pitch_plus_five():
    f = still_specific_force(0.0, np.radians(5.0))
    assert f[0] > 0  # nose up: the forward axis tilts up, into the +1 g of specific force
    est = settle(f, [0, 0, 0])
    assert np.degrees(est.pitch_rad[-1]) == pytest.approx(5.0, abs=1e-6)


def test_leaning_right_gives_positive_roll():
    f = still_specific_force(np.radians(10.0), 0.0)
    assert f[1] > 0  # leaning right, the left axis tilts up
    roll, _ = roll_pitch_from_gravity(paper_accel(f[None]))
    assert np.degrees(roll[0]) == pytest.approx(10.0)
    est = settle(f, [0, 0, 0])
    assert est.roll_rad[-1] > 0


def test_turning_left_gives_positive_yaw_rate():
    gyro_up = np.array([[0.0, 0.0, 0.3]])  # counter-clockwise seen from above
    w = paper_gyro(gyro_up)
    assert yaw_rate(w, np.zeros(1), np.zeros(1))[0] == pytest.approx(0.3)


def test_world_from_bike_follows_the_paper_rotation_order():
    roll, pitch, yaw = 0.2, -0.1, 0.7
    R = world_from_bike(roll, pitch, yaw)
    gravity_bike = R.T @ np.array([0, 0, -GRAVITY_MPS2])
    g_s = paper_accel(-gravity_bike[None])[0]  # still: a_s = g_s
    expected = GRAVITY_MPS2 * np.array(
        [-np.cos(roll) * np.cos(pitch), np.sin(roll) * np.cos(pitch), -np.sin(pitch)]
    )
    np.testing.assert_allclose(g_s, expected, atol=1e-12)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)


def test_eq16_inverts_eq3():
    rng = np.random.default_rng(0)
    for _ in range(20):
        th, ps, dphi, dpsi, dth = rng.uniform(-0.5, 0.5, 5)
        w = np.array([
            dphi * np.cos(th) * np.cos(ps) + dpsi * np.sin(th),
            -dphi * np.sin(th) * np.cos(ps) + dpsi * np.cos(th),
            dphi * np.sin(ps) + dth,
        ])
        assert yaw_rate(w, th, ps) == pytest.approx(dphi)
