"""Offline benchmark: TB-LP on the NEDC with the fast and the HiGHS backend, and the MILP.

Run as ``.venv/bin/python bench/offline.py [--repeat N] [--quick] [--json FILE]``.

Measured side by side in one run (the runs of different methods alternate, so that a busy
machine slows them alike), medians over the repeats:

* TB-LP on the whole NEDC, lower bound inactive (E_b,min = 0) and active (E_b,min = 0.4),
  with the fast backend, fresh (new backend and empty candidate cache: every table is built)
  and warm (the backend of an earlier run), and with HiGHS (a new backend per run);
* a battery-target scan of 21 targets, Delta E_b from -0.2 to +0.2 of the capacity around 0.5,
  one fresh backend for the whole scan, as ``hev-ems scan`` runs it;
* the MILP (HiGHS, hull form, MIP gap 1e-4) once per case, for TB-LP's fuel gap to it.

The goals of issues 2 and 5 and the paper's figures are printed next to the measurements.
Nothing here fails on a time: this prints, it does not judge.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hev_ems import stepopt
from hev_ems.algorithms.reference import solve_milp
from hev_ems.algorithms.tblp import tblp
from hev_ems.backends.fast import FastBackend
from hev_ems.backends.highs import HighsBackend
from hev_ems.platform_info import cpu_model  # noqa: E402
from hev_ems.powertrain.config import PAPER_VEHICLE_FILE, default_config_path, load_vehicle
from hev_ems.powertrain.cycles import nedc
from hev_ems.powertrain.model import StepMaps, step_maps
from hev_ems.report import fuel_mass_g
from hev_ems.results import StrategyResult

CASES = {'inactive': 0.0, 'active': 0.4}
"""E_b,min per case, as a fraction of the capacity (E_b,0 = E_b,target = 0.5, E_b,max = 1)."""

SCAN_DELTAS = tuple(round(-0.2 + 0.02 * i, 4) for i in range(21))
"""Delta E_b = target - start of the scan, fractions of the capacity."""

PAPER = {
    'inactive': {'tblp_s': 6.49, 'milp_s': 430.89, 'fuel_diff_pct': 0.23},
    'active': {'tblp_s': 53.95, 'milp_s': 3237.80, 'fuel_diff_pct': 0.33},
    'scan': {'tblp_s': 297.0},
}
"""The paper's Tables 1 and 2 and its scan time (their vehicle, YALMIP + CPLEX, i7-6700HQ)."""

GOALS = {
    'inactive': '<= 50 ms, >= 20x; <= 2 s',
    'active': '<= 200 ms; <= 5 s',
    'scan': '<= 2 s; <= 30 s',
    'fuel': '<= +0.5 %; <= 60 s',
}
"""Goals: issue 5 for the fast backend, issue 2 for TB-LP with HiGHS and for the MILP."""


def machine() -> dict[str, Any]:
    """CPU model, cores and versions."""
    cpu = cpu_model()
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count() or 0
    return {
        'cpu': cpu,
        'cores': os.cpu_count(),
        'usable_cores': usable,
        'python': platform.python_version(),
        'numpy': np.__version__,
        'highspy': importlib.metadata.version('highspy'),
    }


def timed(run: Callable[[], Any]) -> tuple[float, Any]:
    started = time.perf_counter()
    out = run()
    return time.perf_counter() - started, out


def bounds(cap: float, min_frac: float, target_frac: float = 0.5) -> dict[str, Any]:
    return {
        'initial_energy_j': 0.5 * cap,
        'target_energy_j': target_frac * cap,
        'min_energy_j': min_frac * cap,
        'max_energy_j': cap,
    }


def fresh_fast() -> FastBackend:
    """A new fast backend with nothing cached: the tables are built inside the timing."""
    stepopt.clear_cache()
    return FastBackend()


