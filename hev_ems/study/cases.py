"""Running one study case: a batch of cases becomes result rows (pure core, runs on workers).

A batch carries its cases and the vehicles and cycles they use as plain data, so a worker needs
the installed package and nothing else (no shared files). Each row holds the case's inputs,
the keys of ``hev-ems solve --json`` (or a closed-loop drive's totals), timings and the
hev_ems version; a case that fails becomes a row with ``error`` set, and the batch goes on.
"""

from __future__ import annotations

import json
import math
import socket
import time
import traceback
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hev_ems import __version__
from hev_ems.errors import ConfigError, HevEmsError
from hev_ems.powertrain.config import VehicleParams, vehicle_from_dict
from hev_ems.powertrain.cycles import Cycle
from hev_ems.powertrain.model import StepMaps, check_drivable, step_maps
from hev_ems.report import fuel_mass_g, summary
from hev_ems.results import SLACK_TOLERANCE_J, StrategyResult
from hev_ems.study.spec import Case, Study, dotted_value

COLUMNS: dict[str, str] = {
    # inputs
    'case_index': 'int', 'case_id': 'str', 'kind': 'str', 'cycle': 'str', 'cycle_name': 'str',
    'cycle_hash': 'str', 'cycle_steps': 'int', 'vehicle_base': 'str',
    'vehicle_overrides': 'str', 'vehicle_hash': 'str', 'battery_capacity_j': 'float',
    'eb_start_frac': 'float', 'eb_target_frac': 'float', 'eb_min_frac': 'float',
    'eb_max_frac': 'float', 'method': 'str', 'method_options': 'str',
    'supervisor_changes': 'str', 'bag': 'str',
    # the outputs of `solve --json`
    'status': 'str', 'backend': 'str', 'objective': 'float', 'fuel_g': 'float',
    'fuel_l_per_100km': 'float', 'fuel_j': 'float', 'solve_time_s': 'float',
    'lp_solves': 'int', 'engine_starts': 'int', 'eb_final_frac': 'float', 'slack_j': 'float',
    'mip_gap': 'float', 'distance_km': 'float', 'segments': 'str', 'thresholds': 'floats',
    'plant_check': 'str',
    # closed-loop outputs
    'steps': 'int', 'unmet_energy_j': 'float', 'fallbacks': 'int', 'deadline_misses': 'int',
    'lp_solves_mean': 'float', 'step_time_p50_s': 'float', 'step_time_p99_s': 'float',
    # failures, timings, provenance
    'error': 'str', 'error_type': 'str', 'wall_time_s': 'float', 'cpu_time_s': 'float',
    'setup_time_s': 'float',
    'worker': 'str', 'hev_ems_version': 'str',
}
"""Every result column and its type ('int', 'float', 'str', 'floats'), besides one column per
varied vehicle key ('vehicle.<key>': 'float' for a number, else 'str', JSON text for a list
such as the gear ratios) and one per varied supervisor parameter ('supervisor.<name>', typed
by its values); see :func:`hev_ems.study.runner.columns`."""

TIMING_COLUMNS = ('solve_time_s', 'wall_time_s', 'cpu_time_s', 'setup_time_s', 'worker',
                  'step_time_p50_s', 'step_time_p99_s')
"""Columns that depend on the machine and its load; every other column is reproducible."""

_MAPS_CACHE_SIZE = 32
_maps_cache: OrderedDict[tuple[str, str], StepMaps] = OrderedDict()


@dataclass(frozen=True, kw_only=True, slots=True)
class Batch:
    """Cases and the data they need, as shipped to a worker.

    Attributes:
        cases: the cases.
        cycles: cycle digest -> (name, label, time step [s], speed [m/s], gear or None, grade
            [rad]).
        vehicles: vehicle digest -> plain vehicle data.
        bags: bag label -> 'hev_ems' metadata.
        vehicle_base: the base vehicle's label.
        vary_keys: varied vehicle keys.
        supervisor_keys: varied supervisor parameters.
    """

    cases: tuple[Case, ...]
    cycles: dict[str, tuple[Any, ...]] = field(default_factory=dict)
    vehicles: dict[str, dict[str, Any]] = field(default_factory=dict)
    bags: dict[str, dict[str, str]] = field(default_factory=dict)
    vehicle_base: str = 'default'
    vary_keys: tuple[str, ...] = ()
    supervisor_keys: tuple[str, ...] = ()


