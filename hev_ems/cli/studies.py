"""Offline studies: compare (the paper's Tables 1-2, or --all), scan (Fig. 12), jcurve."""

from __future__ import annotations

import argparse
import math
from dataclasses import replace
from typing import Any

import numpy as np

from hev_ems.algorithms.reference import solve_milp
from hev_ems.algorithms.tblp import ThresholdRule, engine_advantage_w, tblp
from hev_ems.cli.common import (
    SOLVER_DEFAULTS,
    Inputs,
    OutputSet,
    add_battery_args,
    add_output_args,
    add_solver_args,
    add_vehicle_args,
    check_names,
    check_solver_args,
    float_list,
    fraction,
    load_inputs,
    lp_backend,
    milp_backend,
    milp_projected,
    prepare_folder,
    print_json,
    tblp_options,
    warn,
    write_json,
)
from hev_ems.cli.offline import (
    _no_solution,
    add_baseline_args,
    check_baseline_args,
    run_method,
    slug,
)
from hev_ems.cli.study import add_engine_args, engine_options
from hev_ems.errors import ConfigError, InfeasibleError
from hev_ems.powertrain.scenario import BatteryWindow
from hev_ems.problems import Formulation, relaxed, scheduled
from hev_ems.progress import Progress
from hev_ems.report import summary
from hev_ems.results import SLACK_TOLERANCE_J, StrategyResult, energy_price, fuel_at_target_j
from hev_ems.solution import SolveStatus
from hev_ems.stepopt import EngineMode, candidates
from hev_ems.study.engine import Engine

PAPER_TABLES = {
    'inactive': {'milp_time_s': 430.89, 'tblp_time_s': 6.49, 'fuel_diff_pct': 0.23},
    'active': {'milp_time_s': 3237.80, 'tblp_time_s': 53.95, 'fuel_diff_pct': 0.33},
}
"""The paper's Tables 1 and 2 (their vehicle, YALMIP + CPLEX on an i7-6700HQ)."""

PAPER_SCAN_TIME_S = 297.0
"""The paper's battery-target scan time (Section 4.2)."""

MAX_POINTS = 10001
"""Most thresholds (and prices) ``jcurve`` evaluates; each is one LP."""

