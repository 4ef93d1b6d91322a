"""Study specifications: the YAML of ``hev-ems study``, validated and expanded into cases.

A spec is either a grid (the product of its axes) or an explicit list of cases::

    cycles: [nedc, ece15, trips/]      # built-ins, CSV files, folders of CSVs
    methods: [tblp, ecms]              # tblp, milp, relaxed, dp, ecms
    method_options: {tblp: {threshold_tol: 1.0e-3}, dp: {grid_points: 401}}
    vehicle:
      base: default                    # or a vehicle YAML file
      set: {chassis.mass_kg: 1500}     # fixed overrides, by dotted key
      vary:                            # axes, by dotted key
        battery.energy_capacity_j: [2.88e6, 5.76e6]
    battery: {start: 0.5, target: [0.45, 0.5], min: 0.0, max: 1.0}   # scalars or lists
    online:                            # closed-loop cases (virtual clock, deterministic)
      bag: bags/nedc-charge-sustaining.mcap    # or  cycle: ece15  (with start, preview_steps)
      vary: {horizon_steps: [60, 120], target_mode: [fixed, reference]}

Every value is checked here, before any case runs: a bad one raises :class:`ConfigError`
naming the key and the reason. So is a repetition, by value: a cycle listed twice (``ECE15``
is ``ece15``, a CSV by two paths), an axis value twice (2880000 is 2.88e6), or two cases that
solve the same thing (they would share one result row). Cycles and vehicles are loaded once
here and identified by a hash of their content, so every case row says exactly what it solved.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from hev_ems.errors import ConfigError, HevEmsError
from hev_ems.online.supervisor import SupervisorParams
from hev_ems.powertrain.config import (
    load_vehicle,
    parse_number,  # the vehicle keys' parser
    read_yaml,
    vehicle_from_dict,
)
from hev_ems.powertrain.cycles import BUILTIN_CYCLES, Cycle, load_cycle
from hev_ems.powertrain.scenario import BatteryWindow

METHODS = ('tblp', 'milp', 'relaxed', 'dp', 'ecms')
METHOD_OPTIONS: dict[str, dict[str, type]] = {
    'tblp': {'threshold_tol': float, 'threshold_rule': str, 'backend': str, 'k_eps': float},
    'relaxed': {'backend': str, 'k_eps': float},
    'milp': {'time_limit_s': float, 'gap': float, 'k_eps': float},
    'dp': {'grid_points': int},
    'ecms': {'mode': str, 'factor': float},
}
"""The options each method accepts in ``method_options`` and their types."""

TOP_KEYS = ('name', 'cycles', 'methods', 'method_options', 'vehicle', 'battery', 'cases',
            'online')
BATTERY_KEYS = {'start': 'start_frac', 'target': 'target_frac', 'min': 'min_frac',
                'max': 'max_frac'}
ONLINE_KEYS = ('bag', 'cycle', 'start', 'preview_steps', 'preview_noise', 'seed', 'set', 'vary')


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class CycleData:
    """A cycle as the spec names it, with its content hash.

    Attributes:
        label: the spec's entry (built-in name or file path).
        cycle: the loaded cycle.
        digest: sha256 of its samples (16 hex digits).
    """

    label: str
    cycle: Cycle
    digest: str


@dataclass(frozen=True, kw_only=True, slots=True)
class Case:
    """One case of a study: plain data, cheap to ship to a worker.

    Attributes:
        index: position in the study's case list (the order of the results).
        kind: 'offline' or 'online'.
        cycle: digest of the cycle (a key of :attr:`Study.cycles`; '' for a bag).
        vehicle: digest of the vehicle (a key of :attr:`Study.vehicles`; '' for a bag).
        overrides: the vehicle's dotted-key overrides (``vehicle.set`` and the case's own),
            (key, value) pairs.
        window: battery start, target, min, max fractions (offline).
        method: offline method, or 'online'.
        options: the method's options, (name, value) pairs.
        supervisor: supervisor parameter changes, (name, value) pairs (online).
        drive: how an online case drives: 'bag' or 'cycle' settings, (name, value) pairs.
    """

    index: int
    kind: str
    cycle: str
    vehicle: str
    overrides: tuple[tuple[str, Any], ...]
    window: tuple[float, float, float, float]
    method: str
    options: tuple[tuple[str, Any], ...] = ()
    supervisor: tuple[tuple[str, Any], ...] = ()
    drive: tuple[tuple[str, Any], ...] = ()

    @property
    def case_id(self) -> str:
        """A hash of every input: the same case in another study or run has the same id."""
        data = {k: v for k, v in _plain_case(self).items() if k != 'index'}
        return _digest(json.dumps(data, sort_keys=True).encode())


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class Study:
    """A validated spec: its cases and the data they refer to.

    Attributes:
        cases: every case, in index order.
        cycles: cycle digest -> cycle.
        vehicles: vehicle digest -> plain vehicle data (the YAML layout).
        bags: bag label -> the bag's 'hev_ems' metadata (online cases over a bag).
        vehicle_base: the base vehicle's label.
        vary_keys: the varied vehicle keys (one column each in the results).
        supervisor_keys: the varied supervisor parameters (one column each).
    """

    cases: tuple[Case, ...]
    cycles: dict[str, CycleData]
    vehicles: dict[str, dict[str, Any]]
    bags: dict[str, dict[str, str]] = field(default_factory=dict)
    vehicle_base: str = 'default'
    vary_keys: tuple[str, ...] = ()
    supervisor_keys: tuple[str, ...] = ()


def load_spec(path: Path) -> Study:
    """Read and expand a study spec file.

    Raises:
        ConfigError: the file is not a mapping, or any key or value is invalid.
    """
    try:
        data = read_yaml(path)
    except HevEmsError as err:
        raise ConfigError(f'spec {path}: {err}') from err
    return build_study(data, base_dir=path.parent)


def build_study(data: Any, base_dir: Path = Path()) -> Study:
    """Expand a spec (plain data) into its cases, checking every value first.

    Raises:
        ConfigError: naming the key and the reason.
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f'the spec must be a mapping, got {type(data).__name__}')
    unknown = sorted(set(data) - set(TOP_KEYS))
    if unknown:
        raise ConfigError(f'spec: unknown key(s) {unknown}; known: {list(TOP_KEYS)}')
    builder = _Builder(base_dir)
    vehicle = _mapping(data.get('vehicle', {}), 'vehicle')
    builder.base(vehicle)
    options = _method_options(data.get('method_options', {}))
    if 'cases' in data:
        if any(k in data for k in ('cycles', 'methods', 'battery')) or 'vary' in vehicle:
            raise ConfigError('cases: an explicit case list replaces the grid; give cycles, '
                              'methods, battery and vehicle.vary inside each case instead')
        builder.explicit(data['cases'], options)
    elif 'cycles' in data or 'online' not in data:
        if 'cycles' not in data:
            raise ConfigError('cycles: missing; a spec needs cycles (or cases, or online)')
        builder.grid(data, vehicle, options)
    if 'online' in data:
        builder.online(_mapping(data['online'], 'online'), vehicle)
    if not builder.cases:
        raise ConfigError('the spec expands to no case')
    used = sorted({c.method for c in builder.cases if c.kind == 'offline'})
    for method in options:
        if method not in used:
            raise ConfigError(f'method_options.{method}: the spec runs no {method} case '
                              f'(its methods: {used}); add {method!r} to methods or drop '
                              'its options')
    return Study(cases=tuple(builder.cases), cycles=builder.cycles, vehicles=builder.vehicles,
                 bags=builder.bags, vehicle_base=builder.base_label,
                 vary_keys=tuple(builder.vary_keys), supervisor_keys=tuple(builder.sup_keys))


