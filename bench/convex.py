"""Convex maps and start costs (issue 11 items 1-3): TB-LP against the MILP and DP.

Run as ``.venv/bin/python bench/convex.py [--vehicle FILE] [--min-on-time S] [--quick]
[--repeat N] [--json F] [--own-rows]`` (``--min-on-time``: the engine's minimum on-time [s],
replacing the vehicle file's).

For every built-in cycle, with the lower bound inactive (E_b,min = 0) and active (0.4 of the
capacity), E_b,0 = E_b,target = 0.5: TB-LP (fast backend; median time over the repeats, warm
tables, and for a cycle's first solve: new maps, new backend, empty table cache), the MILP
(HiGHS, MIP gap 1e-4, at most 120 s, in its projected form; ``--own-rows``: also in
its own rows) and DP (default grid). Gaps are of the objective J
(fuel, start fuel included) to the MILP, and to the better of MILP and DP (the MILP may stop
at its time limit). Also: engine starts, the share of engine-on steps at full load, and the
fuel in l/100 km. Nothing here fails on a time.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from hev_ems.algorithms.dp import dp
from hev_ems.algorithms.reference import solve_milp
from hev_ems.algorithms.tblp import tblp
from hev_ems.backends.fast import FastBackend
from hev_ems.backends.highs import HighsBackend
from hev_ems.powertrain.config import default_config_path, load_vehicle
from hev_ems.powertrain.cycles import BUILTIN_CYCLES, load_cycle
from hev_ems.powertrain.model import step_maps
from hev_ems.stepopt import clear_cache

CASES = {'inactive': 0.0, 'active': 0.4}


def full_load_share(res: Any, maps: Any) -> float:
    on = res.engine_on
    full = np.asarray(res.values['engine_power_w']) >= maps.engine_max_power_w - 1.0
    return float(np.mean(full[on])) if on.any() else 0.0


def litres_per_100km(res: Any, maps: Any, vehicle: Any) -> float:
    km = float(np.sum(maps.speed_m_s) * maps.time_step_s) / 1e3
    eng = vehicle.engine
    litres = res.fuel_j / eng.fuel_lower_heating_value_j_kg / eng.fuel_density_kg_m3 * 1e3
    return litres / km * 100.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--vehicle', type=Path, default=default_config_path('vehicle.yaml'))
    ap.add_argument('--min-on-time', type=float, default=None,
                    help="engine minimum on-time [s] (default: the vehicle file's)")
    ap.add_argument('--quick', action='store_true', help='NEDC only')
    ap.add_argument('--repeat', type=int, default=5)
    ap.add_argument('--milp-time-limit', type=float, default=120.0)
    ap.add_argument('--json', type=Path, default=None)
    ap.add_argument('--own-rows', action='store_true',
                    help='also solve each MILP in its own rows (the split form), as before the '
                         'projection, and print its time and objective beside')
    args = ap.parse_args()
    vehicle = load_vehicle(args.vehicle)
    if args.min_on_time is not None:
        vehicle = dataclasses.replace(
            vehicle, engine=dataclasses.replace(vehicle.engine, min_on_time_s=args.min_on_time))
    cap = vehicle.battery.energy_capacity_j
    print(f'vehicle {vehicle.name} ({args.vehicle.name}), start fuel '
          f'{vehicle.engine.start_fuel_j / vehicle.engine.fuel_lower_heating_value_j_kg * 1e3:.2f}'
          f' g per start, minimum on-time {vehicle.engine.min_on_time_s:g} s')
    head = (f'{"cycle":<12}{"bound":<9}{"MILP MJ":>9}{"MILP s":>8}{"status":>11}{"DP gap":>9}'
            f'{"TB-LP gap":>10}{"vs best":>9}{"fresh ms":>9}{"warm ms":>9}{"starts":>7}{"full":>6}'
            f'{"l/100km":>8}')
    print(head)
    print('-' * len(head))
    rows = []
    for name in (('nedc',) if args.quick else tuple(BUILTIN_CYCLES)):
        cycle = load_cycle(name)
        maps = step_maps(vehicle, cycle)
        for case, low in CASES.items():
            b = dict(initial_energy_j=0.5 * cap, target_energy_j=0.5 * cap,
                     min_energy_j=low * cap, max_energy_j=cap)
            backend = FastBackend()
            res = tblp(maps, backend, **b)
            times = []
            for _ in range(args.repeat):
                started = time.perf_counter()
                tblp(maps, backend, **b)
                times.append(time.perf_counter() - started)
            fresh = []
            for _ in range(args.repeat):
                first_maps = step_maps(vehicle, cycle)
                clear_cache()
                started = time.perf_counter()
                tblp(first_maps, FastBackend(), **b)
                fresh.append(time.perf_counter() - started)
            started = time.perf_counter()
            ref = solve_milp(maps, HighsBackend(mip_rel_gap=1e-4,
                                                time_limit_s=args.milp_time_limit), **b)
            milp_s = time.perf_counter() - started
            own = ''
            if args.own_rows:
                started = time.perf_counter()
                rows_ref = solve_milp(maps, HighsBackend(mip_rel_gap=1e-4,
                                                         time_limit_s=args.milp_time_limit),
                                      projected=False, **b)
                rows_s = time.perf_counter() - started
                own = (f'   own rows: {rows_s:.1f} s, {rows_ref.status.value}, gap '
                       f'{rows_ref.mip_gap:.2e}, J {rows_ref.objective_j / 1e6:.4f} MJ')
            res_dp = dp(maps, **b)
            best = min(ref.objective_j, res_dp.objective_j)
            row = {
                'cycle': name, 'case': case, 'milp_objective_j': ref.objective_j,
                'milp_s': milp_s, 'milp_status': ref.status.value, 'milp_gap': ref.mip_gap,
                'dp_objective_j': res_dp.objective_j, 'tblp_objective_j': res.objective_j,
                'tblp_gap_pct': 100.0 * (res.objective_j / ref.objective_j - 1.0),
                'tblp_gap_best_pct': 100.0 * (res.objective_j / best - 1.0),
                'dp_gap_pct': 100.0 * (res_dp.objective_j / ref.objective_j - 1.0),
                'tblp_ms': 1e3 * statistics.median(times),
                'tblp_fresh_ms': 1e3 * statistics.median(fresh), 'tblp_starts': res.engine_starts,
                'milp_starts': ref.engine_starts,
                'tblp_full_load_share': full_load_share(res, maps),
                'tblp_l_100km': litres_per_100km(res, maps, vehicle),
            }
            rows.append(row)
            print(f'{name:<12}{case:<9}{ref.objective_j / 1e6:>9.4f}{milp_s:>8.1f}'
                  f'{ref.status.value:>11}{row["dp_gap_pct"]:>+8.3f}%{row["tblp_gap_pct"]:>+9.3f}%'
                  f'{row["tblp_gap_best_pct"]:>+8.3f}%{row["tblp_fresh_ms"]:>9.1f}'
                  f'{row["tblp_ms"]:>9.1f}{res.engine_starts:>7}'
                  f'{row["tblp_full_load_share"]:>6.2f}{row["tblp_l_100km"]:>8.2f}{own}',
                  flush=True)
    print('Goals (issue 11): TB-LP within +0.5 % of the MILP on every cycle, bound inactive and '
          'active; TB-LP on NEDC <= 100 ms; MILP to 0.01 % <= 120 s.')
    if args.json:
        args.json.write_text(json.dumps({'vehicle': str(args.vehicle), 'rows': rows},
                                        indent=2) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
