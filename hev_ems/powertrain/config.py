"""Vehicle parameters: frozen dataclasses, validation, and the one place YAML is read into them.

All values are SI. Speed-dependent maps are small tables over a speed grid, linearly interpolated
(and held constant outside the grid), see :mod:`hev_ems.powertrain.model`.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from hev_ems.errors import ConfigError

DEFAULT_VEHICLE_FILE = 'vehicle.yaml'
"""The default vehicle: convex loss maps and a start cost (issue 11)."""
PAPER_VEHICLE_FILE = 'vehicle-paper.yaml'
"""The same car in the paper's model: one Willans line, constant efficiencies, free starts."""

MIN_CAPACITY_J = 3.6e4
"""Smallest usable battery capacity [J] (10 Wh)."""


def _check_range(
    field: str,
    value: float,
    low: float,
    high: float,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> None:
    """Raise ConfigError naming the field, the value and the allowed range."""
    ok = math.isfinite(value) or (high == math.inf and value == math.inf and not high_open)
    if ok:
        ok = (value > low if low_open else value >= low) and (
            value < high if high_open else value <= high
        )
    if not ok:
        left = '(' if low_open else '['
        right = ')' if high_open else ']'
        raise ConfigError(
            f'{field} = {value} is outside the allowed range {left}{low}, {high}{right}'
        )


def _check_table(
    field: str,
    values: Sequence[float],
    length: int,
    low: float,
    high: float,
    *,
    low_open: bool = False,
) -> None:
    if len(values) != length:
        raise ConfigError(
            f'{field} has {len(values)} entries but the speed table has {length}; '
            'give one value per speed'
        )
    for i, v in enumerate(values):
        _check_range(f'{field}[{i}]', v, low, high, low_open=low_open)


def _check_speed_table(field: str, speeds: Sequence[float]) -> None:
    if len(speeds) < 2:
        raise ConfigError(f'{field} needs at least 2 speeds, got {len(speeds)}')
    for i, v in enumerate(speeds):
        _check_range(f'{field}[{i}]', v, 0.0, 5000.0)
    for i in range(1, len(speeds)):
        if speeds[i] <= speeds[i - 1]:
            raise ConfigError(
                f'{field} must increase strictly: {field}[{i}] = {speeds[i]} '
                f'after {speeds[i - 1]}'
            )


MAX_SEGMENTS = 8
"""Most extra affine segments a convex map takes (each adds LP rows and candidate vertices)."""


@dataclass(frozen=True, kw_only=True, slots=True)
class SpeedSegment:
    """One extra affine piece y >= slope(w) x + intercept(w) of a convex piecewise-linear map.

    A map is the maximum of its base line(s) (the Willans line, the constant efficiencies) and
    its extra segments, so it stays convex at every speed and in between (the slopes and
    intercepts are interpolated linearly over the map's speed table).

    Attributes:
        slope: dy/dx at each speed of the table [-] (> 0: the map increases).
        intercept_w: y at x = 0 at each speed of the table [W].
    """

    slope: tuple[float, ...]
    intercept_w: tuple[float, ...]


@dataclass(frozen=True, kw_only=True, slots=True)
class BatterySegment:
    """One extra affine piece P_i >= slope P_b + intercept_w of the battery's convex map.

    Attributes:
        slope: dP_i/dP_b [-] (> 0).
        intercept_w: P_i at P_b = 0 [W].
    """

    slope: float
    intercept_w: float

    def __post_init__(self) -> None:
        _check_range('battery.internal_segments.slope', self.slope, 0.0, 10.0, low_open=True)
        _check_range('battery.internal_segments.intercept_w', self.intercept_w, -1e6, 1e6)


def _check_segments(field: str, segments: Sequence[SpeedSegment], length: int) -> None:
    if len(segments) > MAX_SEGMENTS:
        raise ConfigError(f'{field} has {len(segments)} segments; at most {MAX_SEGMENTS}')
    for j, seg in enumerate(segments):
        if not isinstance(seg, SpeedSegment):
            raise ConfigError(f'{field}[{j}] must be a mapping with slope and intercept_w')
        _check_table(f'{field}[{j}].slope', seg.slope, length, 0.0, 10.0, low_open=True)
        _check_table(f'{field}[{j}].intercept_w', seg.intercept_w, length, -1e6, 1e6)


@dataclass(frozen=True, kw_only=True, slots=True)
class ChassisParams:
    """Longitudinal dynamics of the vehicle body.

    Attributes:
        mass_kg: test mass [kg].
        rotational_inertia_factor: equivalent-mass factor for rotating parts [-] (m_eq = m (1+f)).
        rolling_coefficient: rolling-resistance coefficient c_r [-].
        drag_area_m2: aerodynamic drag area c_d A [m2].
        air_density_kg_m3: air density [kg/m3].
        wheel_radius_m: dynamic wheel radius [m].
        gravity_m_s2: gravitational acceleration [m/s2].
    """

    mass_kg: float
    rotational_inertia_factor: float
    rolling_coefficient: float
    drag_area_m2: float
    air_density_kg_m3: float
    wheel_radius_m: float
    gravity_m_s2: float = 9.81

    def __post_init__(self) -> None:
        _check_range('chassis.mass_kg', self.mass_kg, 100.0, 60000.0)
        _check_range('chassis.rotational_inertia_factor', self.rotational_inertia_factor, 0.0, 1.0)
        _check_range('chassis.rolling_coefficient', self.rolling_coefficient, 0.0, 0.05)
        _check_range('chassis.drag_area_m2', self.drag_area_m2, 0.0, 20.0)
        _check_range('chassis.air_density_kg_m3', self.air_density_kg_m3, 0.5, 2.0)
        _check_range('chassis.wheel_radius_m', self.wheel_radius_m, 0.1, 1.5)
        _check_range('chassis.gravity_m_s2', self.gravity_m_s2, 9.0, 10.5)


@dataclass(frozen=True, kw_only=True, slots=True)
class GearboxParams:
    """Automated gearbox and final drive, Eqs. (4)-(5) and (15)-(16).

    Attributes:
        ratios: gear ratios of gears 1..n [-] (engine speed / gearbox output speed).
        efficiency: gearbox efficiency eta_gb,e [-].
        final_drive_ratio: final-drive ratio [-].
        final_drive_efficiency: final drive and differential efficiency eta_fd [-].
    """

    ratios: tuple[float, ...]
    efficiency: float
    final_drive_ratio: float
    final_drive_efficiency: float

    def __post_init__(self) -> None:
        if not 1 <= len(self.ratios) <= 12:
            raise ConfigError(f'gearbox.ratios has {len(self.ratios)} gears; allowed 1 to 12')
        for i, r in enumerate(self.ratios):
            _check_range(f'gearbox.ratios[{i}]', r, 0.1, 20.0)
        for i in range(1, len(self.ratios)):
            # Gear 1 is the lowest gear: the gear rule and every gear schedule (NEDC's) count up.
            if not self.ratios[i] < self.ratios[i - 1]:
                raise ConfigError(
                    f'gearbox.ratios[{i}] = {self.ratios[i]} must be below '
                    f'gearbox.ratios[{i - 1}] = {self.ratios[i - 1]}: list the ratios from '
                    'gear 1 (the largest) to the top gear (the smallest)')
        _check_range('gearbox.efficiency', self.efficiency, 0.0, 1.0, low_open=True)
        _check_range('gearbox.final_drive_ratio', self.final_drive_ratio, 0.5, 20.0)
        _check_range(
            'gearbox.final_drive_efficiency', self.final_drive_efficiency, 0.0, 1.0, low_open=True
        )


MAX_MIN_ON_TIME_S = 3600.0
"""Longest accepted minimum engine on-time, ``engine.min_on_time_s`` [s]."""


@dataclass(frozen=True, kw_only=True, slots=True)
class EngineParams:
    """Speed-dependent Willans engine, Eqs. (1)-(3) and (31).

    Attributes:
        speed_table_rad_s: speed grid of the maps [rad/s].
        max_torque_n_m: full-load torque at each speed [N m]; P_e,max = T_max w (Eq. 2).
        willans_efficiency: Willans slope e(w) [-] (Eq. 1).
        drag_torque_n_m: drag torque at each speed [N m]; P_e,0 = T_drag w (Eq. 1).
        min_speed_rad_s: lowest speed at which the engine may be engaged [rad/s].
        max_speed_rad_s: highest engine speed [rad/s].
        fuel_lower_heating_value_j_kg: lower heating value of the fuel [J/kg].
        fuel_density_kg_m3: fuel density [kg/m3].
        fuel_segments: extra affine pieces of the fuel map, P_f >= slope P_e + intercept_w
            when on (issue 11): P_f is the maximum of the Willans line and these, a convex
            piecewise-linear map whose best efficiency may lie at part load. None: the paper's
            Willans line alone.
        start_fuel_j: fuel energy of one engine start [J] (0: starts are free, as in the paper).
        min_on_time_s: minimum on-time [s]: a started engine runs at least this long, or until
            a step where it cannot be engaged (the model has no idle: the clutch opens and the
            engine stops) or the end of the horizon (0: none, as in the paper).
    """

    speed_table_rad_s: tuple[float, ...]
    max_torque_n_m: tuple[float, ...]
    willans_efficiency: tuple[float, ...]
    drag_torque_n_m: tuple[float, ...]
    min_speed_rad_s: float
    max_speed_rad_s: float
    fuel_lower_heating_value_j_kg: float
    fuel_density_kg_m3: float
    fuel_segments: tuple[SpeedSegment, ...] = ()
    start_fuel_j: float = 0.0
    min_on_time_s: float = 0.0

    def __post_init__(self) -> None:
        _check_speed_table('engine.speed_table_rad_s', self.speed_table_rad_s)
        n = len(self.speed_table_rad_s)
        _check_table('engine.max_torque_n_m', self.max_torque_n_m, n, 0.0, 5000.0)
        _check_table(
            'engine.willans_efficiency', self.willans_efficiency, n, 0.0, 1.0, low_open=True
        )
        _check_table('engine.drag_torque_n_m', self.drag_torque_n_m, n, 0.0, 1000.0)
        _check_range('engine.min_speed_rad_s', self.min_speed_rad_s, 0.0, 2000.0)
        _check_range(
            'engine.max_speed_rad_s',
            self.max_speed_rad_s,
            self.min_speed_rad_s,
            5000.0,
            low_open=True,
        )
        _check_range(
            'engine.fuel_lower_heating_value_j_kg', self.fuel_lower_heating_value_j_kg, 1e6, 2e8
        )
        _check_range('engine.fuel_density_kg_m3', self.fuel_density_kg_m3, 100.0, 2000.0)
        _check_segments('engine.fuel_segments', self.fuel_segments, n)
        _check_range('engine.start_fuel_j', self.start_fuel_j, 0.0, 1e7)
        _check_range('engine.min_on_time_s', self.min_on_time_s, 0.0, MAX_MIN_ON_TIME_S)


@dataclass(frozen=True, kw_only=True, slots=True)
class MotorParams:
    """Electric motor and its gear set, Eqs. (6)-(10).

    Attributes:
        speed_table_rad_s: speed grid of the maps [rad/s].
        max_torque_n_m: peak torque at each speed [N m], in motor and generator mode.
        max_power_w: peak mechanical power [W]; P_m,max = min(T_max w, max_power_w) and
            P_m,min = -P_m,max (Eq. 8).
        motor_efficiency: eta_m^m(w) in motor mode [-] (Eq. 6).
        generator_efficiency: eta_m^g(w) in generator mode [-] (Eq. 6).
        max_speed_rad_s: highest motor speed [rad/s].
        gear_ratio: motor speed / gearbox output speed [-].
        gear_efficiency: efficiency of the motor gear set eta_gb,m [-] (Eq. 9).
        electric_segments: extra affine pieces P_m,dc >= slope P_m + intercept_w (issue 11):
            P_m,dc is the maximum of the two efficiency lines of Eq. (6) and these, a convex
            piecewise-linear map whose losses grow with the torque.
    """

    speed_table_rad_s: tuple[float, ...]
    max_torque_n_m: tuple[float, ...]
    max_power_w: float
    motor_efficiency: tuple[float, ...]
    generator_efficiency: tuple[float, ...]
    max_speed_rad_s: float
    gear_ratio: float
    gear_efficiency: float
    electric_segments: tuple[SpeedSegment, ...] = ()

    def __post_init__(self) -> None:
        _check_speed_table('motor.speed_table_rad_s', self.speed_table_rad_s)
        n = len(self.speed_table_rad_s)
        _check_table('motor.max_torque_n_m', self.max_torque_n_m, n, 0.0, 5000.0)
        _check_range('motor.max_power_w', self.max_power_w, 0.0, 1e6)
        _check_table('motor.motor_efficiency', self.motor_efficiency, n, 0.0, 1.0, low_open=True)
        _check_table(
            'motor.generator_efficiency', self.generator_efficiency, n, 0.0, 1.0, low_open=True
        )
        _check_range('motor.max_speed_rad_s', self.max_speed_rad_s, 0.0, 5000.0, low_open=True)
        _check_range('motor.gear_ratio', self.gear_ratio, 0.1, 20.0)
        _check_range('motor.gear_efficiency', self.gear_efficiency, 0.0, 1.0, low_open=True)
        _check_segments('motor.electric_segments', self.electric_segments, n)


@dataclass(frozen=True, kw_only=True, slots=True)
class BatteryParams:
    """Battery, Eqs. (11)-(13), (19)-(20).

    Attributes:
        energy_capacity_j: usable energy capacity [J]; battery fractions (CLI, BatteryState
            percentage) are fractions of this value.
        charge_efficiency: loss coefficient eta_b^c when charging [-] (P_i = eta_c P_b).
        discharge_efficiency: loss coefficient eta_b^d when discharging [-] (P_i = P_b / eta_d).
        auxiliary_power_w: constant auxiliary load P_aux [W] (Eq. 11).
        internal_segments: extra affine pieces P_i >= slope P_b + intercept_w (issue 11): P_i
            is the maximum of the two lines of Eq. (12) and these, e.g. tangents of an
            internal-resistance model's convex curve.
    """

    energy_capacity_j: float
    charge_efficiency: float
    discharge_efficiency: float
    auxiliary_power_w: float
    internal_segments: tuple[BatterySegment, ...] = ()

    def __post_init__(self) -> None:
        # 10 Wh: below any traction battery (a mild hybrid's holds 0.2-1 kWh); 1e-6 J was
        # accepted and every cycle then failed as an unreachable target.
        _check_range('battery.energy_capacity_j', self.energy_capacity_j, MIN_CAPACITY_J, 1e10)
        _check_range('battery.charge_efficiency', self.charge_efficiency, 0.0, 1.0, low_open=True)
        _check_range(
            'battery.discharge_efficiency', self.discharge_efficiency, 0.0, 1.0, low_open=True
        )
        _check_range('battery.auxiliary_power_w', self.auxiliary_power_w, 0.0, 1e5)
        if len(self.internal_segments) > MAX_SEGMENTS:
            raise ConfigError(f'battery.internal_segments has {len(self.internal_segments)} '
                              f'segments; at most {MAX_SEGMENTS}')


@dataclass(frozen=True, kw_only=True, slots=True)
class VehicleParams:
    """A complete parallel-HEV parameter set."""

    name: str
    chassis: ChassisParams
    gearbox: GearboxParams
    engine: EngineParams
    motor: MotorParams
    battery: BatteryParams

    def to_dict(self) -> dict[str, Any]:
        """Return the parameters as plain data (the YAML layout), e.g. for bag metadata."""
        data = _plain(dataclasses.asdict(self))
        for section, key in _OPTIONAL:
            if data[section][key] in ([], 0.0):
                del data[section][key]
        return data  # type: ignore[no-any-return]


_OPTIONAL = (
    ('engine', 'fuel_segments'),
    ('engine', 'start_fuel_j'),
    ('engine', 'min_on_time_s'),
    ('motor', 'electric_segments'),
    ('battery', 'internal_segments'),
)
"""Optional fields left out of :meth:`VehicleParams.to_dict` at their defaults (the paper's
model), so that plain data of a vehicle without them is what it was before they existed."""


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


_SECTIONS: dict[str, type] = {
    'chassis': ChassisParams,
    'gearbox': GearboxParams,
    'engine': EngineParams,
    'motor': MotorParams,
    'battery': BatteryParams,
}


def float_from_text(text: str) -> float:
    """A number written as text (YAML strings, CSV cells, command-line values).

    As ``float``, but without '_' between digits: ``float('1_0')`` is 10, which a user who wrote
    '1_0' (a typo for 1.0) did not mean.

    Raises:
        ValueError: the text is not a number.
    """
    if '_' in text:
        raise ValueError(f'{text!r} holds an underscore')
    return float(text)


def parse_number(field: str, value: Any) -> float:
    """A YAML scalar as float; also '42.7e6', which YAML 1.1 reads as a string."""
    if isinstance(value, bool):
        raise ConfigError(f'{field} = {value!r} must be a number')
    if isinstance(value, (int, float)):
        try:
            return float(value)
        except OverflowError:
            raise ConfigError(f'{field} is an integer of over 300 digits, too large for a '
                              'number') from None
    if isinstance(value, str):
        try:
            return float_from_text(value)
        except ValueError:
            pass
    raise ConfigError(f'{field} = {value!r} must be a number')


def _string_keys(name: str, data: Mapping[Any, Any]) -> None:
    """Raise ConfigError unless every key of ``data`` is a string (YAML also allows 1: 2)."""
    bad = [key for key in data if not isinstance(key, str)]
    if bad:
        raise ConfigError(f'{name} has key {bad[0]!r} ({type(bad[0]).__name__}); field names '
                          'are text')


def _build_section(name: str, cls: type, data: Any) -> Any:
    if not isinstance(data, Mapping):
        raise ConfigError(f'{name} must be a mapping of fields, got {type(data).__name__}')
    _string_keys(name, data)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f'{name} has unknown field(s) {unknown}; known: {sorted(fields)}')
    missing = sorted(
        f.name
        for f in dataclasses.fields(cls)
        if f.name not in data and f.default is dataclasses.MISSING
    )
    if missing:
        raise ConfigError(f'{name} is missing field(s) {missing}')
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        field = f'{name}.{key}'
        if key.endswith('_segments'):
            kwargs[key] = _segments(field, value, BatterySegment if name == 'battery' else
                                    SpeedSegment)
            continue
        table = str(fields[key].type).startswith('tuple')  # a per-speed table or the gear ratios
        if table and isinstance(value, list):
            kwargs[key] = tuple(parse_number(f'{field}[{i}]', v) for i, v in enumerate(value))
        elif table:
            raise ConfigError(f'{field} = {value!r} must be a list of numbers')
        elif isinstance(value, (list, Mapping)):
            raise ConfigError(f'{field} = {value!r} must be a number, not a '
                              f'{"list" if isinstance(value, list) else "mapping"}')
        else:
            kwargs[key] = parse_number(field, value)
    return cls(**kwargs)


