"""The engine's minimum on-time (issue 11 item 2): its cost, and TB-LP and DP against the MILP.

Run as ``.venv/bin/python bench/min_on.py [--vehicle FILE] [--min-on-time S]
[--milp-time-limit S]`` (about 10 min on the paper-style vehicle, mostly the MILPs; not part of
``make bench``). For every built-in cycle and E_b in [0.2, 0.8] and [0.4, 0.8], 0.5 to 0.5: the
MILP without the on-time and with it (HiGHS, gap 1e-4), the cost of the on-time, and TB-LP
(fast backend) and DP (default grid) with it, as gaps of the objective to that MILP. Every
plan with the on-time is checked to hold it. Nothing here fails on a time.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from hev_ems.algorithms.dp import dp
from hev_ems.algorithms.reference import solve_milp
from hev_ems.algorithms.tblp import tblp
from hev_ems.backends.fast import FastBackend
from hev_ems.backends.highs import HighsBackend
from hev_ems.powertrain.config import default_config_path, load_vehicle
from hev_ems.powertrain.cycles import BUILTIN_CYCLES, load_cycle
from hev_ems.powertrain.model import hold_min_on, step_maps
from hev_ems.problems import engine_starts

WINDOWS = ((0.2, 0.8), (0.4, 0.8))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--vehicle', type=Path, default=default_config_path('vehicle-paper.yaml'))
    ap.add_argument('--min-on-time', type=float, default=10.0, help='[s] (default 10)')
    ap.add_argument('--milp-time-limit', type=float, default=120.0)
    args = ap.parse_args()
    free_vehicle = load_vehicle(args.vehicle)
    vehicle = dataclasses.replace(free_vehicle, engine=dataclasses.replace(
        free_vehicle.engine, min_on_time_s=args.min_on_time))
    cap = vehicle.battery.energy_capacity_j
    print(f'vehicle {vehicle.name} ({args.vehicle.name}), minimum on-time '
          f'{args.min_on_time:g} s')
    head = (f'{"cycle":<12}{"window":<11}{"free MJ":>9}{"starts":>7}{"held MJ":>9}{"starts":>7}'
            f'{"status":>11}{"MILP s":>8}{"cost":>8}{"TB-LP":>9}{"ms":>7}{"DP":>9}')
    print(head)
    print('-' * len(head))
    bad = 0
    for name in BUILTIN_CYCLES:
        cycle = load_cycle(name)
        free_maps, maps = step_maps(free_vehicle, cycle), step_maps(vehicle, cycle)
        for low, high in WINDOWS:
            b = dict(initial_energy_j=0.5 * cap, target_energy_j=0.5 * cap,
                     min_energy_j=low * cap, max_energy_j=high * cap)
            highs = HighsBackend(time_limit_s=args.milp_time_limit)
            free = solve_milp(free_maps, highs, **b)
            started = time.perf_counter()
            ref = solve_milp(maps, HighsBackend(time_limit_s=args.milp_time_limit), **b)
            milp_s = time.perf_counter() - started
            started = time.perf_counter()
            res = tblp(maps, FastBackend(), **b)
            tblp_ms = 1e3 * (time.perf_counter() - started)
            ref_dp = dp(maps, **b)
            for r in (ref, res, ref_dp):
                on = r.engine_on
                if not np.array_equal(hold_min_on(on, maps.engine_available,
                                                  maps.min_on_steps), on):
                    print(f'{name}: {r.method} breaks the minimum on-time', file=sys.stderr)
                    bad += 1

            def gap(r, ref=ref):  # noqa: ANN001, ANN202
                return f'{100.0 * (r.objective_j / ref.objective_j - 1.0):+.3f}%'

            print(f'{name:<12}{f"[{low}, {high}]":<11}{free.objective_j / 1e6:>9.4f}'
                  f'{engine_starts(free.engine_on):>7}{ref.objective_j / 1e6:>9.4f}'
                  f'{engine_starts(ref.engine_on):>7}{ref.status.value:>11}{milp_s:>8.1f}'
                  f'{gap(ref, free):>8}{gap(res):>9}{tblp_ms:>7.0f}{gap(ref_dp):>9}', flush=True)
    return 1 if bad else 0


if __name__ == '__main__':
    raise SystemExit(main())