class _Builder:
    """Accumulates validated cases and the cycles and vehicles they use."""

    def __init__(self, base_dir: Path) -> None:
        self.base_dir = base_dir
        self.cases: list[Case] = []
        self.cycles: dict[str, CycleData] = {}
        self.vehicles: dict[str, dict[str, Any]] = {}
        self.bags: dict[str, dict[str, str]] = {}
        self.base_label = 'default'
        self.base_data: dict[str, Any] = {}
        self.fixed: dict[str, Any] = {}
        self.vary_keys: list[str] = []
        self.sup_keys: list[str] = []
        self._cycle_labels: dict[str, list[CycleData]] = {}
        self._seen: dict[str, str] = {}

    # --- vehicles ---------------------------------------------------------------------
    def base(self, vehicle: Mapping[str, Any]) -> None:
        unknown = sorted(set(vehicle) - {'base', 'set', 'vary'})
        if unknown:
            raise ConfigError(f'vehicle: unknown key(s) {unknown}; known: base, set, vary')
        base = vehicle.get('base', 'default')
        if not isinstance(base, str):
            raise ConfigError(f'vehicle.base = {base!r} must be "default" or a file path')
        try:
            params = load_vehicle(None if base == 'default' else self._path(base))
        except HevEmsError as err:
            raise ConfigError(f'vehicle.base = {base!r}: {err}') from err
        self.base_label = base
        self.base_data = params.to_dict()
        self.fixed = {k: _scalar(v, f'vehicle.set.{k}') for k, v in
                      _mapping(vehicle.get('set', {}), 'vehicle.set').items()}
        for key in self.fixed:
            _check_dotted(self.base_data, key, 'vehicle.set')

    def stated(self, overrides: Mapping[str, Any]) -> tuple[tuple[str, Any], ...]:
        """A case's overrides as its results state them: ``vehicle.set`` and its own."""
        return _pairs({**self.fixed, **overrides})

    def vehicle(self, overrides: Mapping[str, Any], where: str) -> str:
        """Validate a vehicle (base + fixed + overrides) and return its digest.

        An error is put on ``vehicle.set`` when there are no overrides, or when it names a
        fixed key that the overrides leave alone; else on ``where``.
        """
        data = copy.deepcopy(self.base_data)
        for key, value in {**self.fixed, **overrides}.items():
            _set_dotted(data, key, value, where)
        try:
            plain = vehicle_from_dict(data).to_dict()
        except HevEmsError as err:
            fixed = [k for k in self.fixed if k not in overrides]
            if not overrides or any(str(err).startswith((f'{k} ', f'{k}[')) for k in fixed):
                where = 'vehicle.set'
            raise ConfigError(f'{where}: {err}') from err
        digest = _digest(json.dumps(plain, sort_keys=True).encode())
        self.vehicles.setdefault(digest, plain)
        return digest

    def vary(self, vehicle: Mapping[str, Any]) -> list[dict[str, Any]]:
        vary = _mapping(vehicle.get('vary', {}), 'vehicle.vary')
        axes = {}
        for key, values in vary.items():
            _check_dotted(self.base_data, key, 'vehicle.vary')
            axes[key] = _axis(values, f'vehicle.vary.{key}')
            if key not in self.vary_keys:
                self.vary_keys.append(key)
        return [dict(zip(axes, combo, strict=True)) for combo in itertools.product(*axes.values())]

    # --- cycles -----------------------------------------------------------------------
    def cycle_entries(self, entry: Any, where: str) -> list[CycleData]:
        if not isinstance(entry, str) or not entry.strip():
            raise ConfigError(f'{where} = {entry!r} must be a cycle name, a CSV file or a folder')
        if entry in self._cycle_labels:
            return self._cycle_labels[entry]
        if entry.strip().lower() in BUILTIN_CYCLES:
            sources = [(entry, entry)]
        else:
            path = self._path(entry)
            if path.is_dir():
                files = sorted(path.glob('*.csv'))
                if not files:
                    raise ConfigError(f'{where} = {entry!r}: the folder holds no *.csv file')
                sources = [(str(Path(entry) / f.name), str(f)) for f in files]
            elif path.is_file():
                sources = [(entry, str(path))]
            else:
                raise ConfigError(f'{where} = {entry!r}: not a built-in cycle '
                                  f'({sorted(BUILTIN_CYCLES)}), a CSV file or a folder')
        found = []
        for label, source in sources:
            try:
                cycle = load_cycle(source)
            except HevEmsError as err:
                raise ConfigError(f'{where} = {label!r}: {err}') from err
            data = CycleData(label=label, cycle=cycle, digest=cycle_digest(cycle))
            self.cycles.setdefault(data.digest, data)
            found.append(data)  # its own label (for messages); the study keeps the first
        self._cycle_labels[entry] = found
        return found

    # --- the grid and explicit cases ----------------------------------------------------
    def grid(self, data: Mapping[str, Any], vehicle: Mapping[str, Any],
             options: dict[str, tuple[tuple[str, Any], ...]]) -> None:
        entries = data['cycles']
        entries = [entries] if isinstance(entries, str) else entries
        if not isinstance(entries, list) or not entries:
            raise ConfigError(f'cycles = {entries!r} must be a non-empty list')
        found = [(f'cycles[{i}] = {e!r}', e, self.cycle_entries(e, f'cycles[{i}]'))
                 for i, e in enumerate(entries)]
        cycles = _unique_cycles(found)
        methods = _methods(data.get('methods', ['tblp']), 'methods')
        windows = _windows(_mapping(data.get('battery', {}), 'battery'))
        for combo in self.vary(vehicle):
            digest = self.vehicle(combo, 'vehicle.vary ' + _show(combo))
            for cyc in cycles:
                for method in methods:
                    for window in windows:
                        self.add(Case(index=len(self.cases), kind='offline', cycle=cyc.digest,
                                      vehicle=digest, overrides=self.stated(combo),
                                      window=window,
                                      method=method, options=options.get(method, ())),
                                 f'the grid case {cyc.label!r}, {method}, {_show(combo)}, '
                                 f'battery {window}')

    def explicit(self, entries: Any, options: dict[str, tuple[tuple[str, Any], ...]]) -> None:
        if not isinstance(entries, list) or not entries:
            raise ConfigError(f'cases = {entries!r} must be a non-empty list of mappings')
        for i, entry in enumerate(entries):
            where = f'cases[{i}]'
            entry = _mapping(entry, where)
            unknown = sorted(set(entry) - {'cycle', 'method', 'vehicle', 'battery'})
            if unknown:
                raise ConfigError(f'{where}: unknown key(s) {unknown}; known: cycle, method, '
                                  'vehicle, battery')
            if 'cycle' not in entry:
                raise ConfigError(f'{where}.cycle: missing')
            overrides = {k: _scalar(v, f'{where}.vehicle.{k}') for k, v in
                         _mapping(entry.get('vehicle', {}), f'{where}.vehicle').items()}
            for key in overrides:
                _check_dotted(self.base_data, key, f'{where}.vehicle')
                if key not in self.vary_keys:
                    self.vary_keys.append(key)
            digest = self.vehicle(overrides, f'{where}.vehicle')
            (method,) = _methods([entry.get('method', 'tblp')], f'{where}.method')
            windows = _windows(_mapping(entry.get('battery', {}), f'{where}.battery'),
                               scalar=True, where=f'{where}.battery')
            for cyc in self.cycle_entries(entry['cycle'], f'{where}.cycle'):
                self.add(Case(index=len(self.cases), kind='offline', cycle=cyc.digest,
                              vehicle=digest, overrides=self.stated(overrides),
                              window=windows[0],
                              method=method, options=options.get(method, ())),
                         where if cyc.label == entry['cycle'] else f'{where} ({cyc.label})')

    # --- online cases -------------------------------------------------------------------
    def online(self, online: Mapping[str, Any], vehicle: Mapping[str, Any]) -> None:
        unknown = sorted(set(online) - set(ONLINE_KEYS))
        if unknown:
            raise ConfigError(f'online: unknown key(s) {unknown}; known: {list(ONLINE_KEYS)}')
        if ('bag' in online) == ('cycle' in online):
            raise ConfigError('online: give exactly one of bag (a recorded drive) or cycle')
        if 'bag' in online and set(online) & {'start', 'preview_steps', 'preview_noise', 'seed'}:
            raise ConfigError('online: start and the preview come from the bag; give them only '
                              'with online.cycle')
        fixed = {k: _scalar(v, f'online.set.{k}')
                 for k, v in _mapping(online.get('set', {}), 'online.set').items()}
        vary = _mapping(online.get('vary', {}), 'online.vary')
        axes = {k: _axis(v, f'online.vary.{k}') for k, v in vary.items()}
        for key in list(fixed) + list(axes):
            if key not in SupervisorParams.__dataclass_fields__:  # type: ignore[attr-defined]
                known = [f.name for f in fields(SupervisorParams)]
                raise ConfigError(f'online: {key!r} is not a parameter of the supervisor '
                                  "algorithm (SupervisorParams; the node's own autostart and "
                                  "vehicle_config are not: vary the vehicle under 'vehicle'); "
                                  f"known: {', '.join(known)}")
        self.sup_keys += [k for k in axes if k not in self.sup_keys]
        combos = [dict(zip(axes, c, strict=True)) for c in itertools.product(*axes.values())]
        if 'bag' in online:
            meta = self._bag(online['bag'])
            drive: tuple[tuple[str, Any], ...] = (('bag', str(online['bag'])),
                                                  ('start', float(meta['initial_energy_frac'])))
            base = SupervisorParams(**json.loads(meta['supervisor_params']))
            vehicles: list[tuple[str, dict[str, Any]]] = [('', {})]
            cycle = ''
        else:
            (cyc,) = self.cycle_entries(online['cycle'], 'online.cycle')[:1]
            cycle = cyc.digest
            drive = tuple(sorted({
                'start': _number(online.get('start', 0.5), 'online.start'),
                'preview_steps': _integer(online.get('preview_steps', 300),
                                          'online.preview_steps'),
                'preview_noise': _number(online.get('preview_noise', 0.0), 'online.preview_noise'),
                'seed': _integer(online.get('seed', 0), 'online.seed'),
            }.items()))
            base = SupervisorParams()
            vehicles = [(self.vehicle(c, 'vehicle.vary ' + _show(c)), c)
                        for c in self.vary(vehicle)]
            _check_drive(dict(drive))
        for digest, overrides in vehicles:
            for combo in combos:
                changes = {**fixed, **combo}
                try:
                    params = base.with_changes(**changes)
                except (HevEmsError, TypeError) as err:
                    raise ConfigError(f'online {_show(changes)}: {err}') from err
                window = (float(dict(drive).get('start', 0.5)), params.target_frac,
                          params.min_energy_frac, params.max_energy_frac)
                self.add(Case(index=len(self.cases), kind='online', cycle=cycle, vehicle=digest,
                              # a bag's vehicle is its own: vehicle.set does not apply to it
                              overrides=self.stated(overrides) if digest else (),
                              window=window, method='online',
                              supervisor=_pairs(changes), drive=drive),
                         f'online {_show({**overrides, **changes})}')

    def _bag(self, label: Any) -> dict[str, str]:
        if not isinstance(label, str):
            raise ConfigError(f'online.bag = {label!r} must be a file path')
        if label not in self.bags:
            from hev_ems.bag import BagError, BagReader
            from hev_ems.bag.recorder import METADATA_NAME
            from hev_ems.online.closed_loop import DriveSetup

            try:
                meta = BagReader(self._path(label)).metadata()[METADATA_NAME]
                DriveSetup.from_metadata(meta)
            except (BagError, KeyError, HevEmsError, OSError) as err:
                raise ConfigError(f'online.bag = {label!r}: not a readable hev_ems bag '
                                  f'({err})') from err
            self.bags[label] = dict(meta)
        return self.bags[label]

    def add(self, case: Case, where: str) -> None:
        """Append a case; one that solves what an earlier one solves is an error.

        Two cases are the same when they solve the same cycle samples with the same vehicle
        (its content: overrides that give the same vehicle are the same), battery window,
        method and settings; they would share a result row.
        """
        plain = _plain_case(case)
        key = json.dumps({k: v for k, v in plain.items() if k not in ('index', 'overrides')},
                         sort_keys=True)
        if key in self._seen:
            raise ConfigError(f'{where} is the same case as {self._seen[key]} (same cycle '
                              'samples, vehicle, battery window, method and settings); list '
                              'each case once')
        self._seen[key] = where
        self.cases.append(case)

    def _path(self, entry: str) -> Path:
        path = Path(entry)
        return path if path.is_absolute() else self.base_dir / path