def scan(maps: StepMaps, cap: float, backend: Any) -> list[StrategyResult]:
    return [tblp(maps, backend, **bounds(cap, 0.0, 0.5 + d)) for d in SCAN_DELTAS]


def rel_diff(a: float, b: float) -> float:
    return abs(a - b) / max(abs(b), 1e-300)


def bench_case(
    maps: StepMaps, cap: float, min_frac: float, repeat: int, highs_repeat: int
) -> dict[str, Any]:
    b = bounds(cap, min_frac)
    warm = FastBackend()
    tblp(maps, warm, **b)
    fresh, hot, hi = [], [], []
    res_fast = res_highs = None
    for k in range(repeat):  # alternate the methods so that load on the machine hits all
        backend = fresh_fast()
        t, res_fast = timed(lambda: tblp(maps, backend, **b))  # noqa: B023
        fresh.append(t)
        hot.append(timed(lambda: tblp(maps, warm, **b))[0])
        if k < highs_repeat:
            t, res_highs = timed(lambda: tblp(maps, HighsBackend(), **b))
            hi.append(t)
    assert res_fast is not None
    out: dict[str, Any] = {
        'fast_fresh_s': fresh,
        'fast_warm_s': hot,
        'highs_s': hi,
        'fast_objective_j': res_fast.objective_j,
        'fast_fuel_j': res_fast.fuel_j,
        'fast_status': res_fast.status.value,
        'fast_lp_solves': res_fast.lp_solves,
        'segments': len(res_fast.segments),
    }
    if res_highs is not None:
        out['highs_objective_j'] = res_highs.objective_j
        out['highs_fuel_j'] = res_highs.fuel_j
        out['objective_rel_diff'] = rel_diff(res_fast.objective_j, res_highs.objective_j)
    return out


def bench_scan(maps: StepMaps, cap: float, repeat: int, with_highs: bool) -> dict[str, Any]:
    fast_s, highs_s = [], []
    fast_res = highs_res = None
    for k in range(repeat):
        backend = fresh_fast()  # one fresh backend for the whole scan
        t, fast_res = timed(lambda: scan(maps, cap, backend))  # noqa: B023
        fast_s.append(t)
        if with_highs and k == 0:
            t, highs_res = timed(lambda: scan(maps, cap, HighsBackend()))
            highs_s.append(t)
    assert fast_res is not None
    out: dict[str, Any] = {
        'fast_s': fast_s,
        'highs_s': highs_s,
        'deltas': list(SCAN_DELTAS),
        'fast_objective_j': [r.objective_j for r in fast_res],
        'fast_ok': all(r.ok for r in fast_res),
    }
    if highs_res is not None:
        out['highs_objective_j'] = [r.objective_j for r in highs_res]
        out['objective_max_rel_diff'] = max(
            rel_diff(f.objective_j, h.objective_j)
            for f, h in zip(fast_res, highs_res, strict=True)
        )
    return out


def bench_milp(maps: StepMaps, cap: float, min_frac: float, time_limit_s: float) -> dict[str, Any]:
    backend = HighsBackend(time_limit_s=time_limit_s, mip_rel_gap=1e-4)
    t, res = timed(lambda: solve_milp(maps, backend, **bounds(cap, min_frac)))
    # the same MILP in its own rows (the split form), side by side
    t_rows, rows = timed(lambda: solve_milp(maps, backend, projected=False,
                                            **bounds(cap, min_frac)))
    return {
        'time_s': t,
        'status': res.status.value,
        'objective_j': res.objective_j,
        'fuel_j': res.fuel_j,
        'mip_gap': res.mip_gap,
        'rows_time_s': t_rows,
        'rows_status': rows.status.value,
        'rows_objective_j': rows.objective_j,
        'rows_fuel_j': rows.fuel_j,
        'rows_mip_gap': rows.mip_gap,
    }


def median(values: list[float]) -> float:
    return statistics.median(values) if values else math.nan


