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
  Willans line (:mod:`hev_ems.fastsim.fits`) and, with K > 1 segments, K - 1 fuel segments
  hold at every speed, and the full-load power is flat: T_max(w) = P_max / w.
- motor: motor-mode efficiency (and K - 1 electric segments) from the fit of P_dc(P_m);
  generator mode uses FASTSim's efficiency at zero power fraction, which is what FASTSim 3.1
  applies to every regenerative step (so that side is exact with its base line alone).
- battery: usable energy = capacity x (max_soc - min_soc), so our [0, 1] fractions are FASTSim's
  SOC window; FASTSim's base auxiliary load. One segment: one efficiency for both directions,
  fitted over 0 to 2 C (exact for a constant). K > 1: P_i(P_b) fitted on each side over the
  whole power range the motor can ask of the battery (FASTSim's P_i = P_b / eta discharging,
  eta P_b charging, eta at the signed C-rate), each side with its base efficiency and up to
  K - 1 internal segments.
- controller: FASTSim's HEV controller (``RGWDB``) keeps a started engine on for at least
  ``fc_min_time_on_seconds`` (5 s on the Prius Two, 12.72 s on the Sonata Hybrid; measured:
  its shortest on-runs over UDDS and HWFET are 5 and 13 steps of 1 s). That is a rule of
  FASTSim's controller, not of the engine; it is carried over as ``engine.min_on_time_s`` so
  that the optimum obeys what FASTSim's controller obeys (``min_on_time_s=0`` drops it). The
  model's hold is the weaker one: it ends where the engine cannot be engaged (the clutch
  opens, below ~8 km/h), where FASTSim's engine stays on (it runs at standstill too, at its
  best-efficiency power, charging the battery). With P_e,0 = 0 and free starts, a held engine
  at zero power burns nothing, so the hold changes the optimal schedules, not the optimal fuel
  (bench/vs_fastsim.py: every optimum within 5e-14 of that without it).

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
    SAMPLES,
    AffineSegment,
    FitError,
    FitRule,
    battery_internal_curve,
    evaluate,
    fit_error,
    fit_segments,
    fit_two_sided,
    fuel_curve,
    loss_curve,
    sample_curve,
)
from hev_ems.powertrain.config import (
    MAX_MIN_ON_TIME_S,
    MAX_SEGMENTS,
    BatteryParams,
    BatterySegment,
    ChassisParams,
    EngineParams,
    GearboxParams,
    MotorParams,
    SpeedSegment,
    VehicleParams,
    load_vehicle,
)

FASTSIM_GRAVITY_M_S2 = 9.8
"""FASTSim's ACC_GRAV (its rolling resistance uses 9.8, not 9.80665)."""

BATTERY_C_RATE_RANGE = (0.0, 2.0)
"""C-rates over which a C-rate-dependent battery efficiency is fitted [1/h]."""

LOADED_FRACTION = 0.1
"""Above this fraction of full power a fit's error is also reported on its own."""

DEFAULT_SEGMENTS = 3
"""Segments K per map of a hull fit (base included). Measured on the Prius Two and Sonata Hybrid:
above 10 % load the engine's rms error is 7.5-10 % with K = 1, 1.2 % with 2, 0.5 % with 3 and
0.4 % with 4, and bench/vs_fastsim.py's optima move by at most 0.13 % from K = 3 to 4."""

MAX_FIT_SEGMENTS = 1 + MAX_SEGMENTS // 2
"""Most segments K per map: the battery takes up to K - 1 extra segments on each side."""

POWER_SPLIT_MARKERS = ('prius', 'camry hybrid', 'rav4 hybrid', 'fusion hybrid', 'lexus')
"""Name parts of HEVs that are power-split (eCVT) in reality (Toyota THS, Ford's hybrids)."""


@dataclass(frozen=True, kw_only=True, slots=True)
class ComponentFit:
    """One fitted map and how far it is from FASTSim's curve.

    Attributes:
        name: 'engine', 'motor' or 'battery'.
        segments: the affine segments, the base line(s) first (the battery with K > 1: the
            discharging, then the charging base, then the extra segments).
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
        segments: the most segments K per map (base included).
    """

    params: VehicleParams
    fits: tuple[ComponentFit, ...]
    notes: tuple[str, ...]
    soc_window: tuple[float, float]
    battery_total_j: float
    rule: FitRule
    segments: int = 1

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


def _positive(data: Mapping[str, Any], path: str, where: str) -> float:
    """A number of a FASTSim component that must be positive (a power, a capacity)."""
    value = _number(data, path)
    if not value > 0.0:
        raise ConfigError(f'the FASTSim vehicle field {where}.{path} = {value:g} must be positive')
    return value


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


