"""Ride scenarios: a target speed over time, a route over distance, rider and sensor models.

A scenario is a TOML file (docs/simulator.md, "Scenario files"); the built-in
ones live in ``ebike_viz/sim/scenarios/``.  :func:`load_scenario` takes a
built-in name or a path and validates every key, naming the bad one in a
:class:`ScenarioError`.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ebike_viz.config import typed_table
from ebike_viz.errors import ScenarioError
from ebike_viz.sim.route import Route, Segment

ACCEL_RANGES_G = (2, 4, 8, 16)
GYRO_RANGES_DPS = (245, 500, 2000)


@dataclass(frozen=True, slots=True)
class RiderModel:
    """The rider: a PI speed tracker whose pedal force pulses at twice the cadence."""

    cadence_rpm: float = 75.0  # crank speed once in gear
    gear_speed_mps: float = 3.0  # below this the cadence falls with speed (low gear)
    ripple: float = 0.7  # pedal force = mean·(1 − ripple·cos 2ϑ)
    kp_per_s: float = 0.8  # force per kg per m/s of speed error
    ki_per_s2: float = 0.15  # force per kg per m of integrated speed error
    max_force_N: float = 300.0  # strongest push at the wheel
    max_power_W: float = 450.0  # pedal force ≤ max_power / speed
    start_force_N: float = 100.0  # the push-off from standstill (below 1 m/s)
    coast_band_N: float = 15.0  # wanted force in (−band, 0]: coast; below: brake
    max_brake_mps2: float = 3.5  # strongest braking deceleration
    sway_deg: float = 1.5  # roll sway amplitude at cadence frequency at sway_force_N
    sway_force_N: float = 150.0
    lean_bandwidth_hz: float = 1.0  # lean follows turn balance through this smoothing


@dataclass(frozen=True, slots=True)
class VehicleModel:
    """Physical bike: what the ride really is (the observer's config may differ)."""

    mass_kg: float | None = None  # bike + rider; None: the config's total_mass_kg
    rolling_coeff: float = 0.008  # tyre rolling resistance (the assist assumes f_r)
    cda_m2: float = 0.5  # aerodynamic drag area, upright rider
    air_density_kgpm3: float = 1.2
    imu_forward_m: float | None = None  # ℓ; None: config.bike.sensor_to_rear_axle_m
    imu_height_m: float = 0.55  # IMU above the ground
    wheel_circumference_mm: int = 2100
    ticks_per_rev: int = 48  # encoder edges per wheel revolution


@dataclass(frozen=True, slots=True)
class SensorModel:
    """IMU errors.  Noise and vibration are RMS per axis; biases are 1σ of a per-ride draw."""

    accel_range_g: int = 4
    gyro_range_dps: int = 245
    accel_noise_mps2: float = 0.03  # white, chip frame
    gyro_noise_radps: float = 0.015  # white, chip frame
    vibration_mps2_per_mps: float = 0.15  # road vibration RMS (vertical) per m/s of speed
    gyro_vibration_radps_per_mps: float = 0.0025  # frame shake seen by the gyro
    vibration_band_hz: tuple[float, float] = (6.0, 40.0)
    accel_bias_mps2: float = 0.02  # residual after calibration
    gyro_bias_radps: float = 0.002
    shocks_per_km: float = 0.0  # road bumps (potholes, kerbs)
    shock_g: float = 1.5  # peak vertical shock at 5 m/s, grows with speed


@dataclass(frozen=True, slots=True)
class Scenario:
    """Everything that defines a ride except rate, seed, faults and the assist mode."""

    name: str
    description: str
    duration_s: float
    speed_t_s: np.ndarray  # knot times, s, increasing from 0
    speed_mps: np.ndarray  # target speed at the knots, m/s
    route: Route
    repeat: bool = True  # past the profile's (or route's) end, ride it again
    rider: RiderModel = field(default_factory=RiderModel)
    vehicle: VehicleModel = field(default_factory=VehicleModel)
    sensors: SensorModel = field(default_factory=SensorModel)

    @property
    def profile_s(self) -> float:
        return float(self.speed_t_s[-1])

    def target_speed(self, t_s: np.ndarray) -> np.ndarray:
        """Target speed (m/s) at times ``t_s``; the profile repeats when ``repeat``."""
        t = np.asarray(t_s, float)
        period = self.profile_s
        if self.repeat and period > 0:
            t = np.mod(t, period)
        return np.interp(t, self.speed_t_s, self.speed_mps)


def builtin_names() -> list[str]:
    """Names of the scenarios shipped in ``ebike_viz/sim/scenarios``."""
    folder = resources.files("ebike_viz.sim") / "scenarios"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A built-in scenario by name, or a scenario TOML file by path."""
    text_name = str(name_or_path)
    if text_name in builtin_names():
        folder = resources.files("ebike_viz.sim") / "scenarios"
        text = (folder / f"{text_name}.toml").read_text(encoding="utf-8")
        return scenario_from_toml(text, source=f"scenario {text_name!r}")
    path = Path(text_name)
    if path.suffix != ".toml" and not path.exists():
        raise ScenarioError(
            f"unknown scenario {text_name!r}; built in: {', '.join(builtin_names())}, "
            "or give the path of a .toml profile"
        )
    from ebike_viz.config import read_toml  # the file checks configs get (BOM, size, nesting)

    data = read_toml(path, what="scenario file", error=ScenarioError)
    return scenario_from_dict(data, source=str(path), default_name=path.stem)


def scenario_from_toml(text: str, *, source: str = "scenario", default_name: str = "custom") -> Scenario:
    """Parse and validate scenario TOML text; errors name ``source`` and the key."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source} is not valid TOML: {exc}") from None
    return scenario_from_dict(data, source=source, default_name=default_name)


