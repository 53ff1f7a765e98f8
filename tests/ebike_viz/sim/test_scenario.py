"""Scenario files: the built-ins load, bad profiles give one-line errors naming the key."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ebike_viz.sim import ScenarioError, SimulationError, builtin_names, load_scenario
from ebike_viz.sim.ride import check_rate
from ebike_viz.sim.scenario import scenario_from_toml

EXAMPLE = Path(__file__).parents[3] / "ebike_viz" / "sim" / "examples" / "hill_repeats.toml"

MINIMAL = """
speed_kmh = [[0, 0], [10, 20]]
[[route]]
length_m = 100
"""


def test_builtin_scenarios_load() -> None:
    assert {"paper", "commute", "standstill"} <= set(builtin_names())
    for name in builtin_names():
        sc = load_scenario(name)
        assert sc.name == name
        assert sc.duration_s > 0
        assert sc.description


def test_paper_scenario_is_the_road_test() -> None:
    sc = load_scenario("paper")
    turns = [np.degrees(s.turn_rad) for s in sc.route.segments if s.turn_rad]
    assert turns == [-90, -90]  # two right turns
    assert np.tan(sc.route.segments[-1].slope_rad) > 0.03  # then a hill
    assert sc.speed_mps[0] == 0 and 90 <= sc.duration_s <= 120


def test_commute_has_stops_both_turns_and_both_slopes() -> None:
    sc = load_scenario("commute")
    turns = np.array([s.turn_rad for s in sc.route.segments])
    grades = np.array([np.tan(s.slope_rad) for s in sc.route.segments])
    assert np.any(turns > 0) and np.any(turns < 0)
    assert np.any(grades > 0.02) and np.any(grades < -0.02)
    moving = sc.speed_mps > 0
    assert np.count_nonzero(np.diff(moving.astype(int)) == -1) >= 2  # stops mid-ride


def test_example_profile_loads_from_a_path() -> None:
    sc = load_scenario(EXAMPLE)
    assert sc.name == "hill_repeats"
    assert sc.rider.max_power_W == 600 and sc.vehicle.mass_kg == 105


def test_minimal_profile_and_defaults(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text(MINIMAL)
    sc = load_scenario(str(path))
    assert sc.name == "mine"
    assert sc.duration_s == 10
    assert sc.target_speed(np.array([5.0]))[0] == pytest.approx(10 / 3.6)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("speed_kmh = [[0, 0]]\nwhat = 1", "unknown key 'what'"),
        ("[[route]]\nlength_m = 5", "speed_kmh is missing"),
        ("speed_kmh = [[1, 0], [2, 3]]", "must start at time 0"),
        ("speed_kmh = [[0, 0], [0, 3]]", "increase strictly"),
        ("speed_kmh = [[0, 0], [5, -3]]", "between 0 and 60 km/h"),
        ("speed_kmh = [[0, 0], [5, 'fast']]", "must be a finite number"),
        ("speed_kmh = [[0, 0]]\n[[route]]\nturn_deg = 5", "route[0]: length_m is missing"),
        ("speed_kmh = [[0, 0]]\n[[route]]\nlength_m = 10\nslope = 3", "unknown key 'slope'"),
        ("speed_kmh = [[0, 0]]\n[[route]]\nlength_m = 10\ngrade_pct = 45", "within ±30 %"),
        ("speed_kmh = [[0, 0]]\n[[route]]\nlength_m = 3\nturn_deg = 180", "tighter than a 2 m radius"),
        ("speed_kmh = [[0, 0]]\n[rider]\ncadence = 70", "unknown key rider.cadence"),
        ("speed_kmh = [[0, 0]]\n[sensors]\naccel_range_g = 3", "must be one of 2, 4, 8, 16"),
        ("speed_kmh = [[0, 0]]\n[vehicle]\nticks_per_rev = 2.5", "must be an integer"),
        ("speed_kmh = [[0, 0]]\nduration_s = -1", "duration_s must be"),
        ("speed_kmh = [[0, 0", "not valid TOML"),
    ],
)
def test_bad_profiles_name_the_problem(text: str, message: str) -> None:
    with pytest.raises(ScenarioError) as info:
        scenario_from_toml(text, source="test.toml")
    assert message in str(info.value)
    assert "\n" not in str(info.value)


def test_unknown_scenario_and_missing_file() -> None:
    with pytest.raises(ScenarioError, match=r"unknown scenario 'mountain'; built in: .*paper"):
        load_scenario("mountain")
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario("no/such/profile.toml")


@pytest.mark.parametrize("rate", [50, 200, 1000, 300.0])
def test_rates_in_range(rate: float) -> None:
    assert check_rate(rate) == int(rate)


@pytest.mark.parametrize(("rate", "message"), [(49, "outside 50–1000 Hz"), (1001, "outside"),
                                               (200.5, "whole number"), ("fast", "whole number"),
                                               (float("inf"), "whole number"), (float("nan"), "whole number")])
def test_rates_out_of_range(rate: object, message: str) -> None:
    with pytest.raises(SimulationError, match=message):
        check_rate(rate)  # type: ignore[arg-type]