def make_batches(study: Study, cases: Sequence[Case], size: int) -> list[Batch]:
    """Cut cases (in order) into batches that carry only the data they use."""
    batches = []
    for start in range(0, len(cases), max(1, size)):
        part = tuple(cases[start:start + size])
        cycles = {}
        for c in part:
            if c.cycle and c.cycle not in cycles:
                d = study.cycles[c.cycle]
                cyc = d.cycle
                cycles[c.cycle] = (cyc.name, d.label, cyc.time_step_s, cyc.speed_m_s, cyc.gear,
                                   cyc.grade_rad)
        vehicles = {c.vehicle: study.vehicles[c.vehicle] for c in part if c.vehicle}
        bags = {dict(c.drive)['bag']: study.bags[dict(c.drive)['bag']]
                for c in part if 'bag' in dict(c.drive)}
        batches.append(Batch(cases=part, cycles=cycles, vehicles=vehicles, bags=bags,
                             vehicle_base=study.vehicle_base, vary_keys=study.vary_keys,
                             supervisor_keys=study.supervisor_keys))
    return batches


UNEXPECTED = 'unexpected'
"""How ``error_type`` begins for an error that is not an hev_ems error (a bug)."""


def run_batch(batch: Batch) -> list[dict[str, Any]]:
    """Run every case of a batch; one row per case, in the batch's order."""
    worker = socket.gethostname()
    return [run_case(case, batch, worker) for case in batch.cases]


def run_case(case: Case, batch: Batch, worker: str = '') -> dict[str, Any]:
    """One case's row; a failure is recorded in the row, not raised."""
    started, cpu = time.perf_counter(), time.thread_time()
    row: dict[str, Any] = dict.fromkeys(COLUMNS)
    row.update(input_columns(case, batch))
    row.update(worker=worker, hev_ems_version=__version__)
    try:
        if case.kind == 'online':
            row.update(_run_online(case, batch))
        else:
            row.update(_run_offline(case, batch))
    except HevEmsError as err:
        row.update(status='error', error=str(err), error_type=type(err).__name__)
    except Exception as err:  # noqa: BLE001 - a bug in one case must not end a long study:
        # it is recorded with its type and location, and the CLI reports it as a bug.
        where = traceback.extract_tb(err.__traceback__)[-1]
        row.update(status='error', error=f'{err} ({where.filename}:{where.lineno})',
                   error_type=f'{UNEXPECTED} {type(err).__name__}')
    row['wall_time_s'] = time.perf_counter() - started
    row['cpu_time_s'] = time.thread_time() - cpu
    return row


def input_columns(case: Case, batch: Batch) -> dict[str, Any]:
    """The columns that describe a case's inputs."""
    drive = dict(case.drive)
    cyc = batch.cycles.get(case.cycle)
    vehicle = batch.vehicles.get(case.vehicle)
    row: dict[str, Any] = {
        'case_index': case.index, 'case_id': case.case_id, 'kind': case.kind,
        'cycle': cyc[1] if cyc else '', 'cycle_name': cyc[0] if cyc else '',
        'cycle_hash': case.cycle, 'cycle_steps': len(cyc[3]) - 1 if cyc else None,
        'vehicle_base': 'bag' if 'bag' in drive else batch.vehicle_base,
        'vehicle_overrides': json.dumps(dict(case.overrides), sort_keys=True),
        'vehicle_hash': case.vehicle,
        'battery_capacity_j': vehicle['battery']['energy_capacity_j'] if vehicle else None,
        'eb_start_frac': case.window[0], 'eb_target_frac': case.window[1],
        'eb_min_frac': case.window[2], 'eb_max_frac': case.window[3], 'method': case.method,
        'method_options': json.dumps(dict(case.options), sort_keys=True),
        'supervisor_changes': json.dumps(dict(case.supervisor), sort_keys=True),
        'bag': drive.get('bag', ''),
    }
    overrides = dict(case.overrides)
    for key in batch.vary_keys:
        row[f'vehicle.{key}'] = overrides.get(key, dotted_value(vehicle, key) if vehicle else None)
    changes = dict(case.supervisor)
    for key in batch.supervisor_keys:
        row[f'supervisor.{key}'] = changes.get(key)
    return row


# --- offline ------------------------------------------------------------------------------
def check_options(method: str, options: Mapping[str, Any]) -> None:
    """Build a method's options once, so a bad value fails when the spec is read.

    Raises:
        ConfigError: an option value is invalid.
    """
    _solver(method, options)


