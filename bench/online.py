"""Benchmarks of the online supervisor (issue 3): per-step solve time, closed-loop fuel, demo.

Run: ``.venv/bin/python bench/online.py [--quick] [--json FILE]``. Prints medians and p99; never
fails on a wall-clock number.

- Closed-loop NEDC in one process (the node's exact message exchange, real clock) for horizons
  of 30, 60, 120 and 300 steps at dt = 1 s: solve time p50/p99/max per step, deadline misses at
  the 100 ms budget, fuel against the offline MILP optimum on the same battery window.
- The full demo over DDS (two processes, lock-step): wall time.
"""

from __future__ import annotations

import argparse
import json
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
from hev_ems.backends.highs import HighsBackend  # noqa: E402
from hev_ems.online.closed_loop import DriveSetup, drive  # noqa: E402
from hev_ems.online.supervisor import SupervisorParams  # noqa: E402
from hev_ems.platform_info import cpu_model  # noqa: E402
from hev_ems.powertrain.config import load_vehicle  # noqa: E402
from hev_ems.powertrain.cycles import nedc  # noqa: E402
from hev_ems.powertrain.model import step_maps  # noqa: E402

HORIZONS = (30, 60, 120, 300)


def closed_loop(horizons: tuple[int, ...], strategy: str = 'tblp') -> list[dict[str, Any]]:
    vehicle = load_vehicle()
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
    args = ap.parse_args()
    horizons = (30, 120) if args.quick else HORIZONS
    print(f'Machine: {cpu_model()}, {os.cpu_count()} cores; Python {platform.python_version()}')
    print('Closed-loop NEDC in one process (node message exchange, real clock), dt = 1 s, '
          'battery window [0.2, 0.8], start = target = 0.5')
    rows = []
    for strategy in args.strategies.split(','):
        rows += closed_loop(horizons, strategy)
    head = (f'{"strategy":<9}{"H":>5}{"p50 ms":>9}{"p99 ms":>9}{"max ms":>9}{"misses":>8}'
            f'{"fallb.":>8}{"LP/step":>9}{"fuel MJ":>9}{"vs MILP":>10}{"E_end":>8}{"wall s":>8}')
    print(head)
    print('-' * len(head))
    for r in rows:
        print(f'{r["strategy"]:<9}{r["horizon_steps"]:>5}{r["solve_p50_ms"]:>9.2f}'
              f'{r["solve_p99_ms"]:>9.2f}{r["solve_max_ms"]:>9.2f}{r["deadline_misses"]:>8}'
              f'{r["fallbacks"]:>8}{r["lp_per_step"]:>9.1f}{r["fuel_mj"]:>9.4f}'
              f'{r["gap_to_milp_pct"]:>+9.2f}%{r["final_battery_frac"]:>8.4f}'
              f'{r["wall_s"]:>8.1f}')
    print(f'MILP optimum on the same window: {rows[0]["milp_fuel_mj"]:.4f} MJ. Goals (issue 3): '
          'p99 <= 100 ms and 0 misses at H = 120; fuel within +3 % at H = 120.')
    report: dict[str, Any] = {'machine': cpu_model(), 'cores': os.cpu_count(), 'closed_loop': rows}
    if not args.quick:
        runs = demo_wall(max(args.repeat, 1))
        walls = sorted(r[0] for r in runs)
        loops = sorted(r[1] for r in runs)
        med = walls[len(walls) // 2]
        print(f'demo over DDS (hev-ems demo, NEDC, {len(runs)} run(s)): wall time median '
              f'{med:.1f} s, of which the closed loop {loops[len(loops) // 2]:.1f} s '
              f'(goal: under 60 s); gap to MILP {runs[0][2]["gap_to_milp_pct"]:+.2f} %, '
              f'p99 {1e3 * runs[0][2]["solve_time_p99_s"]:.2f} ms, '
              f'misses {runs[0][2]["deadline_misses"]}')
        report['demo'] = [r[2] for r in runs]
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + '\n')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