EB_MIN_ACTIVE = 0.4
"""E_b,min of ``compare``'s active case (the paper's Table 2)."""


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the study sub-commands."""
    p = sub.add_parser('compare', help="TB-LP against the MILP for the paper's two cases")
    add_vehicle_args(p)
    add_solver_args(p)
    p.add_argument(
        '--eb-start', type=fraction, default=0.5, help='E_b,0 = E_b,target (default 0.5)'
    )
    p.add_argument(
        '--eb-min-active',
        type=fraction,
        default=None,
        help=f'E_b,min of the active case, not with --all (default {EB_MIN_ACTIVE:g})',
    )
    p.add_argument(
        '--all',
        action='store_true',
        help='MILP, TB-LP, DP, ECMS and the relaxed-LP lower bound on one battery '
        'window (--eb-start, --eb-min), one table and one PNG',
    )
    p.add_argument(
        '--eb-min', type=fraction, default=None, help='E_b,min, only with --all (default 0)'
    )
    add_baseline_args(p)
    p.add_argument('--json', action='store_true', help='print one JSON object')
    add_output_args(p, 'the JSON (with --all: the PNG and the JSON)')
    p.set_defaults(handler=cmd_compare)

    p = sub.add_parser('scan', help="fuel against the battery target (the paper's Fig. 12)")
    add_vehicle_args(p)
    add_battery_args(p, target=False)
    add_solver_args(p)
    p.add_argument(
        '--targets',
        type=float_list,
        default=[round(-0.2 + 0.02 * i, 4) for i in range(21)],
        help='Delta E_b = target - start, fractions, comma-separated, e.g. '
        '--targets=-0.1,0,0.1 (write "=" when the list starts with a minus) '
        '(default: 21 values from -0.2 to 0.2)',
    )
    p.add_argument('--with-milp', action='store_true', help='also solve the MILP per target')
    add_engine_args(p, default='inline')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    add_output_args(p, 'the scan PNG and JSON')
    p.set_defaults(handler=cmd_scan)

    p = sub.add_parser(
        'jcurve', help="TPBVP objective J against the threshold (the paper's Fig. 9, measured)"
    )
    add_vehicle_args(p)
    add_battery_args(p)
    add_solver_args(p, threshold_rule=False)
    p.add_argument('--points', type=int, default=101, help='thresholds evaluated (default 101)')
    p.add_argument('--with-milp', action='store_true', help='mark the MILP optimum')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    add_output_args(p, 'the two PNGs and the JSON')
    p.set_defaults(handler=cmd_jcurve)


def cmd_compare(args: argparse.Namespace) -> int:
    """``hev-ems compare``: the paper's Tables 1-2 on our vehicle (``--all``: every method)."""
    if args.all:
        return cmd_compare_all(args)
    if args.eb_min is not None:
        raise ConfigError(
            f"--eb-min {args.eb_min:g} applies only with --all: compare runs the paper's "
            'inactive case (E_b,min = 0) and active case (--eb-min-active)'
        )
    check_baseline_args(args, 'compare (without --all)', ['milp', 'tblp'])
    active = EB_MIN_ACTIVE if args.eb_min_active is None else args.eb_min_active
    minimum = {'inactive': 0.0, 'active': active}
    cases: dict[str, BatteryWindow] = {}
    for case, eb_min in minimum.items():  # both windows are checked before anything runs
        try:
            cases[case] = BatteryWindow(start_frac=args.eb_start, min_frac=eb_min, max_frac=1.0)
        except ConfigError as err:
            raise ConfigError(f'the {case} case (E_b,min = {eb_min:g}): {err}') from err
    if not args.no_files:
        prepare_folder(args.out)
    loaded = {case: load_inputs(args, window) for case, window in cases.items()}
    # named after the cycle, as compare --all's files: another cycle's do not overwrite them
    json_name = f'{slug(loaded["inactive"].cycle.name)}-compare.json'
    if not args.no_files:
        check_names(args.out, [json_name])
    report: dict[str, Any] = {'cycle': loaded['inactive'].cycle.name, 'cases': {}}
    progress = Progress(len(cases) * 3, 'compare', enabled=not args.json)
    for case, window in cases.items():
        eb_min = window.min_frac
        inputs = loaded[case]
        runs: dict[str, StrategyResult] = {}
        runs['milp'] = solve_milp(
            inputs.maps,
            milp_backend(args),
            projected=milp_projected(args),
            formulation=Formulation(args.formulation),
            slack_penalty=args.k_eps,
            **inputs.bounds,
        )
        _check_reference(runs['milp'], f'compare, {case} case (E_b,min = {eb_min:g})', progress)
        progress.update(note=f'{case}: MILP')
        for rule in (ThresholdRule.PRICE, ThresholdRule.PAPER):
            opts = replace(tblp_options(args), rule=rule)
            runs[f'tblp-{rule.value}'] = tblp(
                inputs.maps, lp_backend(args), options=opts, **inputs.bounds
            )
            progress.update(note=f'{case}: TB-LP {rule.value}')
        milp = runs['milp']
        entry: dict[str, Any] = {
            'eb_min_frac': eb_min,
            'eb_start_frac': args.eb_start,
            'paper': PAPER_TABLES[case],
            'methods': {},
        }
        for name, res in runs.items():
            entry['methods'][name] = {
                **summary(res, inputs.vehicle, inputs.cycle),
                'fuel_diff_pct': _diff_pct(res, milp),
            }
        report['cases'][case] = entry
    progress.close()
    report['machine'] = _machine()
    if args.json:
        print_json(report)
    else:
        print(_compare_table(report))
    if not args.no_files:
        path = args.out / json_name
        with OutputSet(args.out) as files:
            write_json(files.path(path.name), report)
        if not args.json:
            print(f'\nwritten: {path}')
    return 0