def _solver(method: str, options: Mapping[str, Any]) -> Any:
    from hev_ems.algorithms.tblp import TblpOptions, ThresholdRule
    from hev_ems.backends import BackendName, make_backend
    from hev_ems.problems import DEFAULT_SLACK_PENALTY, MAX_SLACK_PENALTY, MIN_SLACK_PENALTY

    k_eps = float(options.get('k_eps', DEFAULT_SLACK_PENALTY))
    if not (math.isfinite(k_eps) and MIN_SLACK_PENALTY <= k_eps <= MAX_SLACK_PENALTY):
        # TB-LP's options check the same range; the relaxed LP and the MILP take it bare.
        raise ConfigError(f'k_eps = {k_eps!r} is outside [{MIN_SLACK_PENALTY:g}, '
                          f'{MAX_SLACK_PENALTY:g}]')
    try:
        if method == 'tblp':
            return (make_backend(BackendName(options.get('backend', 'fast'))),
                    TblpOptions(threshold_tol=float(options.get('threshold_tol', 1e-3)),
                                rule=ThresholdRule(options.get('threshold_rule', 'price')),
                                slack_penalty=k_eps))
        if method == 'relaxed':
            return make_backend(BackendName(options.get('backend', 'fast'))), k_eps
        if method == 'milp':
            from hev_ems.backends.highs import check_gap, check_time_limit

            time_limit_s = float(options.get('time_limit_s', 600.0))
            gap = float(options.get('gap', 1e-4))
            check_time_limit('time_limit_s', time_limit_s)  # named as the spec names them
            check_gap('gap', gap)
            return make_backend(BackendName.HIGHS, time_limit_s=time_limit_s,
                                mip_rel_gap=gap), k_eps
        if method == 'dp':
            from hev_ems.algorithms.dp import DEFAULT_GRID_POINTS, DpOptions

            return DpOptions(grid_points=int(options.get('grid_points', DEFAULT_GRID_POINTS)))
        from hev_ems.algorithms.ecms import DEFAULT_FACTOR, MODE_CHOICES, EcmsMode, EcmsOptions

        mode = options.get('mode', 'best')
        if mode not in MODE_CHOICES:
            raise ConfigError(f'mode = {mode!r} is not one of {", ".join(MODE_CHOICES)}')
        factor = float(options.get('factor', DEFAULT_FACTOR))
        return mode, EcmsOptions(mode=EcmsMode.ADAPTIVE if mode == 'adaptive'
                                 else EcmsMode.CONSTANT, factor=factor)
    except ValueError as err:
        raise ConfigError(str(err)) from err


def _maps(case: Case, batch: Batch) -> tuple[VehicleParams, Cycle, StepMaps]:
    vehicle = vehicle_from_dict(batch.vehicles[case.vehicle])
    name, _, dt, speed, gear, grade = batch.cycles[case.cycle]
    cycle = Cycle(name=name, time_step_s=dt, speed_m_s=np.asarray(speed),
                  gear=None if gear is None else np.asarray(gear), grade_rad=np.asarray(grade))
    key = (case.vehicle, case.cycle)
    maps = _maps_cache.get(key)
    if maps is None:
        maps = step_maps(vehicle, cycle)
        _maps_cache[key] = maps
        while len(_maps_cache) > _MAPS_CACHE_SIZE:
            _maps_cache.popitem(last=False)
    else:
        _maps_cache.move_to_end(key)
    return vehicle, cycle, maps


def _run_offline(case: Case, batch: Batch) -> dict[str, Any]:
    started = time.perf_counter()
    vehicle, cycle, maps = _maps(case, batch)
    check_drivable(maps)
    setup = time.perf_counter() - started
    cap = vehicle.battery.energy_capacity_j
    start, target, low, high = case.window
    bounds: dict[str, Any] = {'initial_energy_j': start * cap, 'target_energy_j': target * cap,
              'min_energy_j': low * cap, 'max_energy_j': high * cap}
    result = solve(case.method, dict(case.options), maps, cap, bounds)
    data = summary(result, vehicle, cycle)
    data.pop('cycle')
    data['segments'] = json.dumps(data['segments'])
    if data['plant_check'] is not None:  # the residuals as JSON text (one column)
        data['plant_check'] = json.dumps(data['plant_check'], sort_keys=True)
    data['setup_time_s'] = setup
    # Only an optimal, plant-checked result is a success; the rest keep their numbers for a
    # look, but the summary and the plots leave them out.
    if not result.has_solution:
        data['error'] = f'no solution ({result.status.value})'
    elif not result.ok:
        data['error'] = f'{result.status.value}: slack {result.slack_j:.6g} J'
    else:
        data['error'] = None
    return data