def _crate_table(res: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray, float]:
    """FASTSim's battery efficiency against the C-rate at its temperature: rates, eta, degC."""
    data = res['eff_interp']['CRateTemperature']['data']
    rates = np.asarray(data['grid'][0], dtype=float)
    temps = np.asarray(data['grid'][1], dtype=float)
    values = np.asarray(data['values'], dtype=float)
    temp_c = float(res.get('state', {}).get('temperature_kelvin', 296.15)) - 273.15
    thermal = res.get('thrml')
    if isinstance(thermal, Mapping) and 'RESLumpedThermal' in thermal:
        temp_c = float(thermal['RESLumpedThermal']['state']['temperature_kelvin']) - 273.15
    return rates, np.array([np.interp(temp_c, temps, row) for row in values]), temp_c


def _battery_curve(res: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray, str]:
    """Battery efficiency against terminal power [W] (both directions alike), one segment."""
    eff = res['eff_interp']
    cap = float(res['energy_capacity_joules'])
    if 'Constant' in eff:
        value = float(eff['Constant'])
        x = np.linspace(0.0, 1.0, 3) * cap / 3600.0  # up to 1 C
        return x, np.full_like(x, value), f'constant {value:.4f}'
    if 'CRateTemperature' in eff:
        rates, column, temp_c = _crate_table(res)
        lo, hi = BATTERY_C_RATE_RANGE
        c = np.linspace(lo, hi, 41)
        # Discharge (C > 0) and charge (C < 0) efficiencies, averaged: one constant serves both.
        eta = 0.5 * (np.interp(c, rates, column) + np.interp(-c, rates, column))
        return c * cap / 3600.0, eta, f'C-rate table at {temp_c:.0f} degC, C in [0, {hi:g}]'
    raise ConfigError(f'the FASTSim battery efficiency {sorted(eff)} is not supported')


def _battery_two_sided(
    res: Mapping[str, Any], charge_w: float, discharge_w: float
) -> tuple[np.ndarray, np.ndarray, str]:
    """Battery efficiency at terminal powers from -charge_w to discharge_w [W], signed C-rate.

    FASTSim 3.1 looks its efficiency up at the signed C-rate P_b / (capacity / 1 h) and clamps
    it beyond the table (measured: 0.864 discharging, 0.892 charging beyond 5 C at 23 degC).
    The table is read at the import temperature; FASTSim's battery warms while it drives (the
    Sonata's efficiency rose by up to 0.9 points over UDDS), so there the fit may lie a little
    above FASTSim's P_i (measured: up to 0.4 % on 14 % of UDDS's steps).
    """
    eff = res['eff_interp']
    cap = float(res['energy_capacity_joules'])
    x = np.concatenate((np.linspace(-charge_w, 0.0, SAMPLES)[:-1],
                        np.linspace(0.0, discharge_w, SAMPLES)))
    rate = x / (cap / 3600.0)
    span = f'C in [{rate[0]:.1f}, {rate[-1]:.1f}]'
    if 'Constant' in eff:
        value = float(eff['Constant'])
        return x, np.full_like(x, value), f'constant {value:.4f}, {span}'
    if 'CRateTemperature' in eff:
        rates, column, temp_c = _crate_table(res)
        return x, np.interp(rate, rates, column), f'C-rate table at {temp_c:.0f} degC, {span}'
    raise ConfigError(f'the FASTSim battery efficiency {sorted(eff)} is not supported')


def _speed_segments(segments: list[AffineSegment], speeds: int) -> tuple[SpeedSegment, ...]:
    """Segments that hold at every speed of a table of ``speeds`` speeds."""
    return tuple(
        SpeedSegment(slope=(s.slope,) * speeds, intercept_w=(s.intercept,) * speeds)
        for s in segments
    )


def _loaded_error(segments: list[AffineSegment], x: np.ndarray, y: np.ndarray) -> FitError:
    keep = np.abs(x) >= LOADED_FRACTION * np.max(np.abs(x))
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


