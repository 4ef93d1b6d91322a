"""The one module that imports fastsim: resources, vehicles, cycles and FASTSim's own drive.

FASTSim is an optional extra (``pip install '.[fastsim]'``, installed by ``make venv``); without
it every function here raises :class:`FastsimMissingError` with a one-line hint.
"""

from __future__ import annotations

import copy
import re
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hev_ems.errors import ConfigError, CycleError, HevEmsError
from hev_ems.powertrain import cycles as builtin
from hev_ems.powertrain.cycles import Cycle

AMBIENT_K = 295.15
"""Ambient temperature of FASTSim's shipped cycles [K]."""

INIT_ELEVATION_M = 121.92
"""Initial elevation of FASTSim's shipped cycles [m]."""


class FastsimMissingError(HevEmsError, ImportError):
    """The optional fastsim package is not installed."""


def _first_line(err: Exception, limit: int = 160) -> str:
    """FASTSim's errors carry a Rust backtrace: the first line, shortened."""
    text = str(err).strip()
    first = text.splitlines()[0] if text else type(err).__name__
    return first if len(first) <= limit else first[: limit - 3] + '...'


def _root_cause(err: Exception, limit: int = 400) -> str:
    """What a FASTSim run error says at its root, without the chain of call sites.

    FASTSim wraps an error once per call level ('... failed at line [file:line]' and 'with
    originating error: [...') and appends a Rust backtrace; the innermost message and its
    detail lines are what a user can act on ('failed to meet speed trace; prescribed speed:
    60.54 mph; achieved speed: 59.99 mph; ...'), with the time step it happened at.
    """
    text = str(err).split('Stack backtrace')[0]
    lines = [line.strip() for line in text.splitlines()]
    step = next((line.split(':', 1)[1].strip() for line in lines
                 if line.startswith('time step:')), None)
    wrappers = [i for i, line in enumerate(lines)
                if 'failed at line [' in line or 'originating error' in line]
    tail = lines[wrappers[-1] + 1:] if wrappers else lines
    parts = [line.strip('[] ') for line in tail if line.strip('[] ')]
    parts = [p for p in parts
             if not p.startswith('time step:') and not re.fullmatch(r'[\w/.-]+\.rs:\d+', p)]
    if not parts:
        return _first_line(err, limit)
    cause = '; '.join(re.sub(r'\d+\.\d{3,}', lambda m: f'{float(m[0]):.2f}', p) for p in parts)
    if step is not None:
        cause += f' (time step {step})'
    return cause if len(cause) <= limit else cause[: limit - 3] + '...'


def _fastsim() -> Any:
    try:
        import fastsim
    except ImportError as err:
        raise FastsimMissingError(
            "FASTSim is not installed: pip install '.[fastsim]' (or make venv)"
        ) from err
    return fastsim


def _fastsim_available() -> bool:
    try:
        _fastsim()
    except FastsimMissingError:
        return False
    return True


def vehicle_names() -> list[str]:
    """FASTSim's shipped vehicles (resource names without '.yaml')."""
    return sorted(Path(str(p)).stem for p in _fastsim().Vehicle.list_resources())


def cycle_names() -> list[str]:
    """FASTSim's shipped cycles (resource names without '.csv', lower case)."""
    return sorted(Path(str(p)).stem.lower() for p in _fastsim().Cycle.list_resources())


def resolve_vehicle(spec: str) -> str:
    """A shipped vehicle's resource name from an exact name or a unique case-free part of it.

    Raises:
        ConfigError: no shipped vehicle matches, or more than one does.
    """
    names = vehicle_names()
    key = spec.strip().lower().removesuffix('.yaml')
    exact = [n for n in names if n.lower() == key]
    if exact:
        return exact[0]
    words = key.replace('_', ' ').split()
    hits = [n for n in names if all(w in n.lower().replace('_', ' ') for w in words)]
    if len(hits) == 1:
        return hits[0]
    what = 'matches several' if hits else 'matches none'
    raise ConfigError(
        f'FASTSim vehicle {spec!r} {what} of the shipped vehicles: {", ".join(hits or names)}'
    )