def fmt_time(seconds: float) -> str:
    if not math.isfinite(seconds):
        return '-'
    return f'{seconds * 1e3:.1f} ms' if seconds < 1.0 else f'{seconds:.2f} s'


def fmt_ratio(num: float, den: float) -> str:
    return f'{num / den:.0f}x' if math.isfinite(num) and math.isfinite(den) and den > 0 else '-'


def _table(head: list[str], rows: list[list[str]], first: int = 22, width: int = 12) -> None:
    def line(cells: list[str]) -> str:
        body = ''.join(f'{cell:>{width}}' for cell in cells[1:-1])
        return f'{cells[0]:<{first}}{body}  {cells[-1]}'

    print(line(head))
    print('-' * len(line(head)))
    for row in rows:
        print(line(row))


def print_report(report: dict[str, Any], grams: Callable[[float], float]) -> None:
    m = report['machine']
    print(f'Machine: {m["cpu"]}, {m["cores"]} cores ({m["usable_cores"]} usable)')
    print(f'Python {m["python"]}, numpy {m["numpy"]}, highspy {m["highspy"]}')
    once = 'quick: no HiGHS scan, no MILP' if report['quick'] else 'HiGHS scan and MILP: once'
    print(
        f'NEDC, {report["steps"]} steps; medians over {report["repeat"]} repeats '
        f'(HiGHS TB-LP: {report["highs_repeat"]}; {once}), side by side'
    )
    print('fast fresh: new backend, empty candidate cache (all tables built inside the timing);')
    print('fast warm: the backend of an earlier run; HiGHS: a new backend per run;')
    print('scan: one fresh backend for all 21 targets.')
    print()
    rows = []
    for name in CASES:
        c = report['cases'][name]
        fresh, warm, hi = median(c['fast_fresh_s']), median(c['fast_warm_s']), median(c['highs_s'])
        rows.append(
            [
                f'lower bound {name}',
                fmt_time(fresh),
                fmt_time(warm),
                fmt_time(hi),
                fmt_ratio(hi, fresh),
                fmt_time(PAPER[name]['tblp_s']),
                GOALS[name],
            ]
        )
    s = report['scan']
    fast, hi = median(s['fast_s']), median(s['highs_s'])
    rows.append(
        [
            'scan, 21 targets',
            fmt_time(fast),
            '-',
            fmt_time(hi),
            fmt_ratio(hi, fast),
            fmt_time(PAPER['scan']['tblp_s']),
            GOALS['scan'],
        ]
    )
    _table(
        [
            'TB-LP time',
            'fast fresh',
            'fast warm',
            'HiGHS',
            'HiGHS/fast',
            'paper',
            'goal (fast; HiGHS)',
        ],
        rows,
    )
    print()
    rows = []
    for name in CASES:
        c = report['cases'][name]
        milp = report['milp'].get(name)
        diff, milp_g, milp_t = '-', '-', '-'
        if milp is not None:
            # the reference: the better plan of the MILP's two forms (each stops within 1e-4)
            better_rows = milp['rows_objective_j'] < milp['objective_j']
            fuel = milp['rows_fuel_j'] if better_rows else milp['fuel_j']
            diff = f'{100.0 * (c["fast_fuel_j"] / fuel - 1.0):+.3f} %'
            milp_g, milp_t = f'{grams(fuel):.2f}', fmt_time(milp['time_s'])
        rows.append(
            [
                f'lower bound {name}',
                f'{grams(c["fast_fuel_j"]):.2f}',
                milp_g,
                diff,
                milp_t,
                f'{PAPER[name]["fuel_diff_pct"]:+.2f} %',
                fmt_time(PAPER[name]['milp_s']),
                GOALS['fuel'],
            ]
        )
    print('MILP [g]: the better plan of its projected form and its own rows (each to a 1e-4 '
          'gap); MILP time: the projected form')
    _table(
        [
            'fuel',
            'TB-LP [g]',
            'MILP [g]',
            'TB-LP-MILP',
            'MILP time',
            'paper diff',
            'paper MILP',
            'goal (diff; MILP)',
        ],
        rows,
    )
    print()
    for name in CASES:
        c = report['cases'][name]
        if 'objective_rel_diff' in c:
            print(
                f'{name}: J fast - HiGHS relative {c["objective_rel_diff"]:.1e} '
                f'(J = {c["fast_objective_j"]:.6e} J); {c["fast_lp_solves"]} LPs, '
                f'{c["segments"]} part(s), status {c["fast_status"]}'
            )
    if 'objective_max_rel_diff' in s:
        print(f'scan: J fast - HiGHS relative, largest of 21: {s["objective_max_rel_diff"]:.1e}')
    for name, milp in report['milp'].items():
        print(f'MILP {name}: status {milp["status"]}, MIP gap {milp["mip_gap"]:.1e}, '
              f'{fmt_time(milp["time_s"])} projected; in its own rows {milp["rows_status"]}, '
              f'MIP gap {milp["rows_mip_gap"]:.1e}, {fmt_time(milp["rows_time_s"])}, J '
              f'{100.0 * (milp["objective_j"] / milp["rows_objective_j"] - 1.0):+.4f} % '
              'against it')


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--repeat', type=int, default=5, help='repeats per timing (default 5)')
    parser.add_argument(
        '--quick',
        action='store_true',
        help='3 repeats, HiGHS once per case, no HiGHS scan and no MILP',
    )
    parser.add_argument('--json', type=Path, default=None, help='also write the numbers here')
    parser.add_argument(
        '--milp-time-limit', type=float, default=600.0, help='MILP time limit [s] (default 600)'
    )
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error(f'--repeat must be at least 1, got {args.repeat}')
    repeat = 3 if args.quick else args.repeat
    highs_repeat = 1 if args.quick else repeat
    # The paper's model (its Tables 1 and 2; the convex default is bench/convex.py's)
    vehicle = load_vehicle(default_config_path(PAPER_VEHICLE_FILE))
    cap = vehicle.battery.energy_capacity_j
    maps = step_maps(vehicle, nedc())
    report: dict[str, Any] = {
        'machine': machine(),
        'steps': maps.steps,
        'repeat': repeat,
        'highs_repeat': highs_repeat,
        'quick': args.quick,
        'cases': {},
        'milp': {},
        'paper': PAPER,
        'goals': GOALS,
    }
    for name, min_frac in CASES.items():
        print(f'... TB-LP, lower bound {name}', file=sys.stderr)
        report['cases'][name] = bench_case(maps, cap, min_frac, repeat, highs_repeat)
    print('... scan', file=sys.stderr)
    report['scan'] = bench_scan(maps, cap, repeat, with_highs=not args.quick)
    if not args.quick:
        for name, min_frac in CASES.items():
            print(f'... MILP, lower bound {name}', file=sys.stderr)
            report['milp'][name] = bench_milp(maps, cap, min_frac, args.milp_time_limit)
    report['medians_s'] = {
        **{
            f'{name}_{key}': median(report['cases'][name][f'{key}_s'])
            for name in CASES
            for key in ('fast_fresh', 'fast_warm', 'highs')
        },
        'scan_fast': median(report['scan']['fast_s']),
        'scan_highs': median(report['scan']['highs_s']),
    }
    print_report(report, lambda j: fuel_mass_g(j, vehicle))
    if args.json is not None:
        args.json.write_text(json.dumps(_plain(report), indent=2, allow_nan=False) + '\n')
    return 0


def _plain(value: Any) -> Any:
    """JSON-ready copy: numpy scalars to Python numbers, nan and inf to null."""
    if isinstance(value, dict):
        return {key: _plain(v) for key, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


if __name__ == '__main__':
    sys.exit(main())
