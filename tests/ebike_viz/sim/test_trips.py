"""Scenario profiles from recorded 1 Hz rides."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ebike_viz.sim import ScenarioError, load_scenario
from ebike_viz.sim.scenario import scenario_from_toml
from ebike_viz.sim.trips import EARTH_M_PER_DEG, main, trip_scenario_toml


def _write_trip(path: Path) -> None:
    """200 s at 5 m/s: 500 m east, a left turn, 500 m north climbing 10 m."""
    t = np.arange(201.0)
    s = 5.0 * t
    east = np.minimum(s, 500.0)
    north = np.maximum(s - 500.0, 0.0)
    lat0, lon0 = 53.38, -6.25
    lat = lat0 + north / EARTH_M_PER_DEG
    lon = lon0 + east / (EARTH_M_PER_DEG * np.cos(np.radians(lat0)))
    alt = 60.0 + 0.02 * north
    lines = ["timestamp,position_lat,position_long,altitude,distance,speed,Weather"]
    lines += [f"{a},{b:.7f},{c:.7f},{d:.2f},{e:.2f},{18.0:.3f},Dry"
              for a, b, c, d, e in zip(t, lat, lon, alt, s, strict=True)]
    path.write_text("\n".join(lines) + "\n")


def test_profile_follows_the_recorded_track(tmp_path: Path) -> None:
    trip = tmp_path / "trip.csv"
    _write_trip(trip)
    sc = scenario_from_toml(trip_scenario_toml(trip, duration_s=200, name="t"))
    turns = [np.degrees(seg.turn_rad) for seg in sc.route.segments if seg.turn_rad]
    assert sum(turns) == pytest.approx(90, abs=8)  # one left turn
    assert sc.route.length_m == pytest.approx(1000, abs=25)
    grades = [np.tan(seg.slope_rad) * 100 for seg in sc.route.segments]
    assert max(grades) == pytest.approx(2.0, abs=0.4)
    assert sc.speed_mps[0] == 0 and sc.speed_mps[5] == pytest.approx(5.0, abs=0.1)


def test_command_line_writes_toml_with_credit(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    trip = tmp_path / "trip.csv"
    _write_trip(trip)
    assert main([str(trip), "--duration", "100", "--name", "mine"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("# Shaped by a real ride") and "MIT License" in text
    assert scenario_from_toml(text).name == "mine"
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    assert main([str(bad)]) == 2
    with pytest.raises(ScenarioError, match="needs the columns"):
        trip_scenario_toml(bad)


def test_dublin_scenario_is_shipped_with_its_licence() -> None:
    path = Path(__file__).parents[3] / "ebike_viz" / "sim" / "scenarios" / "dublin.toml"
    assert "Copyright (c) 2023 Mormorion" in path.read_text()
    sc = load_scenario("dublin")
    assert sc.route.length_m > 1000 and 250 <= sc.duration_s <= 320
