"""Benchmarks of the online supervisor (issues 3, 10): solve time, closed-loop fuel, demo.

Run: ``.venv/bin/python bench/online.py [--quick] [--json FILE]``, or ``--terminal`` for the
table of issue 10. Prints medians and p99; never fails on a wall-clock number.

- ``--terminal`` (issue 10): every built-in cycle, preview noise 0.1, horizons 10, 30 and 120
  (the bus publishes as many steps as the horizon), 3 seeds, fast backend, in process on the
  real clock at the 100 ms budget: the price mode (the default) and the fixed mode (seed 0 only),
  adaptive ECMS and the best constant-factor ECMS (tuned offline on the whole cycle), each
  against the MILP over the same cycle and window solved with E_target = the energy that drive
  ended with (``--milp-time-limit``, 120 s; where it stops there, offline TB-LP at that energy
  is the reference if its plan is better).

- Closed-loop NEDC in one process (the node's exact message exchange, real clock) for horizons
  of 30, 60, 120 and 300 steps at dt = 1 s: solve time p50/p99/max per step, deadline misses at
  the 100 ms budget, fuel against the offline MILP optimum on the same battery window.
- The full demo over DDS (two processes, lock-step): wall time.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hev_ems.algorithms.reference import solve_milp  # noqa: E402
from hev_ems.algorithms.tblp import tblp  # noqa: E402
from hev_ems.backends.fast import FastBackend  # noqa: E402
from hev_ems.backends.highs import HighsBackend  # noqa: E402
from hev_ems.online.closed_loop import DriveSetup, drive  # noqa: E402
from hev_ems.online.supervisor import SupervisorParams  # noqa: E402
from hev_ems.platform_info import cpu_model  # noqa: E402
from hev_ems.powertrain.config import (  # noqa: E402
    DEFAULT_VEHICLE_FILE,
    PAPER_VEHICLE_FILE,
    default_config_path,
    load_vehicle,
)
from hev_ems.powertrain.cycles import nedc  # noqa: E402
from hev_ems.powertrain.model import step_maps  # noqa: E402
from hev_ems.problems import FinalEnergy  # noqa: E402
from hev_ems.solution import SolveStatus  # noqa: E402

HORIZONS = (30, 60, 120, 300)
TERMINAL_HORIZONS = (10, 30, 120)
SEEDS = (0, 1, 2)
NOISE = 0.1


MILP_TIME_LIMIT_S = 120.0


def _milp_at(maps: Any, cap: float, base: SupervisorParams, final_energy_j: float,
             cache: dict[float, Any], time_limit_s: float) -> tuple[Any, float]:
    """The MILP over the window with E_target = the final energy of a drive, and the reference.

    The reference fuel is the better of the MILP's incumbent and offline TB-LP (fast backend)
    at the same final energy: where the MILP stops at its time limit, TB-LP's plan may be the
    better known trajectory, and both pass the plant check.
    """
    key = round(final_energy_j, 3)
    if key not in cache:
        bounds = dict(initial_energy_j=0.5 * cap, target_energy_j=final_energy_j,
                      min_energy_j=base.min_energy_frac * cap,
                      max_energy_j=base.max_energy_frac * cap)
        milp = solve_milp(maps, HighsBackend(time_limit_s=time_limit_s), **bounds)
        offline = tblp(maps, FastBackend(), final_energy=FinalEnergy.EXACT, **bounds)
        # A MILP stopped at its time limit still offers its incumbent (plant-checked as well).
        fuels = [r.fuel_j for r in (milp, offline)
                 if r.has_solution and r.status in (SolveStatus.OPTIMAL, SolveStatus.TIME_LIMIT)
                 and r.plant_check is not None and r.plant_check.ok and r.slack_j <= 1.0]
        cache[key] = (milp, min(fuels, default=math.nan))
    return cache[key]


def _borrowed_j(energy_j: Any, window: dict[str, float]) -> float:
    """Energy a drive took beyond its window [J]: above E_max, and below E_min."""
    e = np.asarray(energy_j)
    return (max(0.0, float(e.max()) - window['max_energy_j'])
            + max(0.0, window['min_energy_j'] - float(e.min())))


def _gap_pct(fuel_j: float, reference_j: float) -> float:
    """Fuel above the reference [%]; a drive that burns nothing, like its reference, is 0."""
    if reference_j == 0.0:
        return 0.0 if fuel_j == 0.0 else math.inf
    return (fuel_j / reference_j - 1.0) * 100.0


def terminal_table(cycles: tuple[str, ...],
                   milp_time_limit_s: float = MILP_TIME_LIMIT_S,
                   vehicle_file: Path | None = None,
                   changes: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    """Issue 10's table: price vs fixed vs ECMS against the MILP at each drive's final energy.

    ``changes``: supervisor parameters other than the defaults (every drive).
    """
    from hev_ems.algorithms.ecms import EcmsOptions, best_constant_factor, ecms
    from hev_ems.online.simulation import PreviewParams
    from hev_ems.powertrain.cycles import BUILTIN_CYCLES

    vehicle = load_vehicle(vehicle_file)
    cap = vehicle.battery.energy_capacity_j
    base = SupervisorParams().with_changes(**(changes or {}))
    window = dict(initial_energy_j=0.5 * cap, target_energy_j=0.5 * cap,
                  min_energy_j=base.min_energy_frac * cap,
                  max_energy_j=base.max_energy_frac * cap)
    rows: list[dict[str, Any]] = []
    for name in cycles:
        cycle = BUILTIN_CYCLES[name]()
        maps = step_maps(vehicle, cycle)
        cache: dict[float, Any] = {}

        def row(method: str, h: int, seed: int, fuel_j: float, end_j: float, *,
                _name: str = name, _maps: Any = maps, _cache: dict[float, Any] = cache,
                borrowed_j: float = 0.0, **extra: Any) -> dict[str, Any]:
            # A drive that passed its window by a hair (the plant's tolerance, e.g. 0.03 J
            # above E_max) may end where no plan inside the window can: the reference ends
            # that much lower.
            milp, ref = _milp_at(_maps, cap, base, end_j - borrowed_j, _cache,
                                 milp_time_limit_s)
            out = {'cycle': _name, 'method': method, 'horizon_steps': h, 'seed': seed,
                   'fuel_mj': fuel_j / 1e6, 'milp_fuel_mj': milp.fuel_j / 1e6,
                   'reference_fuel_mj': ref / 1e6,
                   'milp_status': milp.status.value, 'milp_gap': milp.mip_gap,
                   'gap_pct': _gap_pct(fuel_j, ref), 'final_frac': end_j / cap, **extra}
            print(f'  {_name:<12}{method:<14}{h:>5}{seed:>5}{out["gap_pct"]:>+9.3f}%'
                  f'{out["final_frac"]:>8.4f}  MILP {milp.status.value} (gap {milp.mip_gap:.2%}, '
                  f'{"MILP" if ref == milp.fuel_j else "TB-LP"} is the reference)', flush=True)
            if not math.isfinite(ref):
                print(f'  {_name}: neither the MILP nor TB-LP gave a reference at E_end = '
                      f'{end_j / cap:.4f}; the row has no gap', flush=True)
            return out

        for h in TERMINAL_HORIZONS:
            for mode in ('price', 'fixed'):
                for seed in SEEDS if mode == 'price' else SEEDS[:1]:
                    setup = DriveSetup(vehicle=vehicle, cycle=cycle,
                                       params=base.with_changes(horizon_steps=h,
                                                                target_mode=mode),
                                       preview=PreviewParams(steps=h, noise=NOISE, seed=seed))
                    res = drive(setup)
                    t = np.asarray(res.solve_times_s)
                    rows.append(row(mode, h, seed, res.fuel_j, res.final_energy_j,
                                    borrowed_j=_borrowed_j(res.battery_energy_j, window),
                                    fallbacks=res.fallbacks,
                                    deadline_misses=res.deadline_misses + res.missed_deadlines,
                                    p50_ms=1e3 * float(np.median(t)),
                                    p99_ms=1e3 * float(np.percentile(t, 99))))
        setup = DriveSetup(vehicle=vehicle, cycle=cycle, params=base.with_changes(
            strategy='ecms'), preview=PreviewParams(steps=30, noise=NOISE, seed=0))
        res = drive(setup)
        rows.append(row('ecms-adaptive', 0, 0, res.fuel_j, res.final_energy_j,
                        borrowed_j=_borrowed_j(res.battery_energy_j, window),
                        fallbacks=res.fallbacks, deadline_misses=res.deadline_misses))
        factor = best_constant_factor(maps, **window)
        const = ecms(maps, options=EcmsOptions(mode='constant', factor=factor), **window)
        rows.append(row('ecms-best', 0, 0, const.fuel_j,
                        float(const.values['battery_energy_j'][-1]), factor=factor))
    return rows


def summarize_terminal(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Means over seeds per (cycle, method, horizon)."""
    groups: dict[tuple[str, str, int], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r['cycle'], r['method'], r['horizon_steps']), []).append(r)
    out = []
    for (cycle, method, h), rs in groups.items():
        out.append({
            'cycle': cycle, 'method': method, 'horizon_steps': h, 'runs': len(rs),
            'gap_pct': float(np.mean([r['gap_pct'] for r in rs])),
            'final_frac': float(np.mean([r['final_frac'] for r in rs])),
            'worst_final_dev': float(max(abs(r['final_frac'] - 0.5) for r in rs)),
            'fallbacks': sum(r.get('fallbacks', 0) for r in rs),
            'deadline_misses': sum(r.get('deadline_misses', 0) for r in rs),
            'p99_ms': max((r['p99_ms'] for r in rs if 'p99_ms' in r), default=math.nan),
        })
    return out


