"""Random convex vehicles for the property tests (issue 11 item 1): extra segments and starts."""

from __future__ import annotations

import dataclasses

import numpy as np
from hypothesis import strategies as st

from hev_ems.powertrain.config import BatterySegment, SpeedSegment, VehicleParams


@st.composite
def convex_params(draw):  # noqa: ANN001, ANN201
    """Where each extra segment meets its base line (fraction of full power) and how steep."""
    return {
        'engine': [(draw(st.floats(0.15, 0.95)), draw(st.floats(1.05, 2.5)))
                   for _ in range(draw(st.integers(0, 2)))],
        'motor': [(draw(st.floats(0.1, 0.9)), draw(st.floats(1.02, 1.3)), draw(st.booleans()))
                  for _ in range(draw(st.integers(0, 2)))],
        'battery': [(draw(st.floats(2e3, 4e4)), draw(st.floats(1.02, 1.3)), draw(st.booleans()))
                    for _ in range(draw(st.integers(0, 2)))],
        'start_fuel_j': draw(st.sampled_from([0.0, 0.0, 2e4, 2.135e5])),
    }


def convex_vehicle(vehicle: VehicleParams, params: dict) -> VehicleParams:
    """The vehicle with extra segments: each meets the base line at the given point."""
    eng, mot, bat = vehicle.engine, vehicle.motor, vehicle.battery
    w = np.asarray(eng.speed_table_rad_s)
    p_max = np.asarray(eng.max_torque_n_m) * w
    e = np.asarray(eng.willans_efficiency)
    drag = np.asarray(eng.drag_torque_n_m) * w
    fuel = []
    for frac, steeper in params['engine']:
        x = frac * p_max
        slope = steeper / e
        intercept = (x + drag) / e - slope * x
        fuel.append(SpeedSegment(slope=tuple(slope), intercept_w=tuple(intercept)))
    wm = np.asarray(mot.speed_table_rad_s)
    pm = np.minimum(np.asarray(mot.max_torque_n_m) * wm, mot.max_power_w)
    electric = []
    for frac, steeper, generator in params['motor']:
        x = frac * pm
        if generator:  # P < 0: a flatter line left of -x (less is recovered)
            eta = np.asarray(mot.generator_efficiency)
            slope = eta / steeper
            intercept = -x * eta + slope * x
        else:
            eta = np.asarray(mot.motor_efficiency)
            slope = steeper / eta
            intercept = x / eta - slope * x
        electric.append(SpeedSegment(slope=tuple(slope), intercept_w=tuple(intercept)))
    internal = []
    for x, steeper, charging in params['battery']:
        if charging:
            slope = bat.charge_efficiency / steeper
            internal.append(BatterySegment(slope=slope, intercept_w=float(
                -x * bat.charge_efficiency + slope * x)))
        else:
            slope = steeper / bat.discharge_efficiency
            internal.append(BatterySegment(slope=slope, intercept_w=float(
                x / bat.discharge_efficiency - slope * x)))
    return dataclasses.replace(
        vehicle,
        engine=dataclasses.replace(eng, fuel_segments=tuple(fuel),
                                   start_fuel_j=params['start_fuel_j']),
        motor=dataclasses.replace(mot, electric_segments=tuple(electric)),
        battery=dataclasses.replace(bat, internal_segments=tuple(internal)),
    )
