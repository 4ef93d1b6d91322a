"""Vehicle parameter validation, the NEDC of R83, CSV import and resampling."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from hev_ems.errors import ConfigError, CycleError
from hev_ems.powertrain.config import default_config_path, load_vehicle, vehicle_from_dict
from hev_ems.powertrain.cycles import ece15, eudc, load_cycle, nedc, read_csv, resample
from hev_ems.units import KMH_PER_M_S


def default_data() -> dict:
    return yaml.safe_load(default_config_path().read_text())


def test_default_vehicle_is_in_the_documented_class() -> None:
    v = load_vehicle()
    assert 1500 <= v.chassis.mass_kg <= 1700
    assert 0.55 <= v.chassis.drag_area_m2 <= 0.7
    assert 0.008 <= v.chassis.rolling_coefficient <= 0.010
    assert len(v.gearbox.ratios) in (5, 6)
    peak = max(t * w for t, w in zip(v.engine.max_torque_n_m, v.engine.speed_table_rad_s,
                                     strict=True))
    assert 80e3 <= peak <= 100e3
    assert 30e3 <= v.motor.max_power_w <= 40e3
    assert 1.5 * 3.6e6 <= v.battery.energy_capacity_j <= 2.0 * 3.6e6
    assert 300 <= v.battery.auxiliary_power_w <= 500


@pytest.mark.parametrize(
    ('section', 'field', 'value', 'message'),
    [
        ('chassis', 'mass_kg', -5.0, r'chassis.mass_kg = -5.0 is outside the allowed range \['),
        ('engine', 'willans_efficiency', [0.4] * 7 + [1.5],
         r'engine.willans_efficiency\[7\] = 1.5 is outside'),
        ('battery', 'charge_efficiency', 0.0, r'battery.charge_efficiency = 0.0 .*\(0.0, 1.0\]'),
        ('gearbox', 'ratios', [], 'gearbox.ratios has 0 gears'),
        ('motor', 'max_torque_n_m', [1.0, 2.0], 'motor.max_torque_n_m has 2 entries'),
        ('engine', 'speed_table_rad_s', [300.0, 200.0] + [400.0 + i for i in range(6)],
         'must increase strictly'),
        ('chassis', 'mass_kg', 'heavy', r"chassis.mass_kg = 'heavy' must be a number"),
    ],
)
def test_bad_values_name_field_value_and_range(section, field, value, message) -> None:
    data = default_data()
    data[section][field] = value
    with pytest.raises(ConfigError, match=message):
        vehicle_from_dict(data)


def test_missing_and_unknown_fields() -> None:
    data = default_data()
    del data['battery']['auxiliary_power_w']
    with pytest.raises(ConfigError,
                       match=r"battery is missing field\(s\) \['auxiliary_power_w'\]"):
        vehicle_from_dict(data)
    data = default_data()
    data['engine']['turbo'] = 1.0
    with pytest.raises(ConfigError, match='unknown field'):
        vehicle_from_dict(data)
    with pytest.raises(ConfigError, match='missing section'):
        vehicle_from_dict({'chassis': data['chassis']})


def test_unreadable_vehicle_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match='cannot read'):
        load_vehicle(tmp_path / 'none.yaml')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('chassis: [unclosed\n')
    with pytest.raises(ConfigError, match='not valid YAML'):
        load_vehicle(bad)


def test_nedc_matches_r83() -> None:
    c = nedc()
    assert c.steps == 1180 and c.time_step_s == 1.0
    assert c.distance_m == pytest.approx(11013, abs=15)  # R83: 11.007 km theoretical
    assert ece15().distance_m == pytest.approx(1013.0, abs=3)  # R83: 1.013 km
    assert eudc().distance_m == pytest.approx(6955.0, abs=5)  # R83: 6.9549 km
    v = c.speed_m_s * KMH_PER_M_S
    assert v.max() == pytest.approx(120.0)
    assert np.mean(v[:-1] + v[1:]) / 2 == pytest.approx(33.6, abs=0.2)  # R83: 33.6 km/h
    assert set(np.unique(c.gear)) == {0, 1, 2, 3, 4, 5}
    # First ECE: idle 11 s in neutral, 0 -> 15 km/h in 1st over 4 s.
    assert np.all(c.gear[:11] == 0) and np.all(c.gear[11:15] == 1)
    assert v[15] == pytest.approx(15.0)
    # Clutch-disengaged deceleration 10 -> 0 km/h at 25-28 s is gear 0.
    assert np.all(c.gear[25:28] == 0)


def test_half_second_nedc() -> None:
    c = nedc(0.5)
    assert c.steps == 2360
    assert c.distance_m == pytest.approx(nedc().distance_m, rel=1e-3)


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_csv_import_kmh_gear_grade(tmp_path: Path) -> None:
    f = write(tmp_path / 'c.csv', 'time_s,speed_kmh,gear,grade_pct,other\n'
              '0,0,0,0,x\n1,3.6,1,10,y\n2,7.2,1,0,z\n')
    c = read_csv(f)
    np.testing.assert_allclose(c.speed_m_s, [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(c.gear, [0, 1])
    assert c.grade_rad[1] == pytest.approx(np.arctan(0.1))


def test_csv_resample_and_dt(tmp_path: Path) -> None:
    f = write(tmp_path / 'c.csv', 'time_s,speed_m_s\n0,0\n2,2\n4,2\n')
    with pytest.raises(CycleError, match='time steps are not equal'):
        read_csv(write(tmp_path / 'u.csv', 'time_s,speed_m_s\n0,0\n1,1\n3,1\n'))
    c = read_csv(f)
    assert c.time_step_s == 2.0 and c.gear is None
    r = read_csv(f, time_step_s=0.5)
    assert r.steps == 8
    np.testing.assert_allclose(r.speed_m_s[:5], [0.0, 0.5, 1.0, 1.5, 2.0])
    assert resample(nedc(), 2.0).steps == 590


@pytest.mark.parametrize(
    ('text', 'message'),
    [
        ('', 'is empty'),
        ('time_s,speed_m_s\n', 'has 0 data row'),
        ('speed_m_s\n1\n2\n', 'no time column'),
        ('time_s,rpm\n0,1\n1,2\n', 'no speed column'),
        ('time_s,speed_m_s\n0,1\n1,abc\n', "line 3: column 'speed_m_s' holds 'abc'"),
        ('time_s,speed_m_s\n0,1\n1,nan\n', "holds 'nan'"),
        ('time_s,speed_m_s\n0,1\n1,-2\n', 'negative speed'),
        ('time_s,speed_m_s\n0,1\n0,2\n', 'time does not increase'),
        ('time_s,speed_m_s,gear\n0,1,1.5\n1,2,1\n', "column 'gear' holds 1.5, not a gear"),
    ],
)
def test_csv_errors(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(CycleError, match=message):
        read_csv(write(tmp_path / 'bad.csv', text))


def test_unknown_cycle_name() -> None:
    with pytest.raises(CycleError, match="unknown cycle 'wltp'"):
        load_cycle('wltp')
    with pytest.raises(CycleError, match='cannot read'):
        load_cycle('missing.csv')
