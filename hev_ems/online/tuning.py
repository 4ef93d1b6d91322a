"""Tuning sweep over a recorded drive: horizon x threshold tolerance, closed loop (pure core).

Each combination rebuilds the drive of a bag (its 'hev_ems' metadata) with two supervisor
parameters changed, ``horizon_steps`` and ``threshold_tol``, and drives it closed loop in process
with the real clock, so solve times and deadline misses are measured on this machine. The
combinations run in parallel worker processes. The yardstick is the offline optimum of the same
cycle and battery window (start = target = the bag's initial fraction): the MILP (Eqs. 23-29)
solved with HiGHS, or offline TB-LP when the MILP stops at its time limit. The gap is reported
raw and with the final battery difference valued at the battery-energy price of offline TB-LP
(``thresholds[0]`` of the price rule, J of fuel per J of battery), which removes the part of the
gap that is only energy left in (or taken from) the battery.
"""

from __future__ import annotations

import concurrent.futures
import math
import multiprocessing
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from hev_ems.algorithms.reference import solve_milp
from hev_ems.algorithms.tblp import tblp
from hev_ems.backends.fast import FastBackend
from hev_ems.backends.highs import HighsBackend
from hev_ems.errors import ConfigError
from hev_ems.online.closed_loop import DriveSetup, drive
from hev_ems.powertrain.model import step_maps
from hev_ems.report import fuel_mass_g
from hev_ems.results import energy_price, fuel_at_target_j
from hev_ems.solution import SolveStatus

DEFAULT_MILP_TIME_LIMIT_S = 120.0


@dataclass(frozen=True, kw_only=True, slots=True)
class CaseResult:
    """One combination of the sweep, driven closed loop.

    Attributes:
        horizon_steps: H [-].
        threshold_tol: TB-LP bisection tolerance [-].
        steps: control steps answered [-].
        fuel_j: fuel energy of the drive [J].
        fuel_g: fuel mass of the drive [g].
        final_energy_j: battery energy at the end [J].
        final_energy_frac: the same as a fraction of the capacity [-].
        solve_time_p50_s: median solve time per step [s].
        solve_time_p99_s: 99th percentile of the solve time per step [s].
        deadline_misses: steps whose solve overran the budget [-].
        fallbacks: steps whose setpoints came from a fallback [-].
        lp_solves_mean: LPs per step, mean [-].
        wall_time_s: wall time of the drive [s].
    """

    horizon_steps: int
    threshold_tol: float
    steps: int
    fuel_j: float
    fuel_g: float
    final_energy_j: float
    final_energy_frac: float
    solve_time_p50_s: float
    solve_time_p99_s: float
    deadline_misses: int
    fallbacks: int
    lp_solves_mean: float
    wall_time_s: float


@dataclass(frozen=True, kw_only=True, slots=True)
class Offline:
    """The offline optimum the sweep is measured against.

    Attributes:
        method: 'milp', or 'tblp' when the MILP did not finish.
        fuel_j: its fuel energy [J].
        fuel_g: its fuel mass [g].
        initial_energy_j: start = target battery energy [J].
        price: battery-energy price of offline TB-LP [J fuel / J battery].
        tblp_fuel_j: fuel energy of offline TB-LP [J].
        milp_status: the MILP's status.
        milp_gap: the MILP's relative gap [-].
        milp_time_s: the MILP's wall time [s].
        note: why the MILP was not used ('' when it was).
    """

    method: str
    fuel_j: float
    fuel_g: float
    initial_energy_j: float
    price: float
    tblp_fuel_j: float
    milp_status: str
    milp_gap: float
    milp_time_s: float
    note: str = ''


def case_setup(meta: Mapping[str, str], horizon_steps: int, threshold_tol: float) -> DriveSetup:
    """The bag's drive with the two swept parameters changed.

    Raises:
        ConfigError: the metadata is incomplete or a value is out of range.
    """
    return DriveSetup.from_metadata(meta, {'horizon_steps': int(horizon_steps),
                                           'threshold_tol': float(threshold_tol)})