ALL_METHODS: tuple[tuple[str, str, dict[str, str]], ...] = (
    ('MILP', 'milp', {}),
    ('TB-LP (price rule)', 'tblp', {'threshold_rule': 'price'}),
    ('TB-LP (paper rule)', 'tblp', {'threshold_rule': 'paper'}),
    ('DP', 'dp', {}),
    ('ECMS (best constant factor)', 'ecms', {'ecms_mode': 'best'}),
    ('ECMS (adaptive, causal)', 'ecms', {'ecms_mode': 'adaptive'}),
    ('relaxed LP (lower bound)', 'relaxed', {}),
)


def cmd_compare_all(args: argparse.Namespace) -> int:
    """``hev-ems compare --all``: every strategy on one cycle and battery window."""
    if args.eb_min_active is not None:
        raise ConfigError(
            f'--eb-min-active {args.eb_min_active:g} does not apply with --all, which runs one '
            'battery window: give its E_b,min with --eb-min'
        )
    methods = list(dict.fromkeys(method for _, method, _ in ALL_METHODS))
    check_baseline_args(args, 'compare --all', methods, ecms_modes=('best', 'adaptive'))
    eb_min = 0.0 if args.eb_min is None else args.eb_min
    window = BatteryWindow(start_frac=args.eb_start, min_frac=eb_min, max_frac=1.0)
    if not args.no_files:
        prepare_folder(args.out)
    inputs = load_inputs(args, window)
    stem = slug(inputs.cycle.name)
    if not args.no_files:
        check_names(args.out, [f'{stem}-compare-all.png', f'{stem}-compare-all.json'])
    cap = inputs.vehicle.battery.energy_capacity_j
    progress = Progress(len(ALL_METHODS), 'compare --all', enabled=not args.json)
    runs: dict[str, StrategyResult] = {}
    for label, method, overrides in ALL_METHODS:
        run_args = argparse.Namespace(**{**vars(args), **overrides})
        runs[label] = run_method(method, inputs, run_args)
        if method == 'milp':
            _check_reference(runs[label], 'compare --all', progress)
        progress.update(note=label)
    progress.close()
    ref = runs['MILP']
    # The battery-energy price TB-LP found values a final-energy difference in fuel.
    price = energy_price(runs['TB-LP (price rule)'].thresholds)
    target = inputs.bounds['target_energy_j']
    rows = []
    for label, res in runs.items():
        corrected = fuel_at_target_j(res.fuel_j, res.final_energy_j, target, price)
        rows.append(
            {
                **summary(res, inputs.vehicle, inputs.cycle),
                'method': label,
                'strategy': res.method,
                'fuel_diff_pct': _diff_pct(res, ref),
                'fuel_diff_at_target_pct': _pct(corrected, ref.fuel_j)
                if ref.has_solution
                else None,
            }
        )
    report = {
        'cycle': inputs.cycle.name,
        'eb_start_frac': args.eb_start,
        'eb_min_frac': eb_min,
        'rows': rows,
        'machine': _machine(),
    }
    if args.json:
        print_json(report)
    else:
        head = (
            f'{"method":<30}{"fuel [g]":>10}{"vs MILP":>10}{"at E_tgt":>10}{"starts":>8}'
            f'{"E_end":>8}{"time [s]":>10}  status'
        )
        print(f'{inputs.cycle.name}, E_b,0 = E_b,target = {args.eb_start:g}, E_b,min = {eb_min:g}')
        print(head)
        print('-' * len(head))
        for r in rows:
            d = r['fuel_diff_pct']
            c = r['fuel_diff_at_target_pct']
            print(
                f'{r["method"]:<30}{_g(r["fuel_g"]):>10}'
                f'{"-" if d is None or r["method"] == "MILP" else f"{d:+.3f}%":>10}'
                f'{"-" if c is None or r["method"] == "MILP" else f"{c:+.3f}%":>10}'
                f'{r["engine_starts"] if r["engine_starts"] is not None else "-":>8}'
                f'{_g(r["eb_final_frac"], ".4f"):>8}{r["solve_time_s"]:>10.3f}  {r["status"]}'
            )
        print(
            f'"at E_tgt": the final-energy difference valued at the battery-energy price '
            f'TB-LP found ({_g(price if math.isfinite(price) else None, ".3f")} J of fuel '
            'per J).'
        )
    if not args.no_files:
        from hev_ems.plotting import plot_battery_traces

        traces = {
            label: res.values['battery_energy_j']
            for label, res in runs.items()
            if res.has_solution
        }
        png, path = args.out / f'{stem}-compare-all.png', args.out / f'{stem}-compare-all.json'
        with OutputSet(args.out) as files:
            plot_battery_traces(
                files.path(png.name),
                traces,
                inputs.maps.time_step_s,
                cap,
                (window.min_frac, window.max_frac),
                f'{inputs.cycle.name}: battery energy of every strategy',
            )
            write_json(files.path(path.name), report)
        if not args.json:
            print(f'written: {png}, {path}')
    return 0


