"""FASTSim's Prius Two and Sonata Hybrid over its UDDS and HWFET: FASTSim's own controller
against the MILP, TB-LP, DP and ECMS on the imported vehicle (issue 11, items 3-4).

Run: ``.venv/bin/python bench/vs_fastsim.py [--quick] [--fit hull|lsq|both] [--segments K[,K]]
[--min-on-time S] [--json FILE]`` (``make bench`` runs it too); ``--segments 1,3`` puts the
one-segment fit (a Willans line, constant efficiencies) beside the convex three-segment maps
(column K). The engine keeps FASTSim's controller's minimum on-time (column "min on", seconds)
unless ``--min-on-time`` sets one for every vehicle (0: none). Every
strategy ends at FASTSim's final SOC, so all have its net battery energy change; ECMS's miss is
valued at TB-LP's price ("at target"). Each engine trajectory is also costed on FASTSim's own
engine curve ("FASTSim map"). Never fails on a time.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hev_ems.cli import build_parser  # noqa: E402
from hev_ems.cli.fastsim import as_dict, runner  # noqa: E402
from hev_ems.fastsim.compare import compare, comparison_cycle  # noqa: E402
from hev_ems.fastsim.fits import FitRule  # noqa: E402
from hev_ems.fastsim.vehicle import DEFAULT_SEGMENTS, default_segments  # noqa: E402
from hev_ems.platform_info import cpu_model  # noqa: E402

VEHICLES = ('prius', 'sonata')
CYCLES = ('udds', 'hwfet')


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--quick', action='store_true', help='Prius on UDDS only, hull fit')
    ap.add_argument('--fit', choices=['hull', 'lsq', 'both'], default='both')
    ap.add_argument('--segments', default='',
                    help="comma-separated segments per map (default: the fit rule's, "
                    f'{DEFAULT_SEGMENTS} for hull, 1 for lsq; lsq runs only with 1)')
    ap.add_argument('--min-on-time', type=float, default=None, metavar='S',
                    help="the engine's minimum on-time [s] for every vehicle (default: FASTSim's "
                    "controller's, RGWDB fc_min_time_on_seconds; 0: none)")
    ap.add_argument('--milp-time-limit', type=float, default=120.0)
    ap.add_argument('--json', type=Path, default=None)
    ap.add_argument('--repeat', type=int, default=1, help='ignored (one run each; for make bench)')
    args = ap.parse_args()
    try:
        import fastsim  # noqa: F401
    except ImportError:
        print('bench/vs_fastsim.py: the fastsim extra is not installed (make venv installs it)')
        return 0
    fits = ['hull', 'lsq'] if args.fit == 'both' else [args.fit]
    asked = [int(k) for k in args.segments.split(',') if k.strip()]

    def counts(fit: str) -> list[int]:
        if not asked:
            return [default_segments(FitRule(fit))]
        return [k for k in asked if fit == 'hull' or k == 1]

    runs = [('prius', 'udds', 'hull', k) for k in counts('hull')] if args.quick else [
        (v, c, f, k) for f in fits for k in counts(f) for v in VEHICLES for c in CYCLES]
    print(f'Machine: {cpu_model()}, {os.cpu_count()} cores; Python {platform.python_version()}')
    print('fuel in l/100 km (gasoline 42.7 MJ/kg, 745 kg/m3 for all); own: the model the method '
          "optimised; map: its engine trajectory on FASTSim's engine curve; saving of the MILP "
          "over FASTSim's controller at the same net battery energy change")
    print("min on: the engine's minimum on-time [s] every method obeys, "
          + ("FASTSim's controller's (RGWDB fc_min_time_on_seconds)" if args.min_on_time is None
             else f'--min-on-time {args.min_on_time:g}'))
    head = (f'{"vehicle":<8}{"cycle":<7}{"fit":<6}{"K":>2}{"min on":>7}{"trac %":>8}{"FASTSim":>8}'
            f'{"starts":>7}'
            f'{"MILP":>7}{"map":>7}{"starts":>7}{"TB-LP":>7}{"DP":>7}{"ECMS":>7}{"miss Wh":>8}'
            f'{"MILP s":>7}'
            f'{"saving":>8}{"on map":>8}')
    print(head)
    print('-' * len(head))
    out: list[dict[str, Any]] = []
    for vehicle, cycle_name, fit, k in runs:
        cli = build_parser().parse_args([
            'fastsim-compare', '--vehicle', vehicle, '--cycle', cycle_name, '--fit', fit,
            '--segments', str(k), '--json', '--milp-time-limit', str(args.milp_time_limit)])
        started = time.perf_counter()
        result = compare(vehicle, comparison_cycle(cycle_name), runner(cli),
                         ('milp', 'tblp', 'dp', 'ecms'), FitRule(fit), k, args.min_on_time)
        data = as_dict(result)
        data['wall_s'] = time.perf_counter() - started
        out.append(data)
        r = {row['label']: row for row in data['rows']}
        fs, milp = r['fastsim'], r['milp']
        on_map = 1.0 - milp['recost_l_per_100km'] / fs['fuel_l_per_100km']
        ecms_miss_wh = 1000 * (r['ecms']['battery_change_kwh'] - data['battery_change_kwh'])
        flag = '' if milp['status'] == 'optimal' else f'  (MILP {milp["status"]})'
        print(f'{vehicle:<8}{cycle_name:<7}{fit:<6}{k:>2}{data["min_on_time_s"]:>7.1f}'
              f'{100 * data["tractive_rel_diff"]:>+8.3f}'
              f'{fs["fuel_l_per_100km"]:>8.3f}{fs["engine_starts"]:>7}'
              f'{milp["fuel_l_per_100km"]:>7.3f}{milp["recost_l_per_100km"]:>7.3f}'
              f'{milp["engine_starts"]:>7}{r["tblp"]["fuel_l_per_100km"]:>7.3f}'
              f'{r["dp"]["fuel_l_per_100km"]:>7.3f}{r["ecms"]["at_target_l_per_100km"]:>7.3f}'
              f'{ecms_miss_wh:>+8.0f}'
              f'{milp["solve_time_s"]:>7.1f}{100 * milp["saving"]:>+7.1f}%{100 * on_map:>+7.1f}%'
              f'{flag}', flush=True)
    print("ECMS (best constant factor) cannot end at FASTSim's SOC on these piecewise-linear "
          'maps (its final energy jumps with the factor): its figure is at the target to first '
          "order, the miss valued at TB-LP's price, and is no bound.")
    print("Goals (issue 11): tractive energy within 2 % of FASTSim's; the MILP optimum below "
          "FASTSim's own fuel at the same net battery energy change.")
    if args.json:
        args.json.write_text(json.dumps({'machine': cpu_model(), 'runs': out}, indent=2) + '\n')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