def run_case(meta: Mapping[str, str], horizon_steps: int, threshold_tol: float) -> CaseResult:
    """Drive one combination closed loop with the real clock (runs in a worker process)."""
    setup = case_setup(meta, horizon_steps, threshold_tol)
    started = time.perf_counter()
    result = drive(setup)
    wall = time.perf_counter() - started
    lps = np.asarray(result.lp_solves, dtype=float)
    return CaseResult(
        horizon_steps=int(horizon_steps), threshold_tol=float(threshold_tol),
        steps=len(result.solve_times_s), fuel_j=result.fuel_j,
        fuel_g=fuel_mass_g(result.fuel_j, setup.vehicle), final_energy_j=result.final_energy_j,
        final_energy_frac=result.final_energy_frac,
        solve_time_p50_s=result.percentile_s(50.0), solve_time_p99_s=result.percentile_s(99.0),
        deadline_misses=result.deadline_misses, fallbacks=result.fallbacks,
        lp_solves_mean=float(np.mean(lps)) if lps.size else math.nan, wall_time_s=wall,
    )


def check_grid(meta: Mapping[str, str], horizons: Sequence[int],
               tolerances: Sequence[float]) -> None:
    """Validate the grid up front, so a bad value fails before any drive starts.

    Raises:
        ConfigError: a list is empty, the metadata is invalid or a value is outside the
            supervisor's range.
    """
    if not horizons or not tolerances:
        raise ConfigError(f'the sweep needs at least one horizon and one tolerance, got '
                          f'horizons {list(horizons)} and tolerances {list(tolerances)}')
    for h in horizons:
        if int(h) != h:
            raise ConfigError(f'horizon_steps = {h!r} is not an integer')
    for h in horizons:
        for t in tolerances:
            case_setup(meta, int(h), float(t))


def sweep(
    meta: Mapping[str, str],
    horizons: Sequence[int],
    tolerances: Sequence[float],
    *,
    jobs: int | None = None,
    on_done: Callable[[CaseResult], None] | None = None,
) -> list[CaseResult]:
    """Drive every (horizon, tolerance) combination; results in grid order.

    Args:
        meta: the bag's 'hev_ems' metadata.
        horizons: H values [-].
        tolerances: threshold tolerances [-].
        jobs: worker processes (default min(cpu count, combinations)); 1 runs in this process.
        on_done: called with each result as it finishes (progress).

    Raises:
        ConfigError: the metadata or a grid value is invalid.
    """
    check_grid(meta, horizons, tolerances)  # fail here, not in a worker
    grid = [(int(h), float(t)) for h in horizons for t in tolerances]
    workers = min(os.cpu_count() or 1, len(grid)) if jobs is None else jobs
    if workers < 1:
        raise ConfigError(f'jobs = {jobs!r} must be at least 1')
    plain = dict(meta)
    results: dict[tuple[int, float], CaseResult] = {}
    if workers == 1:
        for h, t in grid:
            results[(h, t)] = run_case(plain, h, t)
            if on_done is not None:
                on_done(results[(h, t)])
    else:
        # spawn: workers must not inherit HiGHS's thread pool or a half-held lock from a fork.
        context = multiprocessing.get_context('spawn')
        with concurrent.futures.ProcessPoolExecutor(max_workers=workers,
                                                    mp_context=context) as pool:
            futures = {pool.submit(run_case, plain, h, t): (h, t) for h, t in grid}
            for future in concurrent.futures.as_completed(futures):
                results[futures[future]] = future.result()
                if on_done is not None:
                    on_done(results[futures[future]])
    return [results[key] for key in grid]


def offline_optimum(setup: DriveSetup,
                    milp_time_limit_s: float = DEFAULT_MILP_TIME_LIMIT_S) -> Offline:
    """The MILP optimum of the bag's cycle and battery window (offline TB-LP if it times out).

    The window is the supervisor's [min_energy_frac, max_energy_frac]; start and target are
    the bag's initial fraction (charge-sustaining over the whole cycle).
    """
    cap = setup.vehicle.battery.energy_capacity_j
    p = setup.params
    e0 = setup.initial_energy_frac * cap
    low, high = p.min_energy_frac * cap, p.max_energy_frac * cap
    maps = step_maps(setup.vehicle, setup.cycle)
    offline = tblp(maps, FastBackend(), initial_energy_j=e0, target_energy_j=e0,
                   min_energy_j=low, max_energy_j=high)
    price = energy_price(offline.thresholds)
    started = time.perf_counter()
    milp = solve_milp(maps, HighsBackend(time_limit_s=milp_time_limit_s), initial_energy_j=e0,
                      target_energy_j=e0, min_energy_j=low, max_energy_j=high)
    milp_time = time.perf_counter() - started
    if milp.status is SolveStatus.OPTIMAL and milp.has_solution:
        method, fuel, note = 'milp', milp.fuel_j, ''
    else:
        method, fuel = 'tblp', offline.fuel_j
        note = (f'the MILP stopped with status {milp.status.value} after {milp_time:.1f} s '
                f'(time limit {milp_time_limit_s:g} s); offline TB-LP is the reference')
    return Offline(method=method, fuel_j=fuel, fuel_g=fuel_mass_g(fuel, setup.vehicle),
                   initial_energy_j=e0, price=price, tblp_fuel_j=offline.fuel_j,
                   milp_status=milp.status.value, milp_gap=milp.mip_gap, milp_time_s=milp_time,
                   note=note)