def controller_min_on_time(hev: Mapping[str, Any]) -> tuple[float, str]:
    """FASTSim's controller's minimum engine on-time [s] and where it came from.

    Args:
        hev: the ``pt_type.HEV`` part of ``fastsim.Vehicle.to_dict()``.

    Returns:
        ``fc_min_time_on_seconds`` of the ``RGWDB`` controller, and a note; 0 and a note
        saying so when the controller is missing or of another kind.

    Raises:
        ConfigError: the controller's value is not a number of seconds in range.
    """
    cntrl = hev.get('pt_cntrl')
    if not isinstance(cntrl, Mapping) or not cntrl:
        return 0.0, 'engine: no minimum on-time: the FASTSim vehicle names no HEV controller'
    if not isinstance(cntrl.get('RGWDB'), Mapping):
        return 0.0, (
            f"engine: no minimum on-time: FASTSim's HEV controller {', '.join(sorted(cntrl))} "
            'is not RGWDB, the one with fc_min_time_on_seconds'
        )
    rgwdb = cntrl['RGWDB']
    if 'fc_min_time_on_seconds' not in rgwdb:
        return 0.0, (
            "engine: no minimum on-time: FASTSim's RGWDB controller has no "
            'fc_min_time_on_seconds'
        )
    value = _number(rgwdb, 'fc_min_time_on_seconds')
    if not 0.0 <= value <= MAX_MIN_ON_TIME_S:
        raise ConfigError(
            f'the FASTSim controller field pt_type.HEV.pt_cntrl.RGWDB.fc_min_time_on_seconds '
            f'= {value!r} is outside the allowed range [0, {MAX_MIN_ON_TIME_S:g}] s'
        )
    return value, (
        f"engine: minimum on-time {value:g} s, FASTSim's controller's (RGWDB "
        'fc_min_time_on_seconds): a rule of that controller, not of the engine, kept so that '
        "the optimum obeys what FASTSim's controller obeys (held until the engine cannot be "
        "engaged; FASTSim's also runs at standstill); --min-on-time 0 (min_on_time_s=0) drops it"
    )


def _min_on_time(hev: Mapping[str, Any], asked: float | None) -> tuple[float, str]:
    """The minimum on-time to import [s] and its note: FASTSim's controller's unless asked."""
    fastsim_s, note = controller_min_on_time(hev)
    if asked is None:
        return fastsim_s, note
    ok = isinstance(asked, (int, float)) and not isinstance(asked, bool)
    if not ok or not math.isfinite(asked) or not 0.0 <= asked <= MAX_MIN_ON_TIME_S:
        raise ConfigError(
            f'min_on_time_s (--min-on-time) = {asked!r} is outside the allowed range '
            f"[0, {MAX_MIN_ON_TIME_S:g}] s (0: none; None: FASTSim's controller's value)"
        )
    theirs = f"FASTSim's controller's is {fastsim_s:g} s" if fastsim_s > 0.0 else (
        "FASTSim's controller has none")
    if asked == 0.0:
        return 0.0, f'engine: no minimum on-time, as asked (--min-on-time 0; {theirs})'
    return float(asked), (
        f'engine: minimum on-time {asked:g} s, as asked (--min-on-time; {theirs})'
    )