def _check_reference(milp: StrategyResult, what: str, progress: Progress) -> None:
    """Stop when the MILP, the reference of a comparison, has no slack-free solution.

    Raises:
        InfeasibleError: it is infeasible, needs slack, or found no solution in time.
    """
    if milp.has_solution and milp.status is not SolveStatus.INFEASIBLE:
        return
    progress.close()
    raise InfeasibleError(f'{what}: nothing to compare against: {_no_solution(milp, "milp")}')


def _diff_pct(res: StrategyResult, ref: StrategyResult) -> float | None:
    if not (res.has_solution and ref.has_solution):
        return None
    return _pct(res.fuel_j, ref.fuel_j)


def _pct(fuel_j: float, reference_j: float) -> float | None:
    """Fuel above the reference [%]; None where that is undefined (the reference burns none)."""
    if reference_j > 0.0:
        return (fuel_j / reference_j - 1.0) * 100.0
    return 0.0 if fuel_j == reference_j == 0.0 else None


def _compare_table(report: dict[str, Any]) -> str:
    lines: list[str] = []
    titles = {'inactive': 'Table 1: lower bound inactive', 'active': 'Table 2: lower bound active'}
    for case, entry in report['cases'].items():
        m = entry['methods']
        paper = entry['paper']
        lines.append(
            f'{titles[case]} (E_b,min = {entry["eb_min_frac"]:g}, E_b,0 = E_b,target = '
            f'{entry["eb_start_frac"]:g}), cycle {report["cycle"]}'
        )
        head = (
            f'{"":<28}{"MILP":>10}{"TB-LP price":>13}{"TB-LP paper":>13}'
            f'{"| paper, NEDC: MILP":>20}{"TB-LP":>9}'
        )
        lines.append(head)
        lines.append('-' * len(head))

        def t(name: str, m: dict[str, Any] = m) -> str:
            return f'{m[name]["solve_time_s"]:.3f}'

        def f(name: str, m: dict[str, Any] = m) -> str:
            v = m[name]['fuel_diff_pct']
            return 'n/a' if v is None else f'{v:+.3f}'

        lines.append(
            f'{"Computational time [s]":<28}{t("milp"):>10}{t("tblp-price"):>13}'
            f'{t("tblp-paper"):>13}{paper["milp_time_s"]:>20.2f}'
            f'{paper["tblp_time_s"]:>9.2f}'
        )
        lines.append(
            f'{"Fuel consumption diff. [%]":<28}{"-":>10}{f("tblp-price"):>13}'
            f'{f("tblp-paper"):>13}{"-":>20}{paper["fuel_diff_pct"]:>+9.2f}'
        )
        gap = m['milp']['mip_gap']
        lines.append(
            f'{"MILP fuel / gap / status":<28}{_g(m["milp"]["fuel_g"], ".1f")} g, '
            f'{"n/a" if gap is None else f"{100 * gap:.4f} %"}, {m["milp"]["status"]}'
        )
        lines.append('')
    lines.append(f'machine: {report["machine"]}')
    return '\n'.join(lines)