def closed_loop(horizons: tuple[int, ...], strategy: str = 'tblp',
                vehicle_file: Path | None = None) -> list[dict[str, Any]]:
    vehicle = load_vehicle(vehicle_file)
    cap = vehicle.battery.energy_capacity_j
    base = SupervisorParams(strategy=strategy)
    maps = step_maps(vehicle, nedc())
    bounds = dict(initial_energy_j=0.5 * cap, target_energy_j=0.5 * cap,
                  min_energy_j=base.min_energy_frac * cap, max_energy_j=base.max_energy_frac * cap)
    milp = solve_milp(maps, HighsBackend(time_limit_s=300), **bounds)
    rows = []
    for h in horizons:
        setup = DriveSetup(vehicle=vehicle, cycle=nedc(), params=base.with_changes(
            horizon_steps=h))
        started = time.perf_counter()
        res = drive(setup)
        wall = time.perf_counter() - started
        t = np.asarray(res.solve_times_s)
        # the fair reference of a drive that ends off 0.5: offline TB-LP ending where it did
        end_j = res.final_energy_j - _borrowed_j(res.battery_energy_j, bounds)
        at_end = tblp(maps, FastBackend(), final_energy=FinalEnergy.EXACT,
                      **(bounds | {'target_energy_j': end_j}))
        at_end_ok = at_end.is_trajectory(slack_tolerance_j=1.0)  # as _milp_at's references
        rows.append({
            'strategy': strategy,
            'horizon_steps': h,
            'solve_p50_ms': 1e3 * float(np.median(t)),
            'solve_p99_ms': 1e3 * float(np.percentile(t, 99)),
            'solve_max_ms': 1e3 * float(t.max()),
            'budget_ms': 1e3 * base.time_budget_s,
            'deadline_misses': res.deadline_misses,
            'fallbacks': res.fallbacks,
            'lp_per_step': float(np.mean(res.lp_solves)) if res.lp_solves else 0.0,
            'fuel_mj': res.fuel_j / 1e6,
            'milp_fuel_mj': milp.fuel_j / 1e6,
            'gap_to_milp_pct': (res.fuel_j / milp.fuel_j - 1) * 100,
            'tblp_at_end_fuel_mj': at_end.fuel_j / 1e6 if at_end_ok else math.nan,
            'gap_at_end_pct': _gap_pct(res.fuel_j, at_end.fuel_j) if at_end_ok else math.nan,
            'final_battery_frac': res.final_energy_frac,
            'wall_s': wall,
        })
    return rows


