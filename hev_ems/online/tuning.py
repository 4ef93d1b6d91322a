"""Tuning sweep over a recorded drive: any supervisor parameters as axes, closed loop.

Each combination rebuilds the drive of a bag (its 'hev_ems' metadata) with some supervisor
parameters changed (``horizon_steps``, ``threshold_tol``, ``target_mode``, ... any field of
:class:`~hev_ems.online.supervisor.SupervisorParams`) and drives it closed loop on the study
engine (Dask, or inline). The supervisor runs on the virtual clock that replays use, so its
time budget never binds and a sweep gives the same fuel, battery and fallbacks on any machine,
at any load and for any number of workers; the wall time of each step is measured beside it
and reported (with the steps that took longer than the budget), but decides nothing.

The yardstick is the offline optimum of the same cycle and battery window (start = target =
the bag's initial fraction): the MILP (Eqs. 23-29) solved with HiGHS, or offline TB-LP when the
MILP stops at its time limit. The gap is reported raw and with the final battery difference
valued at the battery-energy price of offline TB-LP (``thresholds[0]`` of the price rule, J of
fuel per J of battery), which removes the part of the gap that is only energy left in (or
taken from) the battery.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from hev_ems.algorithms.reference import solve_milp
from hev_ems.algorithms.tblp import tblp
from hev_ems.backends.fast import FastBackend
from hev_ems.backends.highs import HighsBackend
from hev_ems.errors import ConfigError
from hev_ems.online.closed_loop import DriveSetup, VirtualClock, drive
from hev_ems.online.supervisor import SupervisorParams, parameter_from_text
from hev_ems.powertrain.model import step_maps
from hev_ems.report import fuel_mass_g
from hev_ems.results import energy_price, fuel_at_target_j
from hev_ems.solution import SolveStatus

DEFAULT_MILP_TIME_LIMIT_S = 120.0

Axes = Mapping[str, Sequence[Any]]
"""Supervisor parameter name -> the values to sweep (the grid is their product, in order)."""


@dataclass(frozen=True, kw_only=True, slots=True)
class CaseResult:
    """One combination of the sweep, driven closed loop on the virtual clock.

    Attributes:
        params: the swept parameters and their values, in axis order.
        horizon_steps: H of the drive [-] (swept or the bag's).
        preview_steps: preview length the bag's bus publishes [-] (H beyond it sees no more).
        steps: control steps answered [-].
        fuel_j: fuel energy of the drive [J].
        fuel_g: fuel mass of the drive [g].
        final_energy_j: battery energy at the end [J].
        final_energy_frac: the same as a fraction of the capacity [-].
        fallbacks: steps whose setpoints came from a fallback [-].
        lp_solves_mean: LPs per step, mean [-].
        step_time_p50_s: median wall time per control step, measured [s].
        step_time_p99_s: 99th percentile of the same [s].
        over_budget_steps: steps whose measured wall time exceeded the time budget [-] (on
            this machine at its load; the drive itself does not depend on it).
        wall_time_s: wall time of the drive [s].
    """

    params: tuple[tuple[str, Any], ...]
    horizon_steps: int
    preview_steps: int
    steps: int
    fuel_j: float
    fuel_g: float
    final_energy_j: float
    final_energy_frac: float
    fallbacks: int
    lp_solves_mean: float
    step_time_p50_s: float
    step_time_p99_s: float
    over_budget_steps: int
    wall_time_s: float

    def value(self, name: str) -> Any:
        """The value of a swept parameter."""
        return dict(self.params)[name]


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


class StepTimer:
    """Measures the wall time of each closed-loop step (a ``drive`` progress callback)."""

    def __init__(self) -> None:
        self.times_s: list[float] = []
        self._last = time.perf_counter()

    def __call__(self, done: int, total: int) -> None:
        """One more step done."""
        now = time.perf_counter()
        self.times_s.append(now - self._last)
        self._last = now

    def percentile_s(self, q: float) -> float:
        """A percentile of the step times [s] (nan without steps)."""
        return float(np.percentile(self.times_s, q)) if self.times_s else math.nan


def parse_axis(text: str) -> tuple[str, list[Any]]:
    """``NAME=V1,V2,...`` as (name, values), each value of the parameter's type.

    Raises:
        ConfigError: not of that form, an unknown parameter, or a value of the wrong type.
    """
    name, sep, values = text.partition('=')
    name = name.strip()
    if not sep or not name or not values.strip():
        raise ConfigError(f'--axis {text!r} must be NAME=V1,V2,... (e.g. horizon_steps=60,120)')
    known = sorted(f.name for f in fields(SupervisorParams))
    if name not in known:
        raise ConfigError(f'--axis {name}: not a parameter of the supervisor algorithm '
                          f"(SupervisorParams; the node's own autostart and vehicle_config are "
                          f"not swept: a drive runs the bag's vehicle); known: {', '.join(known)}")
    out: list[Any] = []
    for part in (v.strip() for v in values.split(',')):
        try:
            out.append(parameter_from_text(name, part))
        except ConfigError as err:
            raise ConfigError(f'--axis {name}: {err}') from err
    return name, out


def combinations(axes: Axes) -> list[dict[str, Any]]:
    """Every combination of the axes, the first axis slowest."""
    return [dict(zip(axes, combo, strict=True)) for combo in itertools.product(*axes.values())]


def case_setup(meta: Mapping[str, str], changes: Mapping[str, Any]) -> DriveSetup:
    """The bag's drive with the swept parameters changed.

    Raises:
        ConfigError: the metadata is incomplete or a value is out of range.
    """
    return DriveSetup.from_metadata(meta, dict(changes))


def run_case(meta: Mapping[str, str], changes: Mapping[str, Any]) -> CaseResult:
    """Drive one combination closed loop on the virtual clock (runs on a worker)."""
    setup = case_setup(meta, changes)
    timer = StepTimer()
    started = time.perf_counter()
    result = drive(setup, clock=VirtualClock(), progress=timer)
    wall = time.perf_counter() - started
    lps = np.asarray(result.lp_solves, dtype=float)
    budget = setup.params.time_budget_s
    return CaseResult(
        params=tuple(changes.items()), horizon_steps=setup.params.horizon_steps,
        preview_steps=setup.preview.steps, steps=len(result.solve_times_s),
        fuel_j=result.fuel_j, fuel_g=fuel_mass_g(result.fuel_j, setup.vehicle),
        final_energy_j=result.final_energy_j, final_energy_frac=result.final_energy_frac,
        fallbacks=result.fallbacks,
        lp_solves_mean=float(np.mean(lps)) if lps.size else math.nan,
        step_time_p50_s=timer.percentile_s(50.0), step_time_p99_s=timer.percentile_s(99.0),
        over_budget_steps=sum(t > budget for t in timer.times_s), wall_time_s=wall,
    )


def _run_item(item: tuple[int, Mapping[str, str], dict[str, Any]]) -> tuple[int, CaseResult]:
    index, meta, changes = item
    return index, run_case(meta, changes)


def check_grid(meta: Mapping[str, str], axes: Axes) -> list[str]:
    """Validate the grid up front (before any drive); warnings about the preview.

    Returns:
        One warning per horizon longer than the bag's preview: the supervisor never sees
        more than the preview, so such rows repeat the preview-length drive under another
        label.

    Raises:
        ConfigError: an axis is empty or lists a value twice, the metadata is invalid or a
            value is outside the supervisor's range.
    """
    if not axes:
        raise ConfigError('the sweep needs at least one axis')
    for name, values in axes.items():
        if not values:
            raise ConfigError(f'the sweep needs at least one value of {name}, got []')
        if len(set(map(repr, values))) != len(values):
            raise ConfigError(f'{name} lists a value twice: {list(values)}')
        if name == 'horizon_steps':
            for h in values:
                if int(h) != h:
                    raise ConfigError(f'horizon_steps = {h!r} is not an integer')
    warnings = []
    if len(axes.get('time_budget_s', ())) > 1:
        warnings.append('time_budget_s does not change a drive here: the sweep runs on the '
                        "virtual clock, where the budget never binds (each step's wall time "
                        'is reported beside it: p50 ms, p99 ms, >budget)')
    for changes in combinations(axes):
        setup = case_setup(meta, changes)
        h, preview = setup.params.horizon_steps, setup.preview.steps
        note = (f"horizon_steps = {h} is longer than the bag's preview ({preview} steps): the "
                f'supervisor sees at most {preview} steps, so that row repeats the '
                f'{preview}-step drive')
        if h > preview and note not in warnings:
            warnings.append(note)
    return warnings


def sweep(
    meta: Mapping[str, str],
    axes: Axes,
    *,
    engine: Any = None,
    on_done: Callable[[CaseResult], None] | None = None,
) -> list[CaseResult]:
    """Drive every combination of the axes; results in grid order.

    Args:
        meta: the bag's 'hev_ems' metadata.
        axes: supervisor parameter -> values (see :func:`combinations`).
        engine: a :class:`hev_ems.study.engine.EngineOptions` (default: inline, this process).
        on_done: called with each result as it finishes (progress), in any order.

    Raises:
        ConfigError: the metadata or a grid value is invalid.
    """
    from hev_ems.study.engine import Engine, EngineOptions

    check_grid(meta, axes)  # fail here, not on a worker
    grid = combinations(axes)
    plain = dict(meta)
    results: dict[int, CaseResult] = {}
    with Engine(engine or EngineOptions(scheduler='inline')) as eng:
        items = [(i, plain, changes) for i, changes in enumerate(grid)]
        for index, result in eng.imap_unordered(_run_item, items):
            results[index] = result
            if on_done is not None:
                on_done(result)
    return [results[i] for i in range(len(grid))]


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


def best_case(cases: Sequence[CaseResult],
              offline: Offline) -> tuple[CaseResult | None, int, bool]:
    """The setting with the lowest gap*, among those that kept every deadline.

    A setting with fallbacks or steps over the budget is no candidate while another kept them
    all; among equal gaps* (1e-9 points) the first in the sweep's order.

    Returns:
        (the case, how many other settings are as good, whether it kept every deadline); no case
        for an empty sweep.
    """
    scored = [(gaps_pct(c, offline)[1], c) for c in cases]
    scored = [(g, c) for g, c in scored if math.isfinite(g)]
    if not scored:
        return None, 0, False
    kept = [(g, c) for g, c in scored if c.fallbacks == 0 and c.over_budget_steps == 0]
    pool = kept or scored
    gap, case = min(pool, key=lambda item: item[0])
    alike = sum(1 for g, c in pool if c is not case and abs(g - gap) <= 1e-9)
    return case, alike, bool(kept)


def table(cases: Sequence[CaseResult], offline: Offline) -> str:
    """The sweep as a text table (one column per swept parameter)."""
    names = [name for name, _ in cases[0].params] if cases else []
    width = {n: max(len(n), *(len(_fmt(c.value(n))) for c in cases)) for n in names}
    head = ' '.join(f'{n:>{width[n]}}' for n in names) + (
        f' {"fuel g":>8} {"gap %":>7} {"gap* %":>7} {"final":>7} {"p50 ms":>7} '
        f'{"p99 ms":>7} {">budget":>7} {"fallb.":>6} {"LP/step":>7}')
    lines = [head, '-' * len(head)]
    for c in cases:
        raw, corrected = gaps_pct(c, offline)
        lines.append(
            ' '.join(f'{_fmt(c.value(n)):>{width[n]}}' for n in names)
            + f' {c.fuel_g:>8.1f} {raw:>+7.2f} {corrected:>+7.2f} {c.final_energy_frac:>7.4f} '
            f'{1e3 * c.step_time_p50_s:>7.2f} {1e3 * c.step_time_p99_s:>7.2f} '
            f'{c.over_budget_steps:>7d} {c.fallbacks:>6d} {c.lp_solves_mean:>7.1f}')
    ref = (f'offline optimum: {offline.method.upper()} {offline.fuel_g:.1f} g (MILP '
           f'{offline.milp_status}, gap {100 * offline.milp_gap:.3f} %, '
           f'{offline.milp_time_s:.1f} s); battery-energy price {offline.price:.4g} J/J')
    best, alike, kept = best_case(cases, offline)
    if best is not None:
        setting = ', '.join(f'{n} {_fmt(best.value(n))}' for n in names) or 'the only setting'
        lines += ['', f'best: {setting}: gap* {gaps_pct(best, offline)[1]:+.2f} %, final '
                  f'{best.final_energy_frac:.4f}'
                  + (f' ({alike} more as good)' if alike else '')
                  + ('' if kept else '; no setting kept every deadline (fallbacks or steps '
                     'over the budget in each)')]
    lines += ['', ref, 'gap* values the final battery difference at that price; p50/p99: '
              'measured wall time per step (the drive runs on the virtual clock)']
    if offline.note:
        lines.append(f'note: {offline.note}')
    return '\n'.join(lines)


def _fmt(value: Any) -> str:
    return f'{value:g}' if isinstance(value, float) else str(value)


def gap_series(cases: Sequence[CaseResult], offline: Offline
               ) -> tuple[str, dict[str, tuple[list[float], list[float]]]]:
    """Corrected gap [%] against horizon (or the first numeric axis), per other combination.

    One series per combination of the other axes (e.g. per target mode).

    Returns:
        (the x axis's name, label -> (x values, gaps)); no series without a numeric axis.
    """
    if not cases:
        return '', {}
    names = [n for n, _ in cases[0].params]
    numeric = [n for n in names if all(isinstance(c.value(n), (int, float)) for c in cases)]
    if not numeric:
        return '', {}
    x = 'horizon_steps' if 'horizon_steps' in numeric else numeric[0]
    varied = [n for n in names if len({repr(c.value(n)) for c in cases}) > 1]  # label by these
    series: dict[str, tuple[list[float], list[float]]] = {}
    for c in cases:
        label = ', '.join(f'{n} {_fmt(c.value(n))}' for n in varied if n != x) or \
            'gap* (final battery priced)'
        xs, ys = series.setdefault(label, ([], []))
        xs.append(float(c.value(x)))
        ys.append(gaps_pct(c, offline)[1])
    return x, series


def report(cases: Sequence[CaseResult], offline: Offline) -> dict[str, Any]:
    """The sweep as JSON-serialisable data (non-finite numbers as None)."""
    rows = []
    for c in cases:
        raw, corrected = gaps_pct(c, offline)
        row = {**asdict(c), 'gap_pct': raw, 'gap_corrected_pct': corrected}
        row['params'] = dict(c.params)
        rows.append(_finite(row))
    best, alike, kept = best_case(cases, offline)
    chosen = None if best is None else {'params': dict(best.params), 'as_good': alike,
                                        'kept_every_deadline': kept,
                                        'index': list(cases).index(best)}
    return {'offline': _finite(asdict(offline)), 'cases': rows, 'best': chosen}


def _finite(row: dict[str, Any]) -> dict[str, Any]:
    return {k: None if isinstance(v, float) and not math.isfinite(v) else v
            for k, v in row.items()}