def _machine() -> str:
    from hev_ems.platform_info import describe

    return describe()


def cmd_scan(args: argparse.Namespace) -> int:
    """``hev-ems scan``: fuel against Delta E_b (Fig. 12).

    Raises:
        InfeasibleError: no target can be met (after the table and the files).
    """
    if args.eb_target is not None:
        raise ConfigError(
            f'--eb-target {args.eb_target:g} does not apply to scan: its targets are '
            '--eb-start + each Delta E_b of --targets'
        )
    check_solver_args(args, 'scan', ['tblp', 'milp'] if args.with_milp else ['tblp'])
    engine = engine_options(args)  # refuses --workers with scan's default, inline
    if not args.no_files:
        prepare_folder(args.out)
    base = load_inputs(args)
    stem = f'{slug(base.cycle.name)}-scan'  # named after the cycle: another cycle's is kept
    if not args.no_files:
        check_names(args.out, [f'{stem}.png', f'{stem}.json'])
    rows: list[dict[str, Any]] = []
    progress = Progress(len(args.targets), 'scan', enabled=not args.json)
    total_tblp = 0.0
    cases: list[tuple[int, Inputs, argparse.Namespace]] = []
    for delta in args.targets:
        target = args.eb_start + delta
        try:
            target_label = f'E_b,target = --eb-start {args.eb_start:g} + {delta:g}'
            window = BatteryWindow(
                start_frac=args.eb_start,
                target_frac=target,
                min_frac=args.eb_min,
                max_frac=args.eb_max,
                labels={'target_frac': target_label, 'target': target_label},
            )
        except ConfigError as err:
            raise ConfigError(f'--targets (Delta E_b = {delta:g}): {err}') from err
        inputs = Inputs(vehicle=base.vehicle, cycle=base.cycle, maps=base.maps, window=window)
        cases.append((len(cases), inputs, args))
    solved: dict[int, tuple[StrategyResult, StrategyResult | None]] = {}
    with Engine(engine) as eng:  # inline by default: a 21-target scan takes ~0.1 s
        for i, res, ref in eng.imap_unordered(_scan_target, cases):
            solved[i] = (res, ref)
            progress.update(note=f'Delta E_b {args.targets[i]:+.3f}')
    for i, delta in enumerate(args.targets):
        res, ref = solved[i]
        total_tblp += res.solve_time_s
        row: dict[str, Any] = {
            'delta_eb_frac': delta,
            'target_frac': args.eb_start + delta,
            'tblp': summary(res, base.vehicle, base.cycle),
        }
        if ref is not None:
            row['milp'] = summary(ref, base.vehicle, base.cycle)
            row['fuel_diff_pct'] = _diff_pct(res, ref)
        rows.append(row)
    progress.close()
    report = {
        'cycle': base.cycle.name,
        'eb_start_frac': args.eb_start,
        'rows': rows,
        'tblp_total_time_s': total_tblp,
        'paper_scan_time_s': PAPER_SCAN_TIME_S,
        'machine': _machine(),
    }
    if args.json:
        print_json(report)
    else:
        head = (f'{"Delta E_b":>10}{"TB-LP fuel [g]":>16}{"E_b,N":>8}{"status":>12}'
                f'{"time [s]":>10}')
        if args.with_milp:
            head += f'{"MILP fuel [g]":>15}{"diff [%]":>10}'
        print(head)
        for row in rows:
            t = row['tblp']
            line = (
                f'{row["delta_eb_frac"]:>+10.3f}{_g(t["fuel_g"]):>16}'
                f'{_g(t["eb_final_frac"], ".4f"):>8}{t["status"]:>12}'
                f'{t["solve_time_s"]:>10.3f}'
            )
            if args.with_milp:
                d = row['fuel_diff_pct']
                line += f'{_g(row["milp"]["fuel_g"]):>15}{"n/a" if d is None else f"{d:+.3f}":>10}'
            print(line)
        # the paper's scan (Fig. 12) is of NEDC, its number of targets not stated: a time to
        # compare with only for that cycle
        paper = (f' (paper: {PAPER_SCAN_TIME_S:g} s for its whole scan of NEDC, Fig. 12)'
                 if base.cycle.name == 'NEDC' else '')
        print(f'TB-LP total: {total_tblp:.2f} s for {len(rows)} targets{paper}')
    if not args.no_files:
        from hev_ems.plotting import plot_scan

        fuel = {'TB-LP': [_nan(r['tblp']['fuel_g']) for r in rows]}
        if args.with_milp:
            fuel['MILP'] = [_nan(r['milp']['fuel_g']) for r in rows]
        png = args.out / f'{stem}.png'
        with OutputSet(args.out) as files:
            plot_scan(
                files.path(png.name),
                args.targets,
                fuel,
                f'{base.cycle.name}: fuel against the battery target',
            )
            write_json(files.path(f'{stem}.json'), report)
        if not args.json:
            print(f'written: {png}, {args.out / f"{stem}.json"}')
    missed = [
        f'{row["delta_eb_frac"]:+g} ({row["tblp"]["status"]})'
        for row in rows
        if row['tblp']['status'] != SolveStatus.OPTIMAL.value
    ]
    if len(missed) == len(rows):
        raise InfeasibleError(
            f'scan: no target can be met without slack, Delta E_b = {", ".join(missed)}; '
            'the targets or bounds cannot be met'
        )
    if missed:
        warn(f'scan: {len(missed)} of {len(rows)} targets cannot be met without slack (their '
             f'fuel misses the target), Delta E_b = {", ".join(missed)}')
    return 0


