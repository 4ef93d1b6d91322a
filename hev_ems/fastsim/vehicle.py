"""A FASTSim 3 HEV (its ``Vehicle.to_dict()``) as an hev_ems parallel HEV (no fastsim import).

What FASTSim describes and how it maps (FASTSim's HEV is itself a parallel abstraction: engine
and motor both drive the transmission input):

- chassis: mass, c_d A, rolling coefficient, wheel radius as given; the wheels' inertia as the
  rotational-inertia factor n_wheels J / (r^2 m); FASTSim's air density (``Air.get_density()``,
  passed in) and its g = 9.8 m/s2, so the road load is FASTSim's term for term.
- transmission: FASTSim's one efficiency for engine and motor alike becomes the final-drive
  efficiency; gearbox and motor gear set are lossless.
- engine: FASTSim's efficiency depends on output power only (no speed); a thermal model's
  derating is left out (coefficient 1, see :func:`hev_ems.fastsim.adapter.simulate`). One
  Willans line (:mod:`hev_ems.fastsim.fits`) holds at every speed, and the full-load power is
  flat: T_max(w) = P_max / w.
- motor: constant motor-mode efficiency from the fit; generator mode uses FASTSim's efficiency
  at zero power fraction, which is what FASTSim 3.1 applies to every regenerative step.
- battery: usable energy = capacity x (max_soc - min_soc), so our [0, 1] fractions are FASTSim's
  SOC window; efficiency from the fit (exact for a constant); FASTSim's base auxiliary load.

What FASTSim does not describe (documented rule): the gearing. FASTSim has no gearbox; the
parallel equivalent takes hev_ems's default 5-speed gearbox, final drive, engine speed range and
motor gear ratio (``config/vehicle.yaml``), and the gear rule picks the gear. As the engine's
maps are flat in speed, the gears only decide when the engine can be engaged (above ~8 km/h).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hev_ems.errors import ConfigError
from hev_ems.fastsim.fits import (
    AffineSegment,
    FitError,
    FitRule,
    fit_error,
    fit_segments,
    fuel_curve,
    loss_curve,
    sample_curve,
)
from hev_ems.powertrain.config import (
    BatteryParams,
    ChassisParams,
    EngineParams,
    GearboxParams,
    MotorParams,
    VehicleParams,
    load_vehicle,
)

FASTSIM_GRAVITY_M_S2 = 9.8
"""FASTSim's ACC_GRAV (its rolling resistance uses 9.8, not 9.80665)."""

BATTERY_C_RATE_RANGE = (0.0, 2.0)
"""C-rates over which a C-rate-dependent battery efficiency is fitted [1/h]."""

LOADED_FRACTION = 0.1
"""Above this fraction of full power a fit's error is also reported on its own."""

POWER_SPLIT_MARKERS = ('prius', 'camry hybrid', 'rav4 hybrid', 'fusion hybrid', 'lexus')
"""Name parts of HEVs that are power-split (eCVT) in reality (Toyota THS, Ford's hybrids)."""


@dataclass(frozen=True, kw_only=True, slots=True)
class ComponentFit:
    """One fitted map and how far it is from FASTSim's curve.

    Attributes:
        name: 'engine', 'motor' or 'battery'.
        segments: the affine segments (one for now).
        error: the fit's error over FASTSim's curve.
        loaded_error: the same above :data:`LOADED_FRACTION` of full power.
        source_power_w: FASTSim's curve, output power [W].
        source_efficiency: FASTSim's curve, efficiency [-].
        note: what the fit means in hev_ems's parameters.
    """

    name: str
    segments: tuple[AffineSegment, ...]
    error: FitError
    loaded_error: FitError
    source_power_w: np.ndarray = field(repr=False)
    source_efficiency: np.ndarray = field(repr=False)
    note: str