_TOP_KEYS = {"name", "description", "duration_s", "repeat", "speed_kmh", "route",
             "rider", "vehicle", "sensors"}
_SEGMENT_KEYS = {"length_m", "turn_deg", "grade_pct", "ramp_m"}


def scenario_from_dict(
    data: dict[str, Any], *, source: str = "scenario", default_name: str = "custom"
) -> Scenario:
    """Build a :class:`Scenario` from TOML tables (see docs/simulator.md)."""
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise ScenarioError(
            f"{source}: unknown key {unknown[0]!r}; known: {', '.join(sorted(_TOP_KEYS))}"
        )
    name = _string(data, "name", default_name, source)
    description = _string(data, "description", "", source)
    knots = data.get("speed_kmh")
    if knots is None:
        raise ScenarioError(f"{source}: speed_kmh is missing (a list of [time_s, km/h] pairs)")
    t_s, speed = _knots(knots, source)
    repeat = data.get("repeat", True)
    if not isinstance(repeat, bool):
        raise ScenarioError(f"{source}: repeat must be true or false")
    route = _route(data.get("route", []), source, repeat)
    duration = data.get("duration_s", float(t_s[-1]))
    if isinstance(duration, bool) or not isinstance(duration, int | float) or not (
        0 < duration <= 12 * 3600
    ):
        raise ScenarioError(f"{source}: duration_s must be a number of seconds in (0, 43200]")
    rider = _table(RiderModel, data.get("rider", {}), "rider", source)
    vehicle = _table(VehicleModel, data.get("vehicle", {}), "vehicle", source)
    sensors = _table(SensorModel, data.get("sensors", {}), "sensors", source)
    _check_models(rider, vehicle, sensors, source)
    return Scenario(name, description, float(duration), t_s, speed, route, repeat,
                    rider, vehicle, sensors)


def _string(data: dict[str, Any], key: str, default: str, source: str) -> str:
    value = data.get(key, default)
    if not isinstance(value, str):
        raise ScenarioError(f"{source}: {key} must be a string")
    return value


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ScenarioError(f"{where} must be a finite number, not {value!r}")
    return float(value)


def _knots(knots: Any, source: str) -> tuple[np.ndarray, np.ndarray]:
    where = f"{source}: speed_kmh"
    if not isinstance(knots, list) or not knots:
        raise ScenarioError(f"{where} must be a non-empty list of [time_s, km/h] pairs")
    pairs = []
    for i, knot in enumerate(knots):
        if not isinstance(knot, list) or len(knot) != 2:
            raise ScenarioError(f"{where}[{i}] must be a [time_s, km/h] pair, not {knot!r}")
        pairs.append((_number(knot[0], f"{where}[{i}] time"), _number(knot[1], f"{where}[{i}] speed")))
    t = np.array([p[0] for p in pairs])
    v = np.array([p[1] for p in pairs]) / 3.6
    if t[0] != 0:
        raise ScenarioError(f"{where} must start at time 0, not {t[0]:g}")
    if np.any(np.diff(t) <= 0):
        raise ScenarioError(f"{where} times must increase strictly")
    if np.any(v < 0) or np.any(v > 60 / 3.6):
        raise ScenarioError(f"{where} speeds must be between 0 and 60 km/h")
    if t.size == 1:
        t, v = np.array([0.0, 1.0]), np.array([v[0], v[0]])
    return t, v


