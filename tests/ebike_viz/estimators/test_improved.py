"""The improved estimator: chunking, restarts, bias, mount calibration, kernel vs reference."""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, seed, settings
from hypothesis import strategies as st

from ebike_viz.config import Config, ConfigError, config_from_dict
from ebike_viz.estimators.base import Estimates
from ebike_viz.estimators.improved import ImprovedEstimates, ImprovedEstimator
from ebike_viz.frames import GRAVITY_MPS2, world_from_bike
from firmware_bridge.messages import Status
from tests.ebike_viz.estimators.improved_reference import ReferenceImproved

FIELDS = [f.name for f in dataclasses.fields(ImprovedEstimates)]


@dataclass(frozen=True)
class Chunk:
    time_ns: np.ndarray
    segment: np.ndarray
    accel_mps2: np.ndarray
    gyro_radps: np.ndarray
    wheel_speed_mps: np.ndarray
    status: np.ndarray

    def __len__(self) -> int:
        return int(self.time_ns.size)

    def part(self, sl: slice) -> Chunk:
        return Chunk(*(getattr(self, f.name)[sl] for f in dataclasses.fields(self)))


def ride(n: int = 4000, *, rate: int = 200, jitter: bool = False, seed_: int = 0,
         still_s: float = 4.0, tilt_deg: tuple[float, float] = (0.0, 0.0),
         bias: tuple[float, float, float] = (0.002, -0.001, 0.0015)) -> Chunk:
    """Still for ``still_s``, then riding straight: speeding up, lean and slope waves.

    Exact rigid-body signals for roll θ, pitch ψ and no yaw (docs/simulator.md,
    "Kinematics"; the IMU at the rear axle, so ``bike.sensor_to_rear_axle_m``
    terms are tiny here), plus white noise and a gyro bias.
    """
    rng = np.random.default_rng(seed_)
    period = 1_000_000_000 // rate
    steps = np.full(n, period)
    if jitter:
        steps += rng.integers(-period // 5, period // 5, n)
    t_ns = np.cumsum(steps).astype(np.int64)
    t = (t_ns - t_ns[0]) * 1e-9
    moving = np.clip(t - still_s, 0.0, None)
    on = moving > 0
    roll, roll_rate = ride_roll(moving)
    pitch, pitch_rate = 0.03 * np.sin(0.2 * moving), 0.006 * np.cos(0.2 * moving) * on
    accel = np.where(on & (moving < 4.0), 1.5, 0.0)
    speed = np.minimum(moving * 1.5, 6.0)
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    f = np.stack([GRAVITY_MPS2 * sp + accel, GRAVITY_MPS2 * sr * cp + sr * speed * pitch_rate,
                  GRAVITY_MPS2 * cr * cp + cr * speed * pitch_rate], axis=1)
    w = np.stack([roll_rate, -cr * pitch_rate, sr * pitch_rate], axis=1)
    f = f + rng.normal(0.0, 0.05, f.shape)
    w = w + np.array(bias) + rng.normal(0.0, 0.005, w.shape)
    if tilt_deg != (0.0, 0.0):
        r = world_from_bike(np.radians(tilt_deg[0]), np.radians(tilt_deg[1]), 0.0)
        f, w = f @ r, w @ r  # the IMU turned by r measures rᵀ·v
    stale = speed < 0.1
    wheel = np.where(stale, 0.0, speed)
    status = np.where(stale, int(Status.SPEED_STALE), 0).astype(np.uint8)
    return Chunk(t_ns, np.zeros(n, np.int32), f, w, wheel, status)


def ride_roll(moving: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Roll and its rate in ride(): 0.15·sin(0.7·t') once moving."""
    on = moving > 0
    return 0.15 * np.sin(0.7 * moving) * on, 0.105 * np.cos(0.7 * moving) * on


def with_faults(c: Chunk) -> Chunk:
    """A bridged gap, a long gap (restart), a reboot segment and time stepping back."""
    t = c.time_ns.copy()
    seg = c.segment.copy()
    n = t.size
    t[n // 4:] += 300_000_000  # 0.3 s: bridged
    t[n // 2:] += 900_000_000  # long gap: restart
    seg[3 * n // 4:] = 1  # reboot
    t[7 * n // 8:] -= 2_000_000_000  # backwards: restart
    return dataclasses.replace(c, time_ns=t, segment=seg)


def run_chunked(c: Chunk, cuts: list[int], config: Config | None = None) -> Estimates:
    est = ImprovedEstimator(config or Config())
    bounds = [0, *sorted(set(cuts)), len(c)]
    parts = [est.process(c.part(slice(a, b))) for a, b in itertools.pairwise(bounds)]
    return ImprovedEstimates.concat(parts)


def assert_same(a: Estimates, b: Estimates, tol: float) -> None:
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        if x.dtype == bool:
            np.testing.assert_array_equal(x, y, err_msg=name)
        else:
            np.testing.assert_allclose(x, y, rtol=0, atol=tol, err_msg=name)


BASE = with_faults(ride(3000, jitter=True, seed_=3))
WHOLE = run_chunked(BASE, [])


@seed(20261215)
@settings(max_examples=40, deadline=None)
@given(st.lists(st.integers(1, len(BASE) - 1), max_size=30), st.booleans())
def test_chunking_does_not_change_the_estimates(cuts: list[int], singles: bool) -> None:
    if singles:  # plus a stretch of one-sample chunks
        cuts = cuts + list(range(1000, 1040))
    assert_same(run_chunked(BASE, cuts), WHOLE, 1e-9)


def test_chunking_with_equal_steps() -> None:
    c = ride(2000, seed_=5)
    assert_same(run_chunked(c, list(range(0, 2000, 7))), run_chunked(c, []), 1e-9)


def test_restarts_gap_backwards_and_new_segment() -> None:
    n = len(BASE)
    restart = WHOLE.restart
    expected = {0, n // 2, 3 * n // 4, 7 * n // 8}
    assert set(np.flatnonzero(restart).tolist()) == expected  # the 0.3 s gap is bridged
    # at a restart the filter starts from the accelerometer, as a fresh estimator would
    est = ImprovedEstimator(Config())
    first = est.process(BASE.part(slice(0, n // 2)))
    cal = est.calibration
    after = est.process(BASE.part(slice(n // 2, n // 2 + 1)))
    assert after.restart[0]
    fresh = ImprovedEstimator(Config(), calibration=dataclasses.replace(cal, state="given"))
    np.testing.assert_allclose(after.gravity_mps2, fresh.process(
        BASE.part(slice(n // 2, n // 2 + 1))).gravity_mps2, atol=1e-12)
    # the calibration survives the restart
    assert est.calibration.state == cal.state == "calibrated"
    np.testing.assert_array_equal(est.calibration.rotation, cal.rotation)
    np.testing.assert_array_equal(est.calibration.gyro_bias_radps, cal.gyro_bias_radps)
    assert first.calibrating[0] and not first.calibrating[-1]


def test_still_and_level_reads_zero_and_learns_the_bias() -> None:
    bias = (0.003, -0.002, 0.001)
    c = ride(4000, still_s=100.0, bias=bias, seed_=7)  # 20 s standing
    est = ImprovedEstimator(Config())
    e = est.process(c)
    late = slice(2000, None)
    # accelerometer noise 0.05 m/s² reaches pitch through the speed channel only
    for angle in (e.roll_rad[late], e.pitch_rad[late]):
        assert np.sqrt(np.mean(np.degrees(angle) ** 2)) < 0.06
        assert np.max(np.abs(np.degrees(angle))) < 0.15
    yaw = e.yaw_rate_radps[late]  # gyro noise 0.005 rad/s through the 3 Hz low-pass
    assert abs(np.mean(yaw)) < 3e-4 and np.sqrt(np.mean(yaw**2)) < 0.0015
    cal = est.calibration
    np.testing.assert_allclose(cal.gyro_bias_radps, bias, atol=3e-4)
    assert cal.bias_samples > 3000 and cal.state == "calibrated"
    assert e.still[late].all()


def test_a_mount_tilt_is_calibrated_away() -> None:
    c = ride(6000, tilt_deg=(2.0, 3.0), seed_=11)
    est = ImprovedEstimator(Config())
    e = est.process(c)
    roll, pitch, _ = est.calibration.mount_deg
    assert roll == pytest.approx(2.0, abs=0.05) and pitch == pytest.approx(3.0, abs=0.05)
    assert est.calibration.state == "calibrated" and est.calibration.time_ns is not None
    t = (c.time_ns - c.time_ns[0]) * 1e-9
    moving = np.clip(t - 4.0, 0.0, None)
    err_roll = np.degrees(e.roll_rad - ride_roll(moving)[0])
    err_pitch = np.degrees(e.pitch_rad - 0.03 * np.sin(0.2 * moving))
    late = t > 12.0
    assert np.sqrt(np.mean(err_roll[late] ** 2)) < 0.5
    assert np.sqrt(np.mean(err_pitch[late] ** 2)) < 0.3
    # uncalibrated, the tilt stays in the estimates
    given = Config(improved=dataclasses.replace(Config().improved, mount_calibration="given"))
    raw = ImprovedEstimator(given).process(c)
    assert abs(np.mean(np.degrees(raw.pitch_rad[t < 3.0])) - 3.0) < 0.2


def test_a_stored_calibration_is_used_from_the_first_sample() -> None:
    c = ride(600, tilt_deg=(2.0, 3.0), still_s=100.0, seed_=13)
    config = config_from_dict({"improved": {"mount_calibration": "given", "mount_roll_deg": 2.0,
                                            "mount_pitch_deg": 3.0}})
    est = ImprovedEstimator(config)
    e = est.process(c)
    # the same samples from an IMU mounted straight, with the identity given: same estimates
    straight = ImprovedEstimator(config_from_dict({"improved": {"mount_calibration": "given"}}))
    assert_same(e, straight.process(ride(600, still_s=100.0, seed_=13)), 1e-9)
    assert not e.calibrating.any() and est.calibration.state == "given"
    again = ImprovedEstimator(Config(), calibration=est.calibration)
    assert again.calibration.mount_deg == pytest.approx((2.0, 3.0, 0.0), abs=1e-9)
    assert "mount_pitch_deg = 3.0" in est.calibration.to_toml()


def test_bad_improved_config_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"improved\.mount_calibration"):
        config_from_dict({"improved": {"mount_calibration": "sometimes"}})
    with pytest.raises(ConfigError, match=r"improved\.speed_pole_radius_rad_s"):
        config_from_dict({"improved": {"speed_pole_radius_rad_s": 0.0}})


def test_kernel_equals_the_python_reference_on_a_short_ride() -> None:
    from ebike_viz.sim import simulate
    from firmware_bridge.decoders.ebike_v1 import EbikeV1Decoder

    config = Config()
    sim = simulate("paper", duration_s=14.0, rate_hz=100, seed=4, faults="reboot=9")
    s = EbikeV1Decoder(mount=config.imu_mount).feed(sim.stream.data).samples
    stale = (s.status & int(Status.SPEED_STALE)) != 0
    chunk = Chunk(s.time_ns, s.segment, s.accel_mps2, s.gyro_radps, s.wheel_speed_mps, s.status)
    e = ImprovedEstimator(config).process(chunk)
    ref = ReferenceImproved(config)
    rows = [ref.step(int(s.time_ns[k]), int(s.segment[k]), s.accel_mps2[k], s.gyro_radps[k],
                     float(s.wheel_speed_mps[k]), bool(stale[k])) for k in range(len(s))]
    assert e.restart.sum() == 2 and stale.any() and (~stale).any()
    np.testing.assert_array_equal(e.restart, [r["restart"] for r in rows])
    for name, key in (("roll_rad", "roll"), ("pitch_rad", "pitch"), ("yaw_rate_radps", "yaw"),
                      ("accel_mps2", "accel"), ("speed_mps", "v"), ("a_lpf_mps2", "a_lpf")):
        np.testing.assert_allclose(getattr(e, name), [r[key] for r in rows], rtol=0, atol=1e-12,
                                   err_msg=name)
    np.testing.assert_allclose(e.gravity_mps2, [r["g"] for r in rows], rtol=0, atol=1e-12)