@dataclass(frozen=True, kw_only=True, slots=True)
class ImportedVehicle:
    """An hev_ems vehicle built from a FASTSim one, with its fits and notes.

    Attributes:
        params: the parallel-HEV parameters (loads and solves like any vehicle file).
        fits: engine, motor and battery fits.
        notes: what was assumed, one line each.
        soc_window: FASTSim's (min_soc, max_soc) [-].
        battery_total_j: FASTSim's total battery capacity [J].
        rule: the fit rule.
    """

    params: VehicleParams
    fits: tuple[ComponentFit, ...]
    notes: tuple[str, ...]
    soc_window: tuple[float, float]
    battery_total_j: float
    rule: FitRule

    def fit(self, name: str) -> ComponentFit:
        """The fit of one component."""
        return next(f for f in self.fits if f.name == name)

    def frac_of_soc(self, soc: float) -> float:
        """Our battery fraction of a FASTSim SOC (its window maps onto [0, 1])."""
        low, high = self.soc_window
        return (soc - low) / (high - low)

    def recost_fuel_j(self, engine_power_w: np.ndarray, time_step_s: float) -> float:
        """Fuel of an engine power trajectory on FASTSim's own efficiency curve [J]."""
        engine = self.fit('engine')
        p = np.clip(np.asarray(engine_power_w, dtype=float), 0.0, None)
        eta = np.interp(p, engine.source_power_w, engine.source_efficiency)
        return float(np.sum(fuel_curve(p, eta, 0.0)) * time_step_s)


def _get(data: Mapping[str, Any], path: str) -> Any:
    node: Any = data
    for key in path.split('.'):
        if not isinstance(node, Mapping) or key not in node:
            raise ConfigError(f'the FASTSim vehicle has no {path!r}')
        node = node[key]
    return node


def _number(data: Mapping[str, Any], path: str) -> float:
    value = _get(data, path)
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise ConfigError(f'the FASTSim vehicle field {path} = {value!r} is not a number')
    return float(value)


def _curve(data: Mapping[str, Any], path: str) -> tuple[list[float], list[float]]:
    interp = _get(data, path)
    try:
        grid = list(interp['data']['grid'][0])
        values = list(interp['data']['values'])
    except (KeyError, TypeError, IndexError) as err:
        raise ConfigError(f'the FASTSim vehicle field {path} is not a 1-D curve') from err
    return grid, values


def thermal_note(fc: Mapping[str, Any]) -> str:
    """What happens to FASTSim's engine thermal model ('' without one)."""
    thermal = fc.get('thrml')
    if not isinstance(thermal, Mapping) or 'FuelConverterThermal' not in thermal:
        return ''
    return (
        "engine: FASTSim's thermal derating (efficiency x 0.78 at the thermostat, towards 1 "
        'hot) is left out on both sides: the hot map, coefficient 1 (hev_ems has no warm-up)'
    )


def _battery_curve(res: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray, str]:
    """Battery efficiency against terminal power [W] (both directions alike)."""
    eff = res['eff_interp']
    cap = float(res['energy_capacity_joules'])
    if 'Constant' in eff:
        value = float(eff['Constant'])
        x = np.linspace(0.0, 1.0, 3) * cap / 3600.0  # up to 1 C
        return x, np.full_like(x, value), f'constant {value:.4f}'
    if 'CRateTemperature' in eff:
        data = eff['CRateTemperature']['data']
        rates = np.asarray(data['grid'][0], dtype=float)
        temps = np.asarray(data['grid'][1], dtype=float)
        values = np.asarray(data['values'], dtype=float)
        temp_c = float(res.get('state', {}).get('temperature_kelvin', 296.15)) - 273.15
        thermal = res.get('thrml')
        if isinstance(thermal, Mapping) and 'RESLumpedThermal' in thermal:
            temp_c = float(thermal['RESLumpedThermal']['state']['temperature_kelvin']) - 273.15
        column = np.array([np.interp(temp_c, temps, row) for row in values])
        lo, hi = BATTERY_C_RATE_RANGE
        c = np.linspace(lo, hi, 41)
        # Discharge (C > 0) and charge (C < 0) efficiencies, averaged: one constant serves both.
        eta = 0.5 * (np.interp(c, rates, column) + np.interp(-c, rates, column))
        return c * cap / 3600.0, eta, f'C-rate table at {temp_c:.0f} degC, C in [0, {hi:g}]'
    raise ConfigError(f'the FASTSim battery efficiency {sorted(eff)} is not supported')


def _loaded_error(segments: list[AffineSegment], x: np.ndarray, y: np.ndarray) -> FitError:
    keep = x >= LOADED_FRACTION * x[-1]
    return fit_error(segments, x[keep], y[keep])