def _segments(field: str, value: Any, cls: type) -> tuple[Any, ...]:
    """A list of segment mappings (``slope``, ``intercept_w``) as segment dataclasses."""
    if not isinstance(value, list):
        raise ConfigError(f'{field} = {value!r} must be a list of segments')
    out = []
    for j, item in enumerate(value):
        if not isinstance(item, Mapping) or set(item) != {'slope', 'intercept_w'}:
            raise ConfigError(f'{field}[{j}] = {item!r} must be a mapping with exactly the '
                              'fields slope and intercept_w')
        kwargs: dict[str, Any] = {}
        for key in ('slope', 'intercept_w'):
            sub = f'{field}[{j}].{key}'
            raw = item[key]
            if cls is SpeedSegment:
                if not isinstance(raw, list):
                    raise ConfigError(f'{sub} = {raw!r} must be a list of numbers')
                kwargs[key] = tuple(parse_number(f'{sub}[{i}]', v) for i, v in enumerate(raw))
            else:
                kwargs[key] = parse_number(sub, raw)
        out.append(cls(**kwargs))
    return tuple(out)


def vehicle_from_dict(data: Mapping[str, Any]) -> VehicleParams:
    """Build and validate a :class:`VehicleParams` from plain data (the YAML layout).

    Raises:
        ConfigError: a field is missing, unknown, of the wrong type or out of range.
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f'a vehicle file must hold a mapping, got {type(data).__name__}')
    _string_keys('vehicle', data)
    unknown = sorted(set(data) - set(_SECTIONS) - {'name'})
    if unknown:
        raise ConfigError(f'vehicle has unknown section(s) {unknown}; known: {sorted(_SECTIONS)}')
    missing = sorted(set(_SECTIONS) - set(data))
    if missing:
        raise ConfigError(f'vehicle is missing section(s) {missing}')
    sections = {name: _build_section(name, cls, data[name]) for name, cls in _SECTIONS.items()}
    return VehicleParams(name=str(data.get('name', 'vehicle')), **sections)


def default_config_path(filename: str = DEFAULT_VEHICLE_FILE) -> Path:
    """Return the path of a file in the package's config folder (source tree or install).

    Looks in the source tree (editable install), then in ``<prefix>/share/hev_ems/config`` for
    the prefixes of AMENT_PREFIX_PATH and the one this package is installed under (a colcon or
    ament_python install puts the data files there).

    Raises:
        ConfigError: the file is in none of these places.
    """
    package = Path(__file__).resolve().parents[1]  # hev_ems/, from hev_ems/powertrain/
    here = package.parent / 'config' / filename
    if here.is_file():
        return here
    prefixes = [Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    if len(package.parents) > 3:  # <prefix>/lib/pythonX.Y/site-packages/hev_ems
        prefixes.append(package.parents[3])
    candidates = [prefix / 'share' / 'hev_ems' / 'config' / filename for prefix in prefixes]
    for path in candidates:
        if path.is_file():
            return path
    searched = ', '.join(str(p.parent) for p in [here, *candidates])
    raise ConfigError(f'cannot find config/{filename}; searched {searched}')


class _UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML's safe loader, except that a key given twice in one mapping is an error.

    Plain YAML keeps the last value of a repeated key without a word, so a file that sets
    ``mass_kg`` twice would silently drive the second one.
    """

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: dict[Any, yaml.Mark] = {}
        for key_node, _ in node.value:
            if key_node.tag == 'tag:yaml.org,2002:merge':  # '<<: *base' may be overridden
                continue
            key = self.construct_object(key_node, deep=deep)
            try:
                first = seen.get(key)
            except TypeError:  # an unhashable key: the base class reports it
                continue
            if first is not None:
                raise yaml.constructor.ConstructorError(
                    None, None, f'key {key!r} is given twice (first on line {first.line + 1})',
                    key_node.start_mark)
            seen[key] = key_node.start_mark
        return super().construct_mapping(node, deep=deep)