def gaps_pct(case: CaseResult, offline: Offline) -> tuple[float, float]:
    """Fuel above the offline optimum [%]: raw, and with the final battery difference priced.

    The corrected fuel is F + price (E_0 - E_N): energy left in the battery is worth the fuel
    the offline optimum would have spent on it.
    """
    raw = (case.fuel_j / offline.fuel_j - 1.0) * 100.0
    corrected = fuel_at_target_j(case.fuel_j, case.final_energy_j, offline.initial_energy_j,
                                 offline.price)
    return raw, (corrected / offline.fuel_j - 1.0) * 100.0


def table(cases: Sequence[CaseResult], offline: Offline) -> str:
    """The sweep as a text table."""
    head = (f'{"horizon":>7} {"tol":>7} {"fuel g":>8} {"gap %":>7} {"gap* %":>7} '
            f'{"final":>7} {"p50 ms":>7} {"p99 ms":>7} {"misses":>6} {"fallb.":>6} '
            f'{"LP/step":>7}')
    lines = [head, '-' * len(head)]
    for c in cases:
        raw, corrected = gaps_pct(c, offline)
        lines.append(
            f'{c.horizon_steps:>7d} {c.threshold_tol:>7.0e} {c.fuel_g:>8.1f} {raw:>+7.2f} '
            f'{corrected:>+7.2f} {c.final_energy_frac:>7.4f} {1e3 * c.solve_time_p50_s:>7.2f} '
            f'{1e3 * c.solve_time_p99_s:>7.2f} {c.deadline_misses:>6d} {c.fallbacks:>6d} '
            f'{c.lp_solves_mean:>7.1f}')
    ref = (f'offline optimum: {offline.method.upper()} {offline.fuel_g:.1f} g (MILP '
           f'{offline.milp_status}, gap {100 * offline.milp_gap:.3f} %, '
           f'{offline.milp_time_s:.1f} s); battery-energy price {offline.price:.4g} J/J')
    lines += ['', ref, 'gap* values the final battery difference at that price']
    if offline.note:
        lines.append(f'note: {offline.note}')
    return '\n'.join(lines)


def grid_arrays(cases: Sequence[CaseResult], offline: Offline, horizons: Sequence[int],
                tolerances: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Corrected gap [%] and p99 solve time [ms], shape (len(horizons), len(tolerances))."""
    gap = np.full((len(horizons), len(tolerances)), math.nan)
    p99 = np.full_like(gap, math.nan)
    index = {(int(h), float(t)): (i, j) for i, h in enumerate(horizons)
             for j, t in enumerate(tolerances)}
    for c in cases:
        i, j = index[(c.horizon_steps, c.threshold_tol)]
        gap[i, j] = gaps_pct(c, offline)[1]
        p99[i, j] = 1e3 * c.solve_time_p99_s
    return gap, p99


def report(cases: Sequence[CaseResult], offline: Offline) -> dict[str, Any]:
    """The sweep as JSON-serialisable data (non-finite numbers as None)."""
    rows = []
    for c in cases:
        raw, corrected = gaps_pct(c, offline)
        rows.append(_finite({**asdict(c), 'gap_pct': raw, 'gap_corrected_pct': corrected}))
    return {'offline': _finite(asdict(offline)), 'cases': rows}


def _finite(row: dict[str, Any]) -> dict[str, Any]:
    return {k: None if isinstance(v, float) and not math.isfinite(v) else v
            for k, v in row.items()}