def load_vehicle_object(spec: str) -> Any:
    """A ``fastsim.Vehicle`` from a shipped name (or a part of it) or a FASTSim 3 YAML file.

    Raises:
        ConfigError: the spec is empty or a folder, a file that is not a FASTSim 3 vehicle,
            a ``.yaml`` name that is neither a file nor a shipped vehicle, or a name that
            matches none or several of the shipped vehicles.
    """
    fsim = _fastsim()
    if not spec.strip():
        raise ConfigError('the FASTSim vehicle is empty: give a shipped name (prius, sonata, '
                          '...) or a FASTSim 3 YAML file')
    path = Path(spec)
    if path.is_dir():
        raise ConfigError(f'FASTSim vehicle {spec}: is a folder, not a vehicle file')
    yaml_name = path.suffix.lower() in ('.yaml', '.yml')
    if path.is_file():
        if not yaml_name:
            raise ConfigError(f'FASTSim vehicle file {path}: FASTSim 3 reads a vehicle from a '
                              '.yaml or .yml file; rename it')
        try:
            return fsim.Vehicle.from_file(str(path))
        except Exception as err:  # FASTSim raises plain exceptions for any bad field
            raise ConfigError(f'{path} is not a FASTSim 3 vehicle: {_first_line(err)}') from err
    if yaml_name:  # not a file: a shipped resource's own name ('2016_TOYOTA_Prius_Two.yaml')?
        shipped = {n.lower(): n for n in vehicle_names()}
        name = shipped.get(path.stem.lower()) if path.parent == Path() else None
        if name is None:
            raise ConfigError(f'cannot read FASTSim vehicle file {path}: no such file')
        return fsim.Vehicle.from_resource(name + '.yaml')
    return fsim.Vehicle.from_resource(resolve_vehicle(spec) + '.yaml')


def vehicle_data(spec: str) -> dict[str, Any]:
    """The plain data of a FASTSim vehicle (``Vehicle.to_dict()``)."""
    return dict(load_vehicle_object(spec).to_dict(data_fmt='yaml'))


def air_density_kg_m3() -> float:
    """The air density of FASTSim's drag term [kg/m3]."""
    return float(_fastsim().Air.get_density())


FASTSIM_PREFIX = 'fastsim:'
"""How a cycle spec names a FASTSim cycle resource (``fastsim:udds``)."""


def resolve_cycle(spec: str, time_step_s: float | None = None) -> Cycle:
    """A built-in cycle, a CSV file, or ``fastsim:NAME`` (a cycle shipped with FASTSim).

    The one resolution of a cycle spec, for the command line and the bus node alike.
    """
    if spec.strip().lower().startswith(FASTSIM_PREFIX):
        cycle = load_cycle(spec.strip()[len(FASTSIM_PREFIX):])
        return cycle if time_step_s is None else builtin.resample(cycle, time_step_s)
    try:
        return builtin.load_cycle(spec, time_step_s)
    except CycleError as err:
        if str(err).startswith('unknown cycle'):  # and FASTSim's, which only this layer knows
            key = spec.strip().lower().removesuffix('.csv')
            if _fastsim_available() and key in cycle_names():
                raise CycleError(f'{spec!r} is a FASTSim cycle: write {FASTSIM_PREFIX}{key}'
                                 ) from None
            raise CycleError(f'{err}, or {FASTSIM_PREFIX}NAME (a FASTSim cycle, e.g. '
                             f'{FASTSIM_PREFIX}udds or {FASTSIM_PREFIX}hwfet)') from None
        raise


def load_cycle(name: str) -> Cycle:
    """A FASTSim cycle resource (``udds``, ``hwfet``) as an hev_ems cycle.

    FASTSim's grade is rise over run; ours is an angle [rad].

    Raises:
        CycleError: no such resource, or its time steps are not equal.
    """
    names = cycle_names()
    key = name.strip().lower().removesuffix('.csv')
    if key not in names:
        raise CycleError(f'unknown FASTSim cycle {name!r}: give one of {", ".join(names)}')
    data = _fastsim().Cycle.from_resource(key + '.csv').to_dict(data_fmt='yaml')
    t = np.asarray(data['time_seconds'], dtype=float)
    steps = np.diff(t)
    if not np.allclose(steps, steps[0]):
        raise CycleError(f'FASTSim cycle {key!r} has unequal time steps')
    grade = np.asarray(data.get('grade') or np.zeros(t.size), dtype=float)
    return Cycle(
        name=key.upper(),
        time_step_s=float(steps[0]),
        speed_m_s=np.asarray(data['speed_meters_per_second'], dtype=float),
        gear=None,
        grade_rad=np.arctan(grade[1:]),
    )


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class FastsimDrive:
    """FASTSim's own simulation of a cycle (its rule-based controller, SOC-balanced).

    Arrays have one value per FASTSim time step; value k covers the interval (t_k-1, t_k].

    Attributes:
        fuel_j: fuel energy [J].
        soc_initial: SOC at the start [-] (after FASTSim's SOC balancing).
        soc_final: SOC at the end [-].
        battery_change_j: chemical energy stored at the end minus at the start [J].
        tractive_power_w: power at the wheels [W].
        engine_power_w: engine output power [W], the auxiliary load it carries included.
        engine_on: engine on per step.
        distance_m: distance driven [m].
        trace_met: whether FASTSim's vehicle followed the speed trace.
        notes: what was changed against the shipped vehicle.
    """

    fuel_j: float
    soc_initial: float
    soc_final: float
    battery_change_j: float
    tractive_power_w: np.ndarray
    engine_power_w: np.ndarray
    engine_on: np.ndarray
    time_s: np.ndarray
    distance_m: float
    trace_met: bool
    notes: tuple[str, ...]

    @property
    def engine_starts(self) -> int:
        """Off-to-on transitions (the engine is off before the cycle)."""
        on = self.engine_on.astype(int)
        return int(np.sum(np.diff(np.concatenate(([0], on))) == 1))

    @property
    def tractive_positive_j(self) -> float:
        """Energy the powertrain delivers to the wheels, sum max(P_trac, 0) dt [J]."""
        dt = np.diff(self.time_s, prepend=self.time_s[0])
        return float(np.sum(np.maximum(self.tractive_power_w, 0.0) * dt))


