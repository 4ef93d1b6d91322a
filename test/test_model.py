"""The model equations (1)-(20), the longitudinal dynamics and the exact plant simulation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hev_ems.errors import CycleError, InfeasibleError
from hev_ems.powertrain.config import VehicleParams
from hev_ems.powertrain.cycles import Cycle, nedc
from hev_ems.powertrain.model import (
    check_drivable,
    choose_gears,
    internal_battery_power_w,
    max_deliverable_power_w,
    motor_electric_power_w,
    power_request_w,
    required_input_w,
    simulate,
    step_maps,
    transmitted_w,
)


def constant_cycle(speed_m_s: float, steps: int, gear: int, grade: float = 0.0) -> Cycle:
    return Cycle(
        name='const',
        time_step_s=1.0,
        speed_m_s=np.full(steps + 1, speed_m_s),
        gear=np.full(steps, gear),
        grade_rad=np.full(steps, grade),
    )


def test_power_request_is_road_load_times_speed(vehicle: VehicleParams) -> None:
    ch = vehicle.chassis
    v = 20.0
    p = power_request_w(constant_cycle(v, 3, 5), vehicle)
    expected = (ch.mass_kg * ch.gravity_m_s2 * ch.rolling_coefficient
                + 0.5 * ch.air_density_kg_m3 * ch.drag_area_m2 * v**2) * v
    np.testing.assert_allclose(p, expected, rtol=1e-12)


def test_power_request_inertia_equals_kinetic_energy_change(vehicle: VehicleParams) -> None:
    ch = dataclasses.replace(vehicle.chassis, rolling_coefficient=0.0, drag_area_m2=0.0)
    veh = dataclasses.replace(vehicle, chassis=ch)
    cyc = Cycle(name='ramp', time_step_s=0.5, speed_m_s=np.array([0.0, 1.0, 3.0, 2.0]),
                gear=np.array([1, 1, 1]), grade_rad=np.zeros(3))
    energy = np.sum(power_request_w(cyc, veh)) * 0.5
    m_eq = ch.mass_kg * (1 + ch.rotational_inertia_factor)
    assert energy == pytest.approx(0.5 * m_eq * (2.0**2 - 0.0), rel=1e-12)


def test_grade_adds_potential_power(vehicle: VehicleParams) -> None:
    flat = power_request_w(constant_cycle(10.0, 2, 3), vehicle)
    hill = power_request_w(constant_cycle(10.0, 2, 3, grade=0.05), vehicle)
    ch = vehicle.chassis
    extra = ch.mass_kg * ch.gravity_m_s2 * (np.sin(0.05) + ch.rolling_coefficient
                                            * (np.cos(0.05) - 1.0)) * 10.0
    np.testing.assert_allclose(hill - flat, extra, rtol=1e-10)


def test_transmission_losses_eqs_4_9_15() -> None:
    p = np.array([-1000.0, 0.0, 1000.0])
    np.testing.assert_allclose(transmitted_w(p, 0.9), [-1000.0 / 0.9, 0.0, 900.0])
    np.testing.assert_allclose(required_input_w(transmitted_w(p, 0.9), 0.9), p)


def test_motor_and_battery_eqs_6_12(nedc_maps) -> None:  # noqa: ANN001
    m = nedc_maps
    k = int(np.argmax(m.motor_max_power_w))
    sub = m.window(k, k + 1)
    pm = np.array([5000.0])
    np.testing.assert_allclose(motor_electric_power_w(sub, pm), 5000.0 / sub.motor_efficiency)
    np.testing.assert_allclose(motor_electric_power_w(sub, -pm),
                               -5000.0 * sub.generator_efficiency)
    np.testing.assert_allclose(internal_battery_power_w(sub, np.array([100.0])),
                               100.0 / m.discharge_efficiency)
    np.testing.assert_allclose(internal_battery_power_w(sub, np.array([-100.0])),
                               -100.0 * m.charge_efficiency)


def test_maps_engine_willans_and_fuel_max_eq_31(nedc_maps) -> None:  # noqa: ANN001
    m = nedc_maps
    on = m.engine_available
    np.testing.assert_allclose(
        m.fuel_max_power_w[on] * m.willans_efficiency[on] - m.engine_drag_power_w[on],
        m.engine_max_power_w[on], rtol=1e-12)
    assert np.all(m.engine_max_power_w[~on] == 0.0)
    assert np.all(m.engine_drag_power_w[~on] == 0.0)


def test_nedc_gear_zero_means_engine_unavailable(nedc_maps) -> None:  # noqa: ANN001
    m = nedc_maps
    assert not m.engine_available[m.gear == 0].any()
    assert m.engine_available[m.gear > 0].mean() > 0.8


def test_shaft_speeds(vehicle: VehicleParams) -> None:
    m = step_maps(vehicle, constant_cycle(10.0, 1, 3))
    w_out = 10.0 / vehicle.chassis.wheel_radius_m * vehicle.gearbox.final_drive_ratio
    assert m.engine_speed_rad_s[0] == pytest.approx(w_out * vehicle.gearbox.ratios[2])
    assert m.motor_speed_rad_s[0] == pytest.approx(w_out * vehicle.motor.gear_ratio)


def test_unknown_gear_is_an_error(vehicle: VehicleParams) -> None:
    with pytest.raises(CycleError, match='gear 9'):
        step_maps(vehicle, constant_cycle(10.0, 2, 9))


def test_gear_rule_keeps_engine_speed_in_range(vehicle: VehicleParams) -> None:
    cyc = nedc()
    auto = dataclasses.replace(cyc, gear=None)
    gears = choose_gears(auto, vehicle)
    m = step_maps(vehicle, dataclasses.replace(cyc, gear=gears))
    moving = m.speed_m_s > 1e-6
    assert np.all(gears[~moving] == 0)
    ok = m.engine_available | (gears == 1)
    assert ok[moving].all()
    w = m.engine_speed_rad_s[moving & (gears > 1)]
    assert np.all(w >= vehicle.engine.min_speed_rad_s - 1e-9)


def test_check_drivable_names_the_step(vehicle: VehicleParams) -> None:
    weak = dataclasses.replace(
        vehicle,
        motor=dataclasses.replace(vehicle.motor, max_power_w=1000.0),
        chassis=dataclasses.replace(vehicle.chassis, mass_kg=20000.0),
    )
    with pytest.raises(InfeasibleError, match=r'too weak .* t = \d+ s'):
        check_drivable(step_maps(weak, nedc()))
    check_drivable(step_maps(vehicle, nedc()))


def test_simulate_engine_covers_the_rest(nedc_maps) -> None:  # noqa: ANN001
    m = nedc_maps
    n = m.steps
    traj = simulate(m, np.ones(n, bool), np.zeros(n), 1e6)
    can = m.engine_available
    # Where the engine runs and the request is within its range, the request is met exactly.
    fine = can & (m.power_request_w > 0) & (m.power_request_w < 0.5 * max_deliverable_power_w(m))
    np.testing.assert_allclose(traj.final_drive_power_w[fine], m.power_request_w[fine], rtol=1e-9)
    # Fuel follows the Willans line (Eq. 1) and is never negative.
    np.testing.assert_allclose(
        traj.fuel_power_w[can],
        (traj.engine_power_w[can] + m.engine_drag_power_w[can]) / m.willans_efficiency[can])
    assert np.all(traj.fuel_power_w >= 0.0)
    # Battery integrator, Eq. (24).
    np.testing.assert_allclose(np.diff(traj.battery_energy_j),
                               -traj.internal_battery_power_w * m.time_step_s)
    # Energy balance at the wheels: delivered = request + brakes - unmet.
    np.testing.assert_allclose(traj.final_drive_power_w,
                               m.power_request_w + traj.brake_power_w - traj.unmet_power_w,
                               atol=1e-6)


def test_simulate_clips_setpoints_to_limits(nedc_maps) -> None:  # noqa: ANN001
    m = nedc_maps
    n = m.steps
    traj = simulate(m, np.zeros(n, bool), np.full(n, 1e9), 1e6)
    assert np.all(traj.motor_power_w <= m.motor_max_power_w)
    assert np.all(traj.engine_power_w == 0.0)
    assert np.all(traj.fuel_power_w == 0.0)