def demo_wall(repeat: int) -> list[float]:
    """Wall time of `hev-ems demo` (closed loop over DDS + offline MILP) and its closed loop."""
    script = Path(sys.executable).parent / 'hev-ems'
    env = os.environ.copy()
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 1))
    out = []
    for _ in range(repeat):
        proc = subprocess.run([str(script), 'demo', '--json', '--out', '/tmp/hev-ems-bench-demo'],
                              capture_output=True, text=True, env=env, check=False, timeout=900)
        if proc.returncode != 0:
            raise SystemExit(f'demo failed: {proc.stderr[-500:]}')
        data = json.loads(proc.stdout)
        out.append((data['wall_time_s'], data['closed_loop_wall_time_s'], data))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--quick', action='store_true', help='horizons 30 and 120, no demo')
    ap.add_argument('--repeat', type=int, default=1, help='demo runs (median reported)')
    ap.add_argument('--json', type=Path, default=None)
    ap.add_argument('--strategies', default='tblp', help='comma-separated: tblp,ecms')
    ap.add_argument('--terminal', action='store_true', help="issue 10's table only")
    ap.add_argument('--milp-time-limit', type=float, default=MILP_TIME_LIMIT_S,
                    help='--terminal: time limit of each reference MILP [s]')
    ap.add_argument('--vehicle', type=Path, default=None,
                    help='vehicle YAML (default: the closed loops on both config/vehicle.yaml '
                    "and the paper-style config/vehicle-paper.yaml, --terminal on the latter as "
                    "the README's table of issue 10; the demo always runs the default)")
    ap.add_argument('--cycles', default='nedc,ece15,eudc,nedc-hilly,synthetic-1,synthetic-2',
                    help='--terminal: comma-separated built-in cycles')
    ap.add_argument('--params', type=json.loads, default={},
                    help='--terminal: supervisor parameters as JSON, e.g. '
                    '\'{"price_gain_p": 1.0, "price_end_credit": 1.0}\'')
    args = ap.parse_args()
    if args.terminal:
        return main_terminal(args)
    horizons = (30, 120) if args.quick else HORIZONS
    print(f'Machine: {cpu_model()}, {os.cpu_count()} cores; Python {platform.python_version()}')
    print('Closed-loop NEDC in one process (node message exchange, real clock), dt = 1 s, '
          'battery window [0.2, 0.8], start = target = 0.5')
    files = [args.vehicle] if args.vehicle else [default_config_path(DEFAULT_VEHICLE_FILE),
                                                 default_config_path(PAPER_VEHICLE_FILE)]
    rows = []
    for file in files:
        print(f'vehicle: {load_vehicle(file).name} ({file.name})')
        these = []
        for strategy in args.strategies.split(','):
            these += closed_loop(horizons, strategy, file)
        print_closed_loop(these)
        rows += these
    report: dict[str, Any] = {'machine': cpu_model(), 'cores': os.cpu_count(), 'closed_loop': rows}
    if not args.quick:
        runs = demo_wall(max(args.repeat, 1))
        walls = sorted(r[0] for r in runs)
        loops = sorted(r[1] for r in runs)
        med = walls[len(walls) // 2]
        print(f'demo over DDS (hev-ems demo, NEDC, {len(runs)} run(s)): wall time median '
              f'{med:.1f} s, of which the closed loop {loops[len(loops) // 2]:.1f} s '
              f'(goal: under 60 s); gap to MILP {runs[0][2]["gap_to_milp_pct"]:+.2f} % (at the '
              f'final battery {runs[0][2]["final_battery_frac"]:.4f}: '
              f'{runs[0][2]["gap_to_tblp_at_final_battery_pct"]:+.2f} %), '
              f'p99 {1e3 * runs[0][2]["solve_time_p99_s"]:.2f} ms, '
              f'misses {runs[0][2]["deadline_misses"]}')
        report['demo'] = [r[2] for r in runs]
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + '\n')
    return 0