def _hot(data: dict[str, Any]) -> tuple[dict[str, Any], tuple[str, ...]]:
    """A copy whose thermal engine runs on its hot map (efficiency coefficient held at 1).

    FASTSim's exponential model, coeff = max(1 - exp(-(T - offset) / lag), minimum), is held
    at 1 by minimum = 1, and the engine starts at its thermostat temperature: hev_ems has no
    thermal model, so both sides drive the same map.
    """
    out = copy.deepcopy(data)
    fc = out['pt_type']['HEV']['fc']
    thermal = fc.get('thrml')
    if isinstance(thermal, Mapping) and 'FuelConverterThermal' in thermal:
        fct = thermal['FuelConverterThermal']
        fct['state']['temperature_kelvin'] = float(fct['tstat_te_sto_kelvin'])
        for model in fct.get('fc_eff_model', {}).values():
            model['minimum'] = 1.0
        return out, ('FASTSim engine hot (thermal efficiency coefficient held at 1)',)
    return out, ()


def simulate(spec: str, cycle: Cycle) -> FastsimDrive:
    """Run FASTSim's SimDrive of vehicle ``spec`` over ``cycle`` with its own controller.

    Raises:
        HevEmsError: FASTSim cannot drive the cycle.
    """
    fsim = _fastsim()
    # FASTSim's own layout (msgpack form) round-trips through Vehicle.from_dict.
    data, notes = _hot(dict(load_vehicle_object(spec).to_dict()))
    t = np.arange(cycle.steps + 1) * cycle.time_step_s
    grade = np.tan(np.concatenate(([cycle.grade_rad[0]], cycle.grade_rad)))
    cyc = fsim.Cycle.from_dict(
        {
            'name': cycle.name,
            'init_elev_meters': INIT_ELEVATION_M,
            'time_seconds': t.tolist(),
            'speed_meters_per_second': cycle.speed_m_s.tolist(),
            'grade': grade.tolist(),
            # What FASTSim's shipped cycles hold: 22 degC, no solar load, no charger.
            'temp_amb_air_kelvin': [AMBIENT_K] * t.size,
            'pwr_solar_load_watts': [0.0] * t.size,
            'pwr_max_chrg_watts': [0.0] * t.size,
        }
    )
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        try:
            sd = fsim.SimDrive(fsim.Vehicle.from_dict(data), cyc)
            sd.walk()
        except Exception as err:  # FASTSim's errors are plain RuntimeErrors with a backtrace
            raise HevEmsError(f'FASTSim failed on {cycle.name}: {_root_cause(err)}') from err
        df = sd.to_dataframe()

    def col(name: str) -> np.ndarray:
        return np.asarray(df[name], dtype=float)

    h = 'veh.pt_type.HEV.'
    soc = col(h + 'res.history.soc')
    cap = float(data['pt_type']['HEV']['res']['energy_capacity_joules'])
    return FastsimDrive(
        fuel_j=float(col(h + 'fc.history.energy_fuel_joules')[-1]),
        soc_initial=float(soc[0]),
        soc_final=float(soc[-1]),
        battery_change_j=float((soc[-1] - soc[0]) * cap),
        tractive_power_w=col('veh.history.pwr_tractive_watts'),
        # the engine's output: propulsion and the auxiliary load it carries at times (HWFET)
        engine_power_w=col(h + 'fc.history.pwr_prop_watts') + col(h + 'fc.history.pwr_aux_watts'),
        engine_on=col(h + 'fc.history.fc_on') > 0.5,
        time_s=col('cyc.time_seconds'),
        distance_m=float(col('veh.history.dist_meters')[-1]),
        trace_met=bool(np.asarray(df['veh.history.cyc_met_overall'])[-1]),
        notes=notes,
    )