def solve(method: str, options: Mapping[str, Any], maps: StepMaps, capacity_j: float,
          bounds: dict[str, Any]) -> StrategyResult:
    """Solve one cycle with one method (the options of ``method_options``)."""
    from hev_ems.algorithms.reference import solve_milp, solve_relaxed
    from hev_ems.algorithms.tblp import tblp

    solver = _solver(method, options)
    if method == 'tblp':
        backend, opts = solver
        return tblp(maps, backend, options=opts, **bounds)
    if method == 'relaxed':
        backend, k_eps = solver
        return solve_relaxed(maps, backend, slack_penalty=k_eps, **bounds)
    if method == 'milp':
        backend, k_eps = solver
        return solve_milp(maps, backend, slack_penalty=k_eps, **bounds)
    if method == 'dp':
        from hev_ems.algorithms.dp import dp

        return dp(maps, options=solver, **bounds)
    from dataclasses import replace

    from hev_ems.algorithms.ecms import EcmsMode, EcmsOptions, best_constant_factor, ecms

    mode, opts = solver
    if mode != 'best':
        return ecms(maps, options=opts, capacity_j=capacity_j, **bounds)
    started = time.perf_counter()
    factor = best_constant_factor(maps, **bounds)
    result = ecms(maps, options=EcmsOptions(mode=EcmsMode.CONSTANT, factor=factor),
                  capacity_j=capacity_j, **bounds)
    return replace(result, solve_time_s=time.perf_counter() - started)


# --- online -------------------------------------------------------------------------------
def _run_online(case: Case, batch: Batch) -> dict[str, Any]:
    from hev_ems.online.closed_loop import DriveSetup, VirtualClock, drive
    from hev_ems.online.simulation import PreviewParams
    from hev_ems.online.supervisor import SupervisorParams
    from hev_ems.online.tuning import StepTimer

    started = time.perf_counter()
    settings = dict(case.drive)
    changes = dict(case.supervisor)
    if 'bag' in settings:
        setup = DriveSetup.from_metadata(batch.bags[settings['bag']], changes)
    else:
        vehicle, cycle, _ = _maps(case, batch)
        setup = DriveSetup(
            vehicle=vehicle, cycle=cycle, params=SupervisorParams().with_changes(**changes),
            initial_energy_frac=settings['start'],
            preview=PreviewParams(steps=settings['preview_steps'],
                                  noise=settings['preview_noise'], seed=settings['seed']))
    setup_time = time.perf_counter() - started
    timer = StepTimer()
    # The virtual clock: the budget never binds, so the drive is the same on any machine, at
    # any load and on any worker; the wall time per step is measured beside it.
    result = drive(setup, clock=VirtualClock(), progress=timer)
    cap = setup.vehicle.battery.energy_capacity_j
    lps = np.asarray(result.lp_solves, dtype=float)
    degraded = result.fallbacks > 0 or result.unmet_energy_j > SLACK_TOLERANCE_J
    return {
        'status': 'degraded' if degraded else 'ok', 'backend': setup.params.backend,
        'cycle_name': setup.cycle.name,
        'cycle_steps': setup.cycle.steps, 'battery_capacity_j': cap,
        'eb_start_frac': setup.initial_energy_frac, 'fuel_j': result.fuel_j,
        'fuel_g': fuel_mass_g(result.fuel_j, setup.vehicle),
        'eb_final_frac': result.final_energy_frac, 'steps': result.steps,
        'unmet_energy_j': result.unmet_energy_j, 'fallbacks': result.fallbacks,
        'deadline_misses': result.deadline_misses,
        'lp_solves_mean': float(np.mean(lps)) if lps.size else math.nan,
        'lp_solves': int(np.sum(lps)), 'distance_km': setup.cycle.distance_m / 1e3,
        'step_time_p50_s': timer.percentile_s(50.0), 'step_time_p99_s': timer.percentile_s(99.0),
        'solve_time_s': float(np.sum(timer.times_s)), 'setup_time_s': setup_time,
    }