def _route(segments: Any, source: str, repeat: bool) -> Route:
    if not isinstance(segments, list):
        raise ScenarioError(f"{source}: route must be an array of tables ([[route]])")
    out: list[Any] = []
    for i, seg in enumerate(segments):
        where = f"{source}: route[{i}]"
        if not isinstance(seg, dict):
            raise ScenarioError(f"{where} must be a table with length_m, turn_deg, grade_pct")
        unknown = sorted(set(seg) - _SEGMENT_KEYS)
        if unknown:
            raise ScenarioError(
                f"{where}: unknown key {unknown[0]!r}; known: {', '.join(sorted(_SEGMENT_KEYS))}"
            )
        if "length_m" not in seg:
            raise ScenarioError(f"{where}: length_m is missing")
        length = _number(seg["length_m"], f"{where}.length_m")
        turn = _number(seg.get("turn_deg", 0.0), f"{where}.turn_deg")
        grade = _number(seg.get("grade_pct", _prev_grade(out)),
                        f"{where}.grade_pct")
        ramp = _number(seg.get("ramp_m", min(length, 20.0)), f"{where}.ramp_m")
        if not 1.0 <= length <= 1e6:
            raise ScenarioError(f"{where}.length_m must be between 1 m and 1000 km")
        if abs(turn) > 720:
            raise ScenarioError(f"{where}.turn_deg must be within ±720°")
        if abs(grade) > 30:
            raise ScenarioError(f"{where}.grade_pct must be within ±30 %")
        if ramp <= 0:
            raise ScenarioError(f"{where}.ramp_m must be positive")
        peak_curvature = 2.0 * abs(math.radians(turn)) / length
        if peak_curvature > 0.5:
            raise ScenarioError(
                f"{where}: turning {turn:g}° in {length:g} m is tighter than a 2 m radius; "
                "lengthen the segment"
            )
        out.append(Segment(length, math.radians(turn), math.atan(grade / 100.0), ramp))
    return Route(out, repeat=repeat)


def _prev_grade(segments: list[Segment]) -> float:
    return math.tan(segments[-1].slope_rad) * 100.0 if segments else 0.0


def _table(cls: type, table: Any, section: str, source: str) -> Any:
    return typed_table(cls, table, section, error=ScenarioError, source=source)


def _check_models(rider: RiderModel, vehicle: VehicleModel, sensors: SensorModel, source: str) -> None:
    def need(ok: bool, what: str) -> None:
        if not ok:
            raise ScenarioError(f"{source}: {what}")

    need(0 <= rider.cadence_rpm <= 200, "rider.cadence_rpm must be in [0, 200]")
    need(rider.gear_speed_mps > 0, "rider.gear_speed_mps must be positive")
    need(0 <= rider.ripple <= 1, "rider.ripple must be in [0, 1]")
    need(rider.kp_per_s >= 0 and rider.ki_per_s2 >= 0, "rider gains must not be negative")
    need(rider.max_force_N > 0 and rider.max_power_W > 0, "rider force and power limits must be positive")
    need(rider.coast_band_N >= 0, "rider.coast_band_N must not be negative")
    need(rider.start_force_N >= 0, "rider.start_force_N must not be negative")
    need(rider.max_brake_mps2 > 0, "rider.max_brake_mps2 must be positive")
    need(0 <= rider.sway_deg <= 15, "rider.sway_deg must be in [0, 15]")
    need(rider.sway_force_N > 0, "rider.sway_force_N must be positive")
    need(0.05 <= rider.lean_bandwidth_hz <= 10, "rider.lean_bandwidth_hz must be in [0.05, 10]")
    need(vehicle.mass_kg is None or 10 <= vehicle.mass_kg <= 400, "vehicle.mass_kg must be in [10, 400]")
    need(0 <= vehicle.rolling_coeff < 0.2, "vehicle.rolling_coeff must be in [0, 0.2)")
    need(0 <= vehicle.cda_m2 <= 3 and vehicle.air_density_kgpm3 >= 0, "vehicle drag values out of range")
    need(vehicle.imu_forward_m is None or 0 <= vehicle.imu_forward_m <= 3,
         "vehicle.imu_forward_m must be in [0, 3] m")
    need(0 <= vehicle.imu_height_m <= 3, "vehicle.imu_height_m must be in [0, 3] m")
    need(500 <= vehicle.wheel_circumference_mm <= 4000,
         "vehicle.wheel_circumference_mm must be in [500, 4000]")
    need(1 <= vehicle.ticks_per_rev <= 4096, "vehicle.ticks_per_rev must be in [1, 4096]")
    need(sensors.accel_range_g in ACCEL_RANGES_G,
         f"sensors.accel_range_g must be one of {', '.join(map(str, ACCEL_RANGES_G))}")
    need(sensors.gyro_range_dps in GYRO_RANGES_DPS,
         f"sensors.gyro_range_dps must be one of {', '.join(map(str, GYRO_RANGES_DPS))}")
    for name in ("accel_noise_mps2", "gyro_noise_radps", "vibration_mps2_per_mps",
                 "gyro_vibration_radps_per_mps", "accel_bias_mps2", "gyro_bias_radps",
                 "shocks_per_km", "shock_g"):
        need(getattr(sensors, name) >= 0, f"sensors.{name} must not be negative")
    lo, hi = sensors.vibration_band_hz
    need(0 < lo < hi, "sensors.vibration_band_hz must be [low, high] with 0 < low < high")
