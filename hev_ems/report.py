"""Summaries and trajectory tables of results, in the units users read (g, l/100 km)."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from hev_ems.powertrain.config import VehicleParams
from hev_ems.powertrain.cycles import Cycle
from hev_ems.powertrain.model import StepMaps
from hev_ems.powertrain.plant_check import has_fractional_engine
from hev_ems.results import StrategyResult
from hev_ems.units import G_PER_KG, L_PER_M3, M_PER_KM

CSV_COLUMNS = (
    'time_s',
    'speed_m_s',
    'gear',
    'power_request_w',
    'engine_power_w',
    'motor_power_w',
    'engine_on',
    'fuel_power_w',
    'battery_energy_j',
    'internal_battery_power_w',
    'battery_power_w',
    'slack_power_w',
)
"""Columns of the trajectory CSV; battery_energy_j is E_b at the start of each step."""


def fuel_mass_g(fuel_energy_j: float, vehicle: VehicleParams) -> float:
    """Fuel mass from fuel energy [g]."""
    return fuel_energy_j / vehicle.engine.fuel_lower_heating_value_j_kg * G_PER_KG


def fuel_l_per_100km(fuel_energy_j: float, vehicle: VehicleParams, distance_m: float) -> float:
    """Fuel volume per 100 km [l/100 km] (nan for a cycle that does not move)."""
    if distance_m <= 0.0:
        return math.nan
    litres = (
        fuel_energy_j
        / vehicle.engine.fuel_lower_heating_value_j_kg
        / vehicle.engine.fuel_density_kg_m3
        * L_PER_M3
    )
    return litres / (distance_m / M_PER_KM / 100.0)


def _integral(result: StrategyResult) -> bool:
    """Whether the result has an on/off schedule (a relaxation's fractional b_e has no starts)."""
    return result.has_solution and not has_fractional_engine(result.values['engine_on'])


def summary(result: StrategyResult, vehicle: VehicleParams, cycle: Cycle) -> dict[str, Any]:
    """The documented JSON keys of ``hev-ems solve --json`` (see README)."""
    cap = vehicle.battery.energy_capacity_j
    fuel = result.fuel_j
    return {
        'status': result.status.value,
        'method': result.method,
        'backend': result.backend,
        'cycle': cycle.name,
        'objective': _num(result.objective_j),
        'fuel_g': _num(fuel_mass_g(fuel, vehicle)),
        'fuel_l_per_100km': _num(fuel_l_per_100km(fuel, vehicle, cycle.distance_m)),
        'fuel_j': _num(fuel),
        'solve_time_s': result.solve_time_s,
        'lp_solves': result.lp_solves,
        'engine_starts': result.engine_starts if _integral(result) else None,
        'eb_final_frac': _num(result.final_energy_j / cap),
        'slack_j': _num(result.slack_j),
        'mip_gap': _num(result.mip_gap),
        'distance_km': cycle.distance_m / M_PER_KM,
        'segments': [list(s) for s in result.segments],
        'thresholds': [_num(t) for t in result.thresholds],
        'plant_check': result.plant_check.to_dict() if result.plant_check is not None else None,
    }


def _num(value: float) -> float | None:
    """JSON has no nan/inf: those become null."""
    return float(value) if math.isfinite(value) else None


def write_csv(path: Path, result: StrategyResult, maps: StepMaps, cycle: Cycle) -> None:
    """Write one row per step with the columns of :data:`CSV_COLUMNS`."""
    v = result.values
    columns = {
        'time_s': cycle.time_s,
        'speed_m_s': maps.speed_m_s,
        'gear': maps.gear,
        'power_request_w': maps.power_request_w,
        'engine_power_w': v['engine_power_w'],
        'motor_power_w': v['motor_power_w'],
        # 0/1, or the relaxed LP's fractional b_e as it is (rounded, rows read engine-off with
        # the engine at 5 kW)
        'engine_on': (np.asarray(v['engine_on'], dtype=float)
                      if has_fractional_engine(v['engine_on'])
                      else (np.asarray(v['engine_on']) >= 0.5).astype(int)),
        'fuel_power_w': v['fuel_power_w'],
        'battery_energy_j': np.asarray(v['battery_energy_j'])[:-1],
        'internal_battery_power_w': v['internal_power_w'],
        'battery_power_w': v['battery_power_w'],
        'slack_power_w': v['slack_power_w'],
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open('w', newline='', encoding='utf-8') as handle:
        writer = csv.writer(handle)
        writer.writerow(CSV_COLUMNS)
        for k in range(maps.steps):
            writer.writerow([_cell(columns[c][k]) for c in CSV_COLUMNS])


def _cell(value: Any) -> str:
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    return f'{float(value):.6g}'