_UniqueKeyLoader.add_constructor(
    yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _UniqueKeyLoader.construct_mapping)


def read_yaml(path: Path) -> Any:
    """Read a YAML file; errors name the file and what is wrong with it (a repeated key too)."""
    try:
        text = Path(path).read_text(encoding='utf-8')
    except OSError as err:
        raise ConfigError(f'cannot read {path}: {err.strerror or err}') from err
    except UnicodeDecodeError as err:
        bad = err.object[err.start : err.start + 1]
        raise ConfigError(
            f'{path} is not UTF-8 text (byte {err.start} is {bad!r}); a YAML file must be UTF-8'
        ) from err
    try:
        loader = _UniqueKeyLoader(text)
        loader.name = str(path)  # the errors' marks name the file, not '<unicode string>'
        try:
            return loader.get_single_data()
        finally:
            loader.dispose()
    except yaml.YAMLError as err:
        raise ConfigError(f'{path} is not valid YAML: {err}') from err


def load_vehicle(path: str | Path | None = None) -> VehicleParams:
    """Load a vehicle parameter file (default: the package's ``config/vehicle.yaml``).

    Raises:
        ConfigError: the file cannot be read or holds invalid parameters.
    """
    file = Path(path) if path is not None else default_config_path()
    try:
        data = read_yaml(file)
    except ConfigError as err:
        if not file.exists() and not file.suffix:  # 'prius': a FASTSim name, perhaps
            raise ConfigError(f'{err} ({FASTSIM_HINT.format(source=file)})') from err
        raise
    try:
        return vehicle_from_dict(data)
    except ConfigError as err:
        if isinstance(data, Mapping) and 'pt_type' in data:  # FASTSim 3's layout
            raise ConfigError(f'{file} is a FASTSim 3 vehicle, not an hev_ems one: '
                              f'{FASTSIM_HINT.format(source=file)}') from err
        raise ConfigError(f'{file}: {err}') from err


FASTSIM_HINT = 'to use a FASTSim vehicle, import it: hev-ems vehicle import-fastsim {source} ' \
    '--out vehicle.yaml'
"""How the errors of a vehicle file point a user holding a FASTSim vehicle to the import."""