def _component_fit(name: str, segments: list[AffineSegment], x: np.ndarray, y: np.ndarray,
                   efficiency: np.ndarray, note: str) -> ComponentFit:
    """A fitted map with its errors over the whole range and above LOADED_FRACTION."""
    return ComponentFit(
        name=name,
        segments=tuple(segments),
        error=fit_error(segments, x, y),
        loaded_error=_loaded_error(segments, x, y),
        source_power_w=x,
        source_efficiency=efficiency,
        note=note,
    )


def architecture_note(name: str) -> str:
    """Whether the real car is power-split, and how it is modelled."""
    if any(marker in name.lower() for marker in POWER_SPLIT_MARKERS):
        return (
            f'{name} is a power-split (eCVT) hybrid, not parallel; modelled as the closest '
            'parallel equivalent: engine and motor on one shaft before the transmission, '
            "FASTSim's own HEV abstraction (no planetary gear, no second machine)"
        )
    return f'{name}: modelled as a parallel hybrid (FASTSim does not name the architecture)'


def import_vehicle(
    data: Mapping[str, Any],
    *,
    air_density_kg_m3: float,
    rule: FitRule = FitRule.HULL,
    segments: int = 1,
) -> ImportedVehicle:
    """Build an hev_ems vehicle from a FASTSim 3 vehicle's plain data.

    Args:
        data: ``fastsim.Vehicle.to_dict()``.
        air_density_kg_m3: the density FASTSim's drag uses (``fastsim.Air.get_density()``).
        rule: how the one affine segment of each map is fitted.
        segments: segments per map (1 until convex multi-segment maps land).

    Raises:
        ConfigError: the vehicle is not an HEV, or a field is missing or out of range.
    """
    name = str(data.get('name', 'FASTSim vehicle'))
    pt = _get(data, 'pt_type')
    if not isinstance(pt, Mapping) or 'HEV' not in pt:
        kind = sorted(pt) if isinstance(pt, Mapping) else pt
        raise ConfigError(f'{name} is not a hybrid (FASTSim powertrain {kind}); need an HEV')
    hev = pt['HEV']
    default = load_vehicle()
    notes = [architecture_note(name)]

    mass = _number(data, 'mass_kilograms')
    ch = _get(data, 'chassis')
    radius = _number(ch, 'wheel_radius_meters')
    inertia = _number(ch, 'wheel_inertia_kilogram_square_meters') * _number(ch, 'num_wheels')
    chassis = ChassisParams(
        mass_kg=mass,
        rotational_inertia_factor=inertia / radius**2 / mass,
        rolling_coefficient=_number(ch, 'wheel_rr_coef'),
        drag_area_m2=_number(ch, 'drag_coef') * _number(ch, 'frontal_area_square_meters'),
        air_density_kg_m3=air_density_kg_m3,
        wheel_radius_m=radius,
        gravity_m_s2=FASTSIM_GRAVITY_M_S2,
    )

    trans = _get(hev, 'transmission.eff_interp')
    if not isinstance(trans, (int, float)):
        raise ConfigError(f'the FASTSim transmission efficiency {trans!r} is not a constant')
    gearbox = GearboxParams(
        ratios=default.gearbox.ratios,
        efficiency=1.0,
        final_drive_ratio=default.gearbox.final_drive_ratio,
        final_drive_efficiency=float(trans),
    )
    notes.append(
        'gearing: FASTSim has no gearbox; the default 5-speed gearbox, final drive and engine '
        'speed range of config/vehicle.yaml, gears by the gear rule'
    )

    fc = hev['fc']
    p_fc = _number(fc, 'pwr_out_max_watts')
    if thermal_note(fc):
        notes.append(thermal_note(fc))
    x, eta = sample_curve(*_curve(fc, 'eff_interp_from_pwr_out'), p_fc)
    fuel = fuel_curve(x, eta, float(fc.get('pwr_idle_fuel_watts') or 0.0))
    eng_seg = fit_segments(x, fuel, rule, segments)
    e = 1.0 / eng_seg[0].slope
    p0 = eng_seg[0].intercept * e  # Eq. (1): P_f = (P_e + P_e,0) / e
    speeds = np.asarray(default.engine.speed_table_rad_s)
    engine = EngineParams(
        speed_table_rad_s=default.engine.speed_table_rad_s,
        max_torque_n_m=tuple(float(t) for t in p_fc / speeds),
        willans_efficiency=(e,) * speeds.size,
        drag_torque_n_m=tuple(float(t) for t in p0 / speeds),
        min_speed_rad_s=default.engine.min_speed_rad_s,
        max_speed_rad_s=default.engine.max_speed_rad_s,
        fuel_lower_heating_value_j_kg=default.engine.fuel_lower_heating_value_j_kg,
        fuel_density_kg_m3=default.engine.fuel_density_kg_m3,
    )
    fits = [
        _component_fit(
            'engine', eng_seg, x, fuel, eta,
            f'Willans e = {e:.4f}, P_e,0 = {p0:.0f} W at every speed; '
            f'FASTSim peak efficiency {eta.max():.4f} at {x[np.argmax(eta)] / 1e3:.1f} kW, '
            f'{eta[-1]:.4f} at full load {p_fc / 1e3:.0f} kW')
    ]

    em = hev['em']
    p_em = _number(em, 'pwr_out_max_watts')
    grid, values = _curve(em, 'eff_interp_achieved')
    x, eta = sample_curve(grid, values, p_em)
    elec = loss_curve(x, eta)
    mot_seg = fit_segments(x, elec, rule, segments)
    eta_m = 1.0 / mot_seg[0].slope
    eta_g = float(values[0])
    mspeeds = np.asarray(default.motor.speed_table_rad_s)
    with np.errstate(divide='ignore'):
        torque = np.where(mspeeds > 0.0, p_em / np.maximum(mspeeds, 1e-9), 5000.0)
    motor = MotorParams(
        speed_table_rad_s=default.motor.speed_table_rad_s,
        max_torque_n_m=tuple(float(min(t, 5000.0)) for t in torque),
        max_power_w=p_em,
        motor_efficiency=(eta_m,) * mspeeds.size,
        generator_efficiency=(eta_g,) * mspeeds.size,
        max_speed_rad_s=default.motor.max_speed_rad_s,
        gear_ratio=default.motor.gear_ratio,
        gear_efficiency=1.0,
    )
    fits.append(
        _component_fit(
            'motor', mot_seg, x, elec, eta,
            f'motor efficiency {eta_m:.4f}; generator {eta_g:.4f} (FASTSim 3.1 applies its '
            'zero-power efficiency when regenerating)')
    )

    res = hev['res']
    cap = _number(res, 'energy_capacity_joules')
    low, high = _number(res, 'min_soc'), _number(res, 'max_soc')
    x, eta, how = _battery_curve(res)
    chem = loss_curve(x, eta)
    bat_seg = fit_segments(x, chem, rule, segments)
    eta_b = 1.0 / bat_seg[0].slope
    battery = BatteryParams(
        energy_capacity_j=cap * (high - low),
        charge_efficiency=eta_b,
        discharge_efficiency=eta_b,
        auxiliary_power_w=_number(data, 'pwr_aux_base_watts'),
    )
    fits.append(
        _component_fit(
            'battery', bat_seg, x, chem, eta,
            f'efficiency {eta_b:.4f} both ways ({how}); usable {cap * (high - low) / 1e6:.3f}'
            f' MJ = SOC {low:g} to {high:g} of {cap / 1e6:.3f} MJ')
    )
    notes.append(
        'not modelled: engine power ramp, battery power limit '
        f'({_number(res, "pwr_out_max_watts") / 1e3:g} kW), thermal and HVAC loads'
    )
    params = VehicleParams(
        name=f'{name} (from FASTSim, {rule.value} fit)',
        chassis=chassis,
        gearbox=gearbox,
        engine=engine,
        motor=motor,
        battery=battery,
    )
    return ImportedVehicle(
        params=params,
        fits=tuple(fits),
        notes=tuple(notes),
        soc_window=(low, high),
        battery_total_j=cap,
        rule=rule,
    )


def report_lines(imported: ImportedVehicle) -> list[str]:
    """The import report: notes, then each fit with its error."""
    lines = [f'vehicle  {imported.params.name}']
    lines += [f'note     {n}' for n in imported.notes]
    for f in imported.fits:
        err = f.error
        lines.append(
            f'fit      {f.name:<8} {f.note}; error vs FASTSim: max {100 * err.max_rel:.1f} % '
            f'({100 * err.signed_at_worst:+.1f} % at {err.worst_x / 1e3:.2f} kW), '
            f'rms {100 * err.rms_rel:.1f} %; above {100 * LOADED_FRACTION:.0f} % load max '
            f'{100 * f.loaded_error.max_rel:.1f} %, rms {100 * f.loaded_error.rms_rel:.1f} %'
        )
    return lines
