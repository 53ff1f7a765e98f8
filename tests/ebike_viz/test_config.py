from __future__ import annotations

import pytest

from ebike_viz.config import Config, ConfigError, config_from_dict, load_config


def test_defaults_are_the_papers():
    c = Config()
    assert c.assist.assist_ratio == 0.244
    assert c.assist.rolling_coeff == 0.015
    assert c.assist.compensation_mass_fraction == 0.9
    assert c.observer.alpha_rad_s == 1.0 and c.observer.pole_radius_rad_s == 1.0
    assert c.assist.assist_ratio < c.bike.bike_mass_kg / c.bike.total_mass_kg


def test_toml_round_trip_and_overrides(tmp_path):
    path = tmp_path / "bike.toml"
    path.write_text('[bike]\ntotal_mass_kg = 110\nbike_mass_kg = 30\n[imu]\nmount = "+y,-x,+z"\n')
    c = load_config(path, {"bike": {"sensor_to_rear_axle_m": 0.7}})
    assert c.bike.total_mass_kg == 110.0 and c.bike.sensor_to_rear_axle_m == 0.7
    assert c.imu.mount == "+y,-x,+z"
    (tmp_path / "again.toml").write_text(c.to_toml())
    assert load_config(tmp_path / "again.toml") == c


@pytest.mark.parametrize(
    ("data", "key"),
    [
        ({"bike": {"total_mas_kg": 90}}, "bike.total_mas_kg"),
        ({"bikes": {}}, "[bikes]"),
        ({"bike": {"total_mass_kg": "heavy"}}, "bike.total_mass_kg"),
        ({"bike": {"total_mass_kg": -5}}, "bike.total_mass_kg"),
        ({"bike": {"bike_mass_kg": 120}}, "bike.bike_mass_kg"),
        ({"assist": {"allow_regen": 1}}, "assist.allow_regen"),
        ({"assist": {"assist_ratio": 0.3}}, "assist.assist_ratio"),
        ({"imu": {"mount": "+x,+y,-z"}}, "imu.mount"),
        ({"observer": {"pole_radius_rad_s": 0}}, "observer.pole_radius_rad_s"),
    ],
)
def test_bad_values_name_the_key(data, key):
    with pytest.raises(ConfigError) as info:
        config_from_dict(data)
    assert key in str(info.value)
    assert "\n" not in str(info.value)


def test_a_heavier_rider_without_a_lower_ratio_is_refused_with_the_reason():
    with pytest.raises(ConfigError, match=r"assist_ratio.*0\.236"):
        config_from_dict({"bike": {"total_mass_kg": 110}})


def test_bad_files(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "missing.toml")
    (tmp_path / "bad.toml").write_text("[bike\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(tmp_path / "bad.toml")