def print_closed_loop(rows: list[dict[str, Any]]) -> None:
    """The closed loops of one vehicle as a table."""
    head = (f'{"strategy":<9}{"H":>5}{"p50 ms":>9}{"p99 ms":>9}{"max ms":>9}{"misses":>8}'
            f'{"fallb.":>8}{"LP/step":>9}{"fuel MJ":>9}{"vs MILP":>10}{"E_end":>8}'
            f'{"at E_end":>10}{"wall s":>8}')
    print(head)
    print('-' * len(head))
    for r in rows:
        print(f'{r["strategy"]:<9}{r["horizon_steps"]:>5}{r["solve_p50_ms"]:>9.2f}'
              f'{r["solve_p99_ms"]:>9.2f}{r["solve_max_ms"]:>9.2f}{r["deadline_misses"]:>8}'
              f'{r["fallbacks"]:>8}{r["lp_per_step"]:>9.1f}{r["fuel_mj"]:>9.4f}'
              f'{r["gap_to_milp_pct"]:>+9.2f}%{r["final_battery_frac"]:>8.4f}'
              f'{r["gap_at_end_pct"]:>+9.2f}%{r["wall_s"]:>8.1f}')
    print(f'MILP optimum on the same window (0.5 to 0.5): {rows[0]["milp_fuel_mj"]:.4f} MJ; '
          '"at E_end": against offline TB-LP ending where the drive did. Goals (issue 3): '
          'p99 <= 100 ms and 0 misses at H = 120; fuel within +3 % at H = 120.')