# --- helpers ------------------------------------------------------------------------------
def cycle_digest(cycle: Cycle) -> str:
    """sha256 of a cycle's samples and time step (16 hex digits)."""
    h = hashlib.sha256()
    h.update(repr(float(cycle.time_step_s)).encode())
    for arr in (cycle.speed_m_s, cycle.grade_rad, cycle.gear):
        h.update(b'|' if arr is None else np.ascontiguousarray(arr, dtype=float).tobytes())
    return h.hexdigest()[:16]


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


def _plain_case(case: Case) -> dict[str, Any]:
    return {f.name: getattr(case, f.name) for f in fields(Case)}


def _mapping(value: Any, where: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ConfigError(f'{where} = {value!r} must be a mapping')
    for key in value:
        if not isinstance(key, str):
            raise ConfigError(f'{where}: key {key!r} must be a string')
    return value


def _scalar(value: Any, where: str) -> Any:
    """A value of a dotted key: numbers checked, numeric text made a number, the rest kept.

    YAML 1.1 reads '2.88e6' as a string: text that is a finite number becomes a float (as
    the vehicle keys read it); '1e400' (no finite float) and an integer too large for a float
    are errors. Lists and mappings (the gear ratios) are read element by element.

    Raises:
        ConfigError: a number that is no finite float, naming ``where`` and the value.
    """
    if isinstance(value, list):
        return [_scalar(v, f'{where}[{i}]') for i, v in enumerate(value)]
    if isinstance(value, Mapping):
        return {k: _scalar(v, f'{where}.{k}') for k, v in value.items()}
    if isinstance(value, int) and not isinstance(value, bool):
        parse_number(where, value)  # an integer beyond a float is an error
        return value
    if isinstance(value, str):
        try:
            number = parse_number(where, value)
        except ConfigError:
            return value  # text: a name, a mode
        if math.isfinite(number):
            return number
        if any(c.isdigit() for c in value):
            raise ConfigError(f'{where} = {value!r} is not a finite number')
    return value  # also 'nan' or 'inf' as text: the vehicle or supervisor check names them


def _axis(values: Any, where: str) -> list[Any]:
    values = values if isinstance(values, list) else [values]
    values = [_scalar(v, f'{where}[{i}]') for i, v in enumerate(values)]
    if not values:
        raise ConfigError(f'{where} = [] must list at least one value')
    seen: dict[str, int] = {}
    for i, v in enumerate(values):
        key = json.dumps(_by_value(v), sort_keys=True)
        if key in seen:
            j = seen[key]
            raise ConfigError(f'{where}[{i}] = {v!r} is the same value as {where}[{j}] = '
                              f'{values[j]!r}; list each value once')
        seen[key] = i
    return values


def _by_value(value: Any) -> Any:
    """A value with every number a float, so that 2880000 and 2.88e6 compare equal."""
    if isinstance(value, list):
        return [_by_value(v) for v in value]
    if isinstance(value, Mapping):
        return {k: _by_value(v) for k, v in value.items()}
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    return value


def _number(value: Any, where: str) -> float:
    """A finite number; numeric text ('1e-3', a string to YAML 1.1) read as the vehicle keys.

    Raises:
        ConfigError: not a number, or not finite, naming ``where`` and the value.
    """
    number = parse_number(where, value)
    if not math.isfinite(number):
        raise ConfigError(f'{where} = {value!r} must be a finite number')
    return number


def _integer(value: Any, where: str) -> int:
    """A whole number (10, 10.0 or '1e3'); 10.7 is an error, not 10.

    Raises:
        ConfigError: not a finite whole number, naming ``where`` and the value.
    """
    number = _number(value, where)
    if not number.is_integer():
        raise ConfigError(f'{where} = {value!r} must be an integer')
    return value if isinstance(value, int) else int(number)


def _unique_cycles(entries: list[tuple[str, str, list[CycleData]]]) -> list[CycleData]:
    """The cycles of the entries, each once.

    Raises:
        ConfigError: an entry repeats a cycle (the same samples, by another name, path or
            folder), naming both entries.
    """
    cycles: list[CycleData] = []
    seen: dict[str, str] = {}
    for where, entry, found in entries:
        for cyc in found:
            name = where if cyc.label == entry else f'{where} ({cyc.label})'
            if cyc.digest in seen:
                raise ConfigError(f'{name} is the same cycle as {seen[cyc.digest]} (the same '
                                  'samples); list each cycle once')
            seen[cyc.digest] = name
            cycles.append(cyc)
    return cycles


def dotted_value(data: Mapping[str, Any], key: str) -> Any:
    """The value at a dotted key of the vehicle YAML ('battery.energy_capacity_j')."""
    node: Any = data
    for part in key.split('.'):
        node = node[part]
    return node


def _check_dotted(data: Mapping[str, Any], key: str, where: str) -> None:
    node: Any = data
    for part in key.split('.'):
        if not isinstance(node, Mapping) or part not in node:
            raise ConfigError(f'{where}: {key!r} is not a key of the vehicle YAML (sections '
                              f'{sorted(k for k in data if k != "name")}, e.g. '
                              "'battery.energy_capacity_j')")
        node = node[part]


def _set_dotted(data: dict[str, Any], key: str, value: Any, where: str) -> None:
    _check_dotted(data, key, where)
    *parents, last = key.split('.')
    node = data
    for part in parents:
        node = node[part]
    node[last] = value


def _methods(value: Any, where: str) -> list[str]:
    values = [value] if isinstance(value, str) else value
    if not isinstance(values, list) or not values:
        raise ConfigError(f'{where} = {value!r} must list methods from {list(METHODS)}')
    for m in values:
        if m not in METHODS:
            raise ConfigError(f'{where}: {m!r} is not one of {list(METHODS)}')
    if len(set(values)) != len(values):
        raise ConfigError(f'{where} = {values!r} lists a method twice')
    return list(values)


def _method_options(value: Any) -> dict[str, tuple[tuple[str, Any], ...]]:
    options: dict[str, tuple[tuple[str, Any], ...]] = {}
    for method, opts in _mapping(value, 'method_options').items():
        if method not in METHOD_OPTIONS:
            raise ConfigError(f'method_options: {method!r} is not one of {list(METHODS)}')
        opts = _mapping(opts, f'method_options.{method}')
        allowed = METHOD_OPTIONS[method]
        values: dict[str, Any] = {}
        for name, v in opts.items():
            if name not in allowed:
                raise ConfigError(f'method_options.{method}: unknown option {name!r}; known: '
                                  f'{sorted(allowed)}')
            where = f'method_options.{method}.{name}'
            if allowed[name] is str:
                if not isinstance(v, str):
                    raise ConfigError(f'{where} = {v!r} must be a string')
                known = _string_choices().get(name)
                if known is not None and v not in known:
                    raise ConfigError(f'{where} = {v!r} is not one of {list(known)}')
                values[name] = v
            else:
                values[name] = (_integer if allowed[name] is int else _number)(v, where)
        options[method] = _pairs(values)
        from hev_ems.study.cases import check_options

        try:
            check_options(method, dict(options[method]))
        except (HevEmsError, ValueError) as err:
            raise ConfigError(f'method_options.{method}: {err}') from err
    return options


def _string_choices() -> dict[str, tuple[str, ...]]:
    """The allowed values of the string options of ``method_options``."""
    from hev_ems.algorithms.ecms import MODE_CHOICES
    from hev_ems.algorithms.tblp import ThresholdRule
    from hev_ems.backends import BackendName

    return {'threshold_rule': tuple(r.value for r in ThresholdRule),
            'backend': tuple(b.value for b in BackendName), 'mode': MODE_CHOICES}


def _windows(battery: Mapping[str, Any], scalar: bool = False,
             where: str = 'battery') -> list[tuple[float, float, float, float]]:
    unknown = sorted(set(battery) - set(BATTERY_KEYS))
    if unknown:
        raise ConfigError(f'{where}: unknown key(s) {unknown}; known: {list(BATTERY_KEYS)}')
    axes: dict[str, list[Any]] = {}
    for key in BATTERY_KEYS:
        if key not in battery:
            continue
        if scalar and isinstance(battery[key], list):
            raise ConfigError(f'{where}.{key} = {battery[key]!r} must be one number in a case')
        axes[key] = [_number(v, f'{where}.{key}') for v in _axis(battery[key], f'{where}.{key}')]
    windows = []
    for combo in itertools.product(*axes.values()):
        values = dict(zip(axes, combo, strict=True))
        try:
            w = BatteryWindow(**{BATTERY_KEYS[k]: v for k, v in values.items()},
                              labels=_battery_labels(where))
        except ConfigError as err:
            raise ConfigError(f'{where} {_show(values)}: {err}') from err
        windows.append((w.start_frac, w.target, w.min_frac, w.max_frac))
    return windows


def _battery_labels(where: str) -> dict[str, str]:
    """The spec's own names of the battery fields, for BatteryWindow's errors."""
    labels = {field: f'{where}.{key}' for key, field in BATTERY_KEYS.items()}
    return {**labels, 'target': labels['target_frac']}


def _check_drive(drive: Mapping[str, Any]) -> None:
    from hev_ems.online.simulation import PreviewParams

    if not 0.0 <= drive['start'] <= 1.0:
        raise ConfigError(f'online.start = {drive["start"]!r} is outside [0, 1]')
    try:
        PreviewParams(steps=drive['preview_steps'], noise=drive['preview_noise'],
                      seed=drive['seed'])
    except HevEmsError as err:
        raise ConfigError(f'online: {err}') from err


def _pairs(mapping: Mapping[str, Any]) -> tuple[tuple[str, Any], ...]:
    return tuple(mapping.items())


def _show(mapping: Mapping[str, Any]) -> str:
    return ', '.join(f'{k} = {v!r}' for k, v in mapping.items()) or '(base)'
