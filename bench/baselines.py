"""Benchmarks of the reference strategies (issue 6): DP and ECMS against the MILP.

Run: ``.venv/bin/python bench/baselines.py [--quick] [--json FILE]``. Medians over repeats; never
fails on a time. Start = target = 0.5 x capacity, bounds [0, capacity].
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hev_ems.algorithms.dp import DpOptions, dp  # noqa: E402
from hev_ems.algorithms.ecms import EcmsMode, EcmsOptions, best_constant_factor, ecms  # noqa: E402
from hev_ems.algorithms.reference import solve_milp  # noqa: E402
from hev_ems.algorithms.tblp import tblp  # noqa: E402
from hev_ems.backends.fast import FastBackend  # noqa: E402
from hev_ems.backends.highs import HighsBackend  # noqa: E402
from hev_ems.platform_info import cpu_model  # noqa: E402
from hev_ems.powertrain.config import (  # noqa: E402
    PAPER_VEHICLE_FILE,
    default_config_path,
    load_vehicle,
)
from hev_ems.powertrain.cycles import load_cycle  # noqa: E402
from hev_ems.powertrain.model import step_maps  # noqa: E402
from hev_ems.results import energy_price, fuel_at_target_j  # noqa: E402

CYCLES = ('nedc', 'ece15', 'eudc', 'nedc-hilly', 'synthetic-1', 'synthetic-2')


def timed(run: Any, repeat: int) -> tuple[float, Any]:
    times, out = [], None
    for _ in range(repeat):
        started = time.perf_counter()
        out = run()
        times.append(time.perf_counter() - started)
    return statistics.median(times), out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--quick', action='store_true', help='NEDC only, one repeat')
    ap.add_argument('--repeat', type=int, default=3)
    ap.add_argument('--json', type=Path, default=None)
    ap.add_argument('--vehicle', type=Path, default=default_config_path(PAPER_VEHICLE_FILE),
                    help='vehicle YAML (default: the paper-style config/vehicle-paper.yaml, '
                    "as the README's table; the convex default is bench/convex.py's)")
    args = ap.parse_args()
    repeat = 1 if args.quick else args.repeat
    vehicle = load_vehicle(args.vehicle)
    cap = vehicle.battery.energy_capacity_j
    b = dict(initial_energy_j=0.5 * cap, target_energy_j=0.5 * cap, min_energy_j=0.0,
             max_energy_j=cap)
    print(f'Machine: {cpu_model()}, {os.cpu_count()} cores; Python {platform.python_version()}')
    print(f'vehicle: {vehicle.name} ({args.vehicle.name})')
    head = (f'{"cycle":<13}{"MILP MJ":>9}{"MILP s":>8}{"DP gap":>9}{"DP s":>7}{"TB-LP gap":>10}'
            f'{"ECMS* gap":>10}{"at E_tgt":>9}{"ECMS PI gap":>12}{"at E_tgt":>9}{"us/step":>8}')
    print('DP: default grid (1601 points); ECMS*: best constant factor; ECMS PI: adaptive, '
          'causal; "at E_tgt": final-energy difference valued at TB-LP\'s price')
    print(head)
    print('-' * len(head))
    rows = []
    for name in (('nedc',) if args.quick else CYCLES):
        maps = step_maps(vehicle, load_cycle(name))
        started = time.perf_counter()
        ref = solve_milp(maps, HighsBackend(time_limit_s=120), **b)
        milp_s = time.perf_counter() - started
        t_dp, res_dp = timed(lambda m=maps: dp(m, options=DpOptions(), **b), repeat)
        res_tb = tblp(maps, FastBackend(), **b)
        price = energy_price(res_tb.thresholds)
        factor = best_constant_factor(maps, **b)
        res_c = ecms(maps, options=EcmsOptions(mode=EcmsMode.CONSTANT, factor=factor),
                     capacity_j=cap, **b)
        t_pi, res_pi = timed(lambda m=maps: ecms(m, options=EcmsOptions(mode=EcmsMode.ADAPTIVE),
                                                 capacity_j=cap, **b), repeat)

        def gap(res: Any, corrected: bool = False, ref: Any = ref, price: float = price) -> float:
            fuel = (fuel_at_target_j(res.fuel_j, res.final_energy_j, b['target_energy_j'], price)
                    if corrected else res.fuel_j)
            return (fuel / ref.fuel_j - 1.0) * 100.0

        row = {
            'cycle': name, 'milp_mj': ref.fuel_j / 1e6, 'milp_s': milp_s,
            'milp_status': ref.status.value, 'milp_gap': ref.mip_gap,
            'dp_gap_pct': gap(res_dp), 'dp_s': t_dp, 'tblp_gap_pct': gap(res_tb),
            'ecms_best_gap_pct': gap(res_c), 'ecms_best_gap_at_target_pct': gap(res_c, True),
            'ecms_pi_gap_pct': gap(res_pi), 'ecms_pi_gap_at_target_pct': gap(res_pi, True),
            'ecms_us_per_step': 1e6 * t_pi / maps.steps, 'ecms_factor': factor,
        }
        rows.append(row)
        flag = '' if ref.status.value == 'optimal' else f' (MILP {ref.status.value})'
        print(f'{name:<13}{row["milp_mj"]:>9.4f}{milp_s:>8.1f}{row["dp_gap_pct"]:>+8.3f}%'
              f'{t_dp:>7.2f}{row["tblp_gap_pct"]:>+9.3f}%{row["ecms_best_gap_pct"]:>+9.2f}%'
              f'{row["ecms_best_gap_at_target_pct"]:>+8.2f}%{row["ecms_pi_gap_pct"]:>+11.2f}%'
              f'{row["ecms_pi_gap_at_target_pct"]:>+8.2f}%{row["ecms_us_per_step"]:>8.0f}{flag}',
              flush=True)
    print('Goals (issue 6): DP on NEDC within 0.5 % of the MILP in under 10 s.')
    if args.json:
        args.json.write_text(json.dumps({'machine': cpu_model(), 'rows': rows}, indent=2) + '\n')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