def main_terminal(args: argparse.Namespace) -> int:
    """Print (and optionally store) issue 10's table."""
    print(f'Machine: {cpu_model()}, {os.cpu_count()} cores; Python {platform.python_version()}')
    print(f'Closed loops in one process (real clock, 100 ms budget, fast backend), preview noise '
          f'{NOISE}, bus preview = horizon, seeds {SEEDS} (fixed mode: seed 0); gap to the '
          f'better of the MILP ({args.milp_time_limit:g} s limit) and offline TB-LP, both '
          "solved with E_target = the drive's final energy, window [0.2, 0.8]")
    file = args.vehicle or default_config_path(PAPER_VEHICLE_FILE)
    print(f'vehicle: {load_vehicle(file).name} ({file.name}); supervisor parameters changed: '
          f'{args.params or "none"}')
    rows = terminal_table(tuple(args.cycles.split(',')), args.milp_time_limit, file,
                          args.params)
    summary = summarize_terminal(rows)
    head = (f'{"cycle":<13}{"method":<15}{"H":>5}{"runs":>5}{"vs MILP":>10}{"E_end":>8}'
            f'{"|dE| max":>9}{"fallb.":>7}{"misses":>7}{"p99 ms":>8}')
    print(head)
    print('-' * len(head))
    for r in summary:
        print(f'{r["cycle"]:<13}{r["method"]:<15}{r["horizon_steps"]:>5}{r["runs"]:>5}'
              f'{r["gap_pct"]:>+9.3f}%{r["final_frac"]:>8.4f}{r["worst_final_dev"]:>9.4f}'
              f'{r["fallbacks"]:>7}{r["deadline_misses"]:>7}{r["p99_ms"]:>8.2f}')
    if args.json:
        args.json.write_text(json.dumps({'machine': cpu_model(), 'runs': rows,
                                         'summary': summary}, indent=2) + '\n')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