def _scan_target(
    case: tuple[int, Inputs, argparse.Namespace],
) -> tuple[int, StrategyResult, StrategyResult | None]:
    """One target of ``scan``: TB-LP and, with --with-milp, the MILP (runs on a worker)."""
    i, inputs, args = case
    res = tblp(inputs.maps, lp_backend(args), options=tblp_options(args), **inputs.bounds)
    if not args.with_milp:
        return i, res, None
    ref = solve_milp(
        inputs.maps,
        milp_backend(args),
        projected=milp_projected(args),
        slack_penalty=args.k_eps,
        formulation=Formulation(args.formulation),
        **inputs.bounds,
    )
    return i, res, ref


def _g(value: float | None, spec: str = '.2f') -> str:
    return 'n/a' if value is None else format(value, spec)


def _nan(value: float | None) -> float:
    return math.nan if value is None else float(value)


def cmd_jcurve(args: argparse.Namespace) -> int:
    """``hev-ems jcurve``: J(b_th) and J(lambda) of the whole-cycle TPBVP."""
    if not 2 <= args.points <= MAX_POINTS:
        raise ConfigError(f'--points = {args.points} is outside [2, {MAX_POINTS}]')
    check_solver_args(args, 'jcurve', ['tblp', 'relaxed', 'milp'] if args.with_milp
                      else ['tblp', 'relaxed'])
    if args.threshold_rule != SOLVER_DEFAULTS['threshold_rule']:
        raise ConfigError(f'--threshold-rule {args.threshold_rule} does not apply: jcurve marks '
                          'the plans of both rules')
    if not args.no_files:
        prepare_folder(args.out)
    inputs = load_inputs(args)
    backend = lp_backend(args)
    b = inputs.bounds
    common = dict(
        initial_energy_j=b['initial_energy_j'],
        target_energy_j=b['target_energy_j'],
        slack_penalty=args.k_eps,
        formulation=Formulation(args.formulation),
    )
    maps = inputs.maps
    rlx = backend.solve(relaxed(maps, **common))
    b_rlx = np.asarray(rlx.values['engine_on'])
    template = scheduled(maps, maps.engine_available, **common)
    dt = maps.time_step_s
    progress = Progress(2 * args.points, 'jcurve', enabled=not args.json)

    def curve(schedules: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        j, ok = [], []
        for sched in schedules:
            sol = backend.solve(template.with_schedule(sched))
            j.append(sol.objective)
            ok.append(sol.slack_j(dt) <= SLACK_TOLERANCE_J)
            progress.update()
        return np.array(j), np.array(ok)

    th = np.linspace(0.0, float(b_rlx.max()), args.points)
    j_th, ok_th = curve([b_rlx >= x for x in th])
    tables = {m: candidates(maps, m, args.k_eps) for m in (EngineMode.ON, EngineMode.OFF)}
    lam0 = rlx.energy_price if math.isfinite(rlx.energy_price) else 2.5
    prices = np.linspace(0.5 * lam0, 2.0 * lam0, args.points)
    rows = slice(0, maps.steps)
    j_pr, ok_pr = curve([engine_advantage_w(tables, rows, p) < 0.0 for p in prices])
    progress.close()
    if not (ok_th.any() or ok_pr.any()):
        raise InfeasibleError(
            f'jcurve: none of the {th.size} thresholds and {prices.size} prices gives a schedule '
            'that meets the request and the battery target without slack; the target or '
            'bounds cannot be met'
        )
    marks: dict[str, float] = {}
    for rule in ThresholdRule:
        res = tblp(
            maps,
            backend,
            options=replace(tblp_options(args), rule=rule),
            **b,
        )
        marks[f'TB-LP {rule.value} rule'] = res.objective_j
    if args.with_milp:
        marks['MILP'] = solve_milp(
            maps,
            milp_backend(args),
            projected=milp_projected(args),
            formulation=Formulation(args.formulation),
            slack_penalty=args.k_eps,
            **b,
        ).objective_j
    # A method without a solution (e.g. the MILP at its time limit) has no mark.
    shown = {name: value for name, value in marks.items() if math.isfinite(value)}
    from hev_ems.plotting import plot_threshold_curve

    stem = slug(inputs.cycle.name)
    png1 = args.out / f'{stem}-jcurve-threshold.png'
    png2 = args.out / f'{stem}-jcurve-price.png'
    data = {
        'threshold': th.tolist(),
        'objective_threshold': j_th.tolist(),
        'feasible_threshold': ok_th.tolist(),
        'price': prices.tolist(),
        'objective_price': j_pr.tolist(),
        'feasible_price': ok_pr.tolist(),
        'marks': marks,
        'files': [] if args.no_files else [str(png1), str(png2),
                                           str(args.out / f'{stem}-jcurve.json')],
    }
    if not args.no_files:
        with OutputSet(args.out) as files:
            plot_threshold_curve(
                files.path(png1.name),
                th,
                j_th,
                ok_th,
                shown,
                'threshold b_th on b_e^rlx',
                f'{inputs.cycle.name}: J(b_th)',
            )
            plot_threshold_curve(
                files.path(png2.name),
                prices,
                j_pr,
                ok_pr,
                shown,
                'battery-energy price lambda [-]',
                f'{inputs.cycle.name}: J(lambda), price rule',
            )
            write_json(files.path(f'{stem}-jcurve.json'), data)
    if args.json:
        print_json(data)
    else:
        print(
            f'J(b_th): {ok_th.sum()} of {th.size} thresholds feasible; best J '
            f'{_best_mj(j_th, ok_th)}'
        )
        print(
            f'J(lambda): {ok_pr.sum()} of {prices.size} prices feasible; best J '
            f'{_best_mj(j_pr, ok_pr)}'
        )
        for name, value in marks.items():
            print(f'{name}: J = {value / 1e6:.4f} MJ' if name in shown else f'{name}: no solution')
        if data['files']:
            print(f'written: {", ".join(data["files"])}')
    return 0


def _best_mj(objective_j: np.ndarray, feasible: np.ndarray) -> str:
    """The lowest feasible J in MJ, or n/a."""
    return f'{objective_j[feasible].min() / 1e6:.4f} MJ' if feasible.any() else 'n/a'