def import_vehicle(
    data: Mapping[str, Any],
    *,
    air_density_kg_m3: float,
    rule: FitRule = FitRule.HULL,
    segments: int | None = None,
    min_on_time_s: float | None = None,
) -> ImportedVehicle:
    """Build an hev_ems vehicle from a FASTSim 3 vehicle's plain data.

    Args:
        data: ``fastsim.Vehicle.to_dict()``.
        air_density_kg_m3: the density FASTSim's drag uses (``fastsim.Air.get_density()``).
        rule: how the affine segments of each map are fitted.
        segments: most segments K per map, base included, 1 to :data:`MAX_FIT_SEGMENTS`
            (None: :func:`default_segments` of the rule). 1 is the paper's model: a Willans
            line, constant efficiencies.
        min_on_time_s: the engine's minimum on-time [s], 0 to :data:`MAX_MIN_ON_TIME_S`
            (None: FASTSim's controller's, :func:`controller_min_on_time`; 0: none).

    Raises:
        ConfigError: the vehicle is not an HEV, a field is missing or out of range, or
            ``segments`` or ``min_on_time_s`` is out of range (``segments`` above 1 with the
            lsq rule).
    """
    k = default_segments(rule) if segments is None else segments
    if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= MAX_FIT_SEGMENTS:
        raise ConfigError(
            f'segments = {k!r} is outside the allowed range [1, {MAX_FIT_SEGMENTS}] (the '
            f'battery takes up to {MAX_SEGMENTS} extra segments, K - 1 on each side)'
        )
    name = str(data.get('name', 'FASTSim vehicle'))
    pt = _get(data, 'pt_type')
    if not isinstance(pt, Mapping) or 'HEV' not in pt:
        kind = sorted(pt) if isinstance(pt, Mapping) else pt
        raise ConfigError(f'{name} is not a hybrid (FASTSim powertrain {kind}); need an HEV')
    hev = pt['HEV']
    min_on_s, min_on_note = _min_on_time(hev, min_on_time_s)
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
    p_fc = _positive(fc, 'pwr_out_max_watts', 'fc')
    if thermal_note(fc):
        notes.append(thermal_note(fc))
    x, eta = sample_curve(*_curve(fc, 'eff_interp_from_pwr_out'), p_fc,
                          name='fc.eff_interp_from_pwr_out')
    fuel = fuel_curve(x, eta, float(fc.get('pwr_idle_fuel_watts') or 0.0))
    eng_seg = fit_segments(x, fuel, rule, k)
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
        fuel_segments=_speed_segments(eng_seg[1:], speeds.size),
        min_on_time_s=min_on_s,
    )
    notes.append(min_on_note)
    fits = [
        _component_fit(
            'engine', eng_seg, x, fuel, eta,
            f'Willans e = {e:.4f}, P_e,0 = {p0:.0f} W at every speed'
            f'{_extra_note(eng_seg[1:], "fuel")}; '
            f'FASTSim peak efficiency {eta.max():.4f} at {x[np.argmax(eta)] / 1e3:.1f} kW, '
            f'{eta[-1]:.4f} at full load {p_fc / 1e3:.0f} kW')
    ]

    em = hev['em']
    p_em = _positive(em, 'pwr_out_max_watts', 'em')
    grid, values = _curve(em, 'eff_interp_achieved')
    x, eta = sample_curve(grid, values, p_em, name='em.eff_interp_achieved')
    elec = loss_curve(x, eta)
    mot_seg = fit_segments(x, elec, rule, k)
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
        electric_segments=_speed_segments(mot_seg[1:], mspeeds.size),
    )
    fits.append(
        _component_fit(
            'motor', mot_seg, x, elec, eta,
            f'motor efficiency {eta_m:.4f}{_extra_note(mot_seg[1:], "electric")}; '
            f'generator {eta_g:.4f} (FASTSim 3.1 applies its zero-power efficiency when '
            'regenerating)')
    )

    res = hev['res']
    cap = _positive(res, 'energy_capacity_joules', 'res')
    low, high = _number(res, 'min_soc'), _number(res, 'max_soc')
    aux = _number(data, 'pwr_aux_base_watts')
    if k == 1:
        x, eta, how = _battery_curve(res)
        chem = loss_curve(x, eta)
        bat_seg = fit_segments(x, chem, rule, k)
        eta_d = eta_c = 1.0 / bat_seg[0].slope
        extra: list[AffineSegment] = []
        both = f'efficiency {eta_d:.4f} both ways'
    else:
        # The model's battery sees P_b = P_dc + P_aux (Eq. 11): at most P_dc(P_m,max) + P_aux
        # discharging, eta_g P_m,max charging.
        dc_max = float(evaluate(mot_seg, np.array([p_em]))[0])
        x, eta, how = _battery_two_sided(res, p_em * eta_g, dc_max + aux)
        chem = battery_internal_curve(x, eta)
        right, left = fit_two_sided(x, chem, rule, k)
        eta_d, eta_c = 1.0 / right[0].slope, left[0].slope
        extra = right[1:] + left[1:]
        bat_seg = [right[0], left[0], *extra]
        both = (f'discharge efficiency {eta_d:.4f}, charge {eta_c:.4f}'
                f'{_extra_note(extra, "internal")}')
    try:
        battery = BatteryParams(
            energy_capacity_j=cap * (high - low),
            charge_efficiency=eta_c,
            discharge_efficiency=eta_d,
            auxiliary_power_w=aux,
            internal_segments=tuple(
                BatterySegment(slope=s.slope, intercept_w=s.intercept) for s in extra
            ),
        )
    except ConfigError as err:  # name FASTSim's fields, which the user edits
        raise ConfigError(
            f'{err} (from FASTSim: the usable energy res.energy_capacity_joules x (res.max_soc '
            f'- res.min_soc) = {cap:g} J x ({high:g} - {low:g}); the efficiencies from '
            'res.eff_interp; pwr_aux_base_watts)') from err
    fits.append(
        _component_fit(
            'battery', bat_seg, x, chem, eta,
            f'{both} ({how}); usable {cap * (high - low) / 1e6:.3f}'
            f' MJ = SOC {low:g} to {high:g} of {cap / 1e6:.3f} MJ')
    )
    notes.append(
        'not modelled: engine power ramp, battery power limit '
        f'({_number(res, "pwr_out_max_watts") / 1e3:g} kW), thermal and HVAC loads'
    )
    label = f'{rule.value} fit' if k == 1 else f'{rule.value} fit, {k} segments'
    params = VehicleParams(
        name=f'{name} (from FASTSim, {label})',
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
        segments=k,
    )


def default_segments(rule: FitRule) -> int:
    """Segments K per map unless asked: :data:`DEFAULT_SEGMENTS` for hull, 1 for lsq."""
    return DEFAULT_SEGMENTS if rule is FitRule.HULL else 1


def _extra_note(extra: list[AffineSegment], what: str) -> str:
    """', + N <what> segments (...)' for a map's extra segments ('' without any)."""
    if not extra:
        return ''
    slopes = ', '.join(f'{s.slope:.4f}' for s in extra)
    return f', + {len(extra)} {what} segment{"s" if len(extra) > 1 else ""} (slopes {slopes})'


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
