from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ebike_viz.assist import assist_command
from ebike_viz.config import Config
from ebike_viz.frames import GRAVITY_MPS2 as G


def command(accel, pitch_deg, speed, **assist):
    cfg = Config()
    a = dataclasses.replace(cfg.assist, **assist)
    x3 = -G * np.sin(np.radians(np.atleast_1d(pitch_deg)))
    return assist_command(np.atleast_1d(accel), x3, np.atleast_1d(speed), assist=a, bike=cfg.bike)


def test_three_parts_of_eq2():
    f = command(0.5, 3.0, 5.0)
    m_eff = 0.9 * 96
    assert f.mass_N[0] == pytest.approx(0.244 * 96 * 0.5)
    assert f.gravity_N[0] == pytest.approx(m_eff * G * np.sin(np.radians(3)))
    assert f.friction_N[0] == pytest.approx(0.015 * m_eff * G * np.cos(np.radians(3)))
    assert f.demand_N[0] == pytest.approx(f.mass_N[0] + f.gravity_N[0] + f.friction_N[0])
    assert f.motor_force_N[0] == pytest.approx(f.demand_N[0])


def test_limits():
    assert command(0.5, 3.0, 0.2).motor_force_N[0] == 0.0  # below min speed
    assert command(-1.0, -3.0, 5.0).motor_force_N[0] == 0.0  # no regen by default
    regen = command(-1.0, -3.0, 5.0, allow_regen=True)
    assert regen.motor_force_N[0] == pytest.approx(regen.demand_N[0]) and regen.demand_N[0] < 0
    assert command(5.0, 15.0, 5.0).motor_force_N[0] == 120.0  # max force
    assert command(-50.0, 0, 5.0, allow_regen=True).motor_force_N[0] == -120.0


def test_friction_is_never_nan_when_the_estimate_exceeds_g():
    cfg = Config()
    f = assist_command(np.zeros(1), np.array([-1.2 * G]), np.ones(1) * 5, assist=cfg.assist,
                       bike=cfg.bike)
    assert f.friction_N[0] == 0.0
