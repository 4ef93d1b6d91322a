"""Offline sub-command ``solve`` and the methods it runs (shared with the studies)."""

from __future__ import annotations

import argparse
import time
from collections.abc import Collection
from dataclasses import replace
from pathlib import Path
from typing import Any

from hev_ems.algorithms.dp import DEFAULT_GRID_POINTS, MAX_GRID_POINTS, DpOptions, dp
from hev_ems.algorithms.ecms import (
    DEFAULT_FACTOR,
    MODE_CHOICES,
    EcmsMode,
    EcmsOptions,
    best_constant_factor,
    ecms,
)
from hev_ems.algorithms.reference import bounded_problem, solve_milp, solve_relaxed
from hev_ems.algorithms.tblp import tblp
from hev_ems.backends import BackendName, make_backend
from hev_ems.backends.highs import WRITE_SUFFIXES
from hev_ems.cli.common import (
    Inputs,
    OutputSet,
    add_battery_args,
    add_output_args,
    add_solver_args,
    add_vehicle_args,
    check_names,
    check_solver_args,
    fraction,
    load_inputs,
    lp_backend,
    milp_backend,
    milp_projected,
    out_file,
    prepare_file,
    prepare_folder,
    print_json,
    tblp_options,
    write_json,
)
from hev_ems.errors import ConfigError, InfeasibleError
from hev_ems.problems import (
    MAX_SLACK_PENALTY,
    TERMINAL_SLACK_WEIGHT,
    EnergyProblem,
    FinalEnergy,
    Formulation,
    scheduled,
)
from hev_ems.report import summary, write_csv
from hev_ems.results import SLACK_TOLERANCE_J, StrategyResult
from hev_ems.solution import SolveStatus


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the offline sub-commands."""
    p = sub.add_parser(
        'solve', help='solve one cycle with TB-LP, the MILP, the relaxed LP, DP or ECMS'
    )
    add_vehicle_args(p)
    add_battery_args(p)
    add_solver_args(p)
    p.add_argument(
        '--method',
        choices=list(METHODS),
        default='tblp',
        help='tblp (default), milp (global reference), relaxed (lower bound), '
        'dp (dynamic programming), ecms (causal)',
    )
    add_baseline_args(p)
    p.add_argument(
        '--final-energy',
        choices=[f.value for f in FinalEnergy],
        default=FinalEnergy.AT_LEAST.value,
        help='at-least (default: E_b,N >= E_b,target, a surplus no plan can use stays in the '
        "battery) or exact (the paper's Eq. 25; a target that only dissipation could reach is "
        'an error); tblp, milp and relaxed (a dp or ecms run that ends short of the target is '
        'infeasible, a surplus stays)',
    )
    p.add_argument('--json', action='store_true', help='print one JSON object (keys in README)')
    add_output_args(p, 'the trajectory CSV, PNG and JSON')
    p.add_argument(
        '--write-model',
        type=out_file,
        default=None,
        metavar='FILE.mps|FILE.lp',
        help='also write the solved problem for other solvers (for tblp: the LP '
        'with the final engine schedule and the path bounds)',
    )
    p.set_defaults(handler=cmd_solve)


METHODS = ('tblp', 'milp', 'relaxed', 'dp', 'ecms')

MAX_THRESHOLDS_SHOWN = 8
"""Thresholds the text report lists (a run split into 187 parts printed them all)."""


def dp_grid(text: str) -> int:
    """Argparse type: DP grid points, in the range DP accepts."""
    try:
        value = int(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f'{text!r} is not an integer') from err
    if not 3 <= value <= MAX_GRID_POINTS:
        raise argparse.ArgumentTypeError(f'{text} is outside [3, {MAX_GRID_POINTS}]')
    return value


def ecms_factor(text: str) -> float:
    """Argparse type: an ECMS equivalence factor, in the range ECMS accepts."""
    value = fraction(text)
    limits = EcmsOptions()
    if not limits.min_factor <= value <= limits.max_factor:
        raise argparse.ArgumentTypeError(
            f'{text} is outside [{limits.min_factor:g}, {limits.max_factor:g}]'
        )
    return value


def add_baseline_args(p: argparse.ArgumentParser) -> None:
    """Options of the DP and ECMS baselines (None where not given, see check_baseline_args)."""
    g = p.add_argument_group('baselines')
    g.add_argument(
        '--dp-grid',
        type=dp_grid,
        default=None,
        help=f'DP battery-energy grid points, 3 to {MAX_GRID_POINTS} '
        f'(default {DEFAULT_GRID_POINTS})',
    )
    g.add_argument(
        '--ecms-mode',
        choices=list(MODE_CHOICES),
        default=None,
        help='ECMS equivalence factor: best constant (found by bisection, '
        'non-causal tuning; default), constant (--ecms-factor) or adaptive (PI)',
    )
    g.add_argument(
        '--ecms-factor',
        type=ecms_factor,
        default=None,
        help="ECMS constant factor (--ecms-mode constant) or the PI law's s0 (adaptive) "
        f'(default {DEFAULT_FACTOR:g})',
    )


def check_baseline_args(
    args: argparse.Namespace,
    command: str,
    methods: Collection[str],
    ecms_modes: Collection[str] | None = None,
) -> None:
    """Reject a baseline option that no method of the run reads (it would be ignored).

    Args:
        args: the arguments.
        command: the command, for the message.
        methods: the methods the command runs.
        ecms_modes: the ECMS modes it runs whatever --ecms-mode says (None: that of
            --ecms-mode).

    Raises:
        ConfigError: an option does not apply (a solver option too: ``check_solver_args``).
    """
    check_solver_args(args, command, methods)
    for flag, value, method in (
        ('--dp-grid', args.dp_grid, 'dp'),
        ('--ecms-mode', args.ecms_mode, 'ecms'),
        ('--ecms-factor', args.ecms_factor, 'ecms'),
    ):
        if value is not None and method not in methods:
            raise ConfigError(
                f'{flag} {value} does not apply: {command} runs {", ".join(methods)}, not {method}'
            )
    if ecms_modes is not None and args.ecms_mode is not None:
        raise ConfigError(
            f'--ecms-mode {args.ecms_mode} does not apply: {command} runs ECMS in the modes '
            f'{" and ".join(ecms_modes)}'
        )
    modes = ecms_modes or [ecms_mode(args)]
    if args.ecms_factor is not None and 'ecms' in methods and set(modes) == {'best'}:
        raise ConfigError(
            f'--ecms-factor {args.ecms_factor:g} does not apply to --ecms-mode best (the '
            'default), which finds the constant factor by bisection; give --ecms-mode '
            "constant (the factor) or adaptive (the PI law's s0)"
        )


def ecms_mode(args: argparse.Namespace) -> str:
    """The ECMS mode of --ecms-mode, or its default."""
    return args.ecms_mode or 'best'


def run_method(method: str, inputs: Inputs, args: argparse.Namespace) -> StrategyResult:
    """Solve one cycle with one method."""
    formulation = Formulation(args.formulation)
    if method in ('dp', 'ecms'):
        return run_baseline(method, inputs, args)
    final = FinalEnergy(getattr(args, 'final_energy', FinalEnergy.AT_LEAST.value))
    if method == 'tblp':
        return tblp(inputs.maps, lp_backend(args), options=tblp_options(args),
                    final_energy=final, **inputs.bounds)
    if method == 'milp':
        return solve_milp(
            inputs.maps,
            milp_backend(args),
            projected=milp_projected(args),
            formulation=formulation,
            slack_penalty=args.k_eps,
            final_energy=final,
            **inputs.bounds,
        )
    return solve_relaxed(
        inputs.maps,
        lp_backend(args),
        formulation=formulation,
        slack_penalty=args.k_eps,
        final_energy=final,
        **inputs.bounds,
    )


def run_baseline(method: str, inputs: Inputs, args: argparse.Namespace) -> StrategyResult:
    """DP or ECMS on the exact model."""
    if method == 'dp':
        grid = DEFAULT_GRID_POINTS if args.dp_grid is None else args.dp_grid
        return dp(inputs.maps, options=DpOptions(grid_points=grid), **inputs.bounds)
    cap = inputs.vehicle.battery.energy_capacity_j
    factor = DEFAULT_FACTOR if args.ecms_factor is None else args.ecms_factor
    if ecms_mode(args) == 'adaptive':
        opts = EcmsOptions(mode=EcmsMode.ADAPTIVE, factor=factor)
    elif ecms_mode(args) == 'constant':
        opts = EcmsOptions(mode=EcmsMode.CONSTANT, factor=factor)
    else:
        started = time.perf_counter()
        factor = best_constant_factor(inputs.maps, **inputs.bounds)
        result = ecms(
            inputs.maps,
            options=EcmsOptions(mode=EcmsMode.CONSTANT, factor=factor),
            capacity_j=cap,
            **inputs.bounds,
        )
        return replace(result, solve_time_s=time.perf_counter() - started)
    return ecms(inputs.maps, options=opts, capacity_j=cap, **inputs.bounds)


def model_of(
    method: str, result: StrategyResult, inputs: Inputs, args: argparse.Namespace
) -> EnergyProblem:
    """The problem whose optimum ``result.objective_j`` is (what --write-model writes).

    For tblp, dp and ecms: the LP with the method's engine schedule and the path bounds (for
    dp and ecms its optimum is at most their fuel: the LP re-optimises the power split).
    """
    formulation = Formulation(args.formulation)
    final = FinalEnergy(args.final_energy)
    if method in ('tblp', 'dp', 'ecms'):
        return scheduled(
            inputs.maps,
            result.engine_on,
            formulation=formulation,
            slack_penalty=args.k_eps,
            final_energy=final,
            **inputs.bounds,
        )
    return bounded_problem(
        method, inputs.maps, formulation=formulation, slack_penalty=args.k_eps,
        final_energy=final, **inputs.bounds
    )


def cmd_solve(args: argparse.Namespace) -> int:
    """``hev-ems solve``."""
    if args.write_model is not None and args.write_model.suffix.lower() not in WRITE_SUFFIXES:
        raise ConfigError(
            f'--write-model {args.write_model}: the file name must end in '
            f'{" or ".join(WRITE_SUFFIXES)}'
        )
    check_baseline_args(args, 'solve --method ' + args.method, [args.method])
    if args.method in ('dp', 'ecms') and args.final_energy == FinalEnergy.EXACT.value:
        # they end at or above the target; an exact request was silently run as at-least
        raise ConfigError(f'--final-energy exact does not apply to {args.method}: it ends at '
                          'or above the target (at-least); an exact final energy is for tblp, '
                          'milp and relaxed')
    if args.write_model is not None:
        prepare_file(args.write_model, '--write-model')
    out: Path = args.out
    if not args.no_files:
        prepare_folder(out)
    inputs = load_inputs(args)
    stem = f'{slug(inputs.cycle.name)}-{args.method}'
    if not args.no_files:
        check_names(out, [f'{stem}.csv', f'{stem}.png', f'{stem}.json'])
    result = run_method(args.method, inputs, args)
    data = summary(result, inputs.vehicle, inputs.cycle)
    # The problem solved, so that a JSON file alone says what its numbers are for.
    window = inputs.window
    data.update(eb_start_frac=window.start_frac, eb_target_frac=window.target,
                eb_min_frac=window.min_frac, eb_max_frac=window.max_frac,
                final_energy=args.final_energy)
    if not result.has_solution:
        if args.json:  # the status as every method's --json gives it, then the reason
            print_json({**data, 'files': {}})
        raise InfeasibleError(_no_solution(result, args.method, ecms_mode(args),
                                            args.final_energy))
    files: dict[str, str] = {}
    if args.write_model is not None:
        make_backend(BackendName.HIGHS).write_model(  # type: ignore[attr-defined]
            model_of(args.method, result, inputs, args), args.write_model
        )
        files['model'] = str(args.write_model)
    if not args.no_files:
        files.update(
            csv=str(out / f'{stem}.csv'),
            png=str(out / f'{stem}.png'),
            json=str(out / f'{stem}.json'),
        )
    data['files'] = files
    if not args.no_files:
        _write_files(out, stem, result, inputs, args, data)
    if args.json:
        print_json(data)
    else:
        _print_summary(data)
    if result.status in (SolveStatus.INFEASIBLE, SolveStatus.NOT_REALIZABLE):
        raise InfeasibleError(_no_solution(result, args.method, ecms_mode(args),
                                            args.final_energy)
                              + _penalty_hint(result, args.method, inputs, args))
    return 0


def _write_files(
    out: Path,
    stem: str,
    result: StrategyResult,
    inputs: Inputs,
    args: argparse.Namespace,
    data: dict[str, Any],
) -> None:
    """The CSV, PNG and JSON of one result, as one set (all new, or none replaced)."""
    from hev_ems.plotting import plot_solution

    def fmt(value: float | None, spec: str) -> str:
        return 'n/a' if value is None else format(value, spec)

    title = (
        f'{inputs.cycle.name}: {args.method}, fuel {fmt(data["fuel_g"], ".1f")} g '
        f'({fmt(data["fuel_l_per_100km"], ".2f")} l/100 km)'
    )
    with OutputSet(out) as files:
        write_csv(files.path(f'{stem}.csv'), result, inputs.maps, inputs.cycle)
        plot_solution(
            files.path(f'{stem}.png'),
            result,
            inputs.maps,
            inputs.cycle,
            inputs.vehicle.battery.energy_capacity_j,
            (inputs.window.min_frac, inputs.window.max_frac),
            title,
        )
        write_json(files.path(f'{stem}.json'), data)


def _no_solution(result: StrategyResult, method: str, mode: str = 'best',
                 final_energy: str = FinalEnergy.AT_LEAST.value) -> str:
    """The error line of a result without a usable solution (``mode``: ECMS's)."""
    if result.status is SolveStatus.NOT_REALIZABLE and result.plant_check is not None:
        # The LPs' battery loss is a relaxation: where energy must go (a full battery, or an
        # exact target below what the drive regenerates) they throw it away, each step at most
        # what its motor can brake away (max_internal_power_w); a plan that still fails is a
        # fault of the realisation or of a solver's tolerance.
        hint = ('the LP threw energy away inside its battery model, where less regeneration '
                'or the motor against the brakes is the physical way: a battery at E_b,max or '
                'an exact target below what the drive regenerates needs it; DP (--method dp) '
                'plans it on the plant'
                + (', or --final-energy at-least' if final_energy == FinalEnergy.EXACT.value
                   else ', or raise --eb-max'))
        return (f'{method}: the plan is not a vehicle trajectory: '
                f'{result.plant_check.reason()}; {hint}')

    if result.status is SolveStatus.INFEASIBLE and result.has_solution and method == 'ecms':
        short_j = float(result.values['terminal_slack_j'][0])
        unmet_j = result.slack_j - short_j
        parts = ([f'ends {short_j / 1e3:.1f} kJ short of the battery target'] if short_j > 0.0
                 else []) + ([f'leaves {unmet_j / 1e3:.1f} kJ of the request unmet']
                             if unmet_j > SLACK_TOLERANCE_J else [])
        hint = ('' if short_j <= 0.0 else ' (even with the largest factor: the target cannot '
                'be reached)' if mode == 'best' else ' (a causal controller does not aim at a '
                'final target; --ecms-mode best, the default, tunes its factor to reach it)')
        return f'ecms: the run {" and ".join(parts) or "leaves the battery bounds"}{hint}'
    check = result.plant_check
    if (result.status is SolveStatus.INFEASIBLE and result.has_solution
            and result.slack_j <= SLACK_TOLERANCE_J and check is not None
            and check.bound_violation_j > check.bound_tolerance_j):
        return (f'{method}: no engine schedule keeps the battery within its bounds (it leaves '
                f'them by {check.bound_violation_j / 1e3:.1f} kJ); the bounds cannot be met')
    if result.status is SolveStatus.INFEASIBLE and result.has_solution:
        return (
            f'{method}: no engine schedule meets the request and the battery target without '
            f'slack ({result.slack_j / 1e3:.1f} kJ short); the target or bounds cannot be met'
        )
    if result.status is SolveStatus.INFEASIBLE:
        return f'{method}: the problem is infeasible: the battery target or bounds cannot be met'
    return f'{method}: no solution ({result.status.value})'


def _penalty_hint(result: StrategyResult, method: str, inputs: Inputs,
                  args: argparse.Namespace) -> str:
    """'; ...' when the target was missed only because its shortfall was priced too low.

    The final-energy shortfall costs k_T = k_eps / 10 J of fuel per J. A vehicle whose battery
    energy costs more fuel than that (low efficiencies) gives up the target although it could
    reach it; the relaxed LP with a 100 times larger k_eps tells (a few ms).
    """
    if method not in ('tblp', 'relaxed') or result.status is not SolveStatus.INFEASIBLE \
            or not result.has_solution or args.k_eps >= MAX_SLACK_PENALTY:
        return ''
    short_j = float(result.values['terminal_slack_j'][0])
    if short_j <= SLACK_TOLERANCE_J:
        return ''
    larger = min(100.0 * args.k_eps, MAX_SLACK_PENALTY)
    probe = solve_relaxed(inputs.maps, lp_backend(args), slack_penalty=larger,
                          final_energy=FinalEnergy(args.final_energy), **inputs.bounds)
    if not probe.has_solution or probe.slack_j > SLACK_TOLERANCE_J:
        return ''
    return (f'; but the relaxed LP meets the target with --k-eps {larger:g}: the shortfall was '
            f'priced at k_T = k_eps / 10 = {args.k_eps * TERMINAL_SLACK_WEIGHT:g} J of fuel per '
            "J, less than this vehicle's battery energy costs; rerun with --k-eps "
            f'{larger:g}')


def slug(name: str) -> str:
    """A file-name-safe lower-case form of a cycle name."""
    return ''.join(c if c.isalnum() or c in '-_' else '-' for c in name).strip('-').lower()


BRAKED_AWAY_SHOWN_J = 1e3
"""Battery energy thrown away (braked) above which the summary names it [J]."""


def _braked_away(d: dict[str, Any]) -> list[str]:
    """A summary line for battery energy the plan brakes away (a full battery, an exact target)."""
    check = d.get('plant_check') or {}
    waste = check.get('realised_waste_j', 0.0)
    if waste <= BRAKED_AWAY_SHOWN_J:
        return []
    return [f'braked away     {waste / 1e3:.1f} kJ of battery energy (less regeneration, or '
            'the motor against the brakes: the battery had no room, or the exact target lies '
            'below what the drive regenerates)']


def _print_summary(d: dict[str, Any]) -> None:
    def fmt(value: Any, spec: str) -> str:
        return 'n/a' if value is None else format(value, spec)

    lines = [
        f'cycle           {d["cycle"]} ({d["distance_km"]:.2f} km)',
        f'method          {d["method"]} ({d["backend"]})',
        f'status          {d["status"]}',
        f'fuel            {fmt(d["fuel_g"], ".1f")} g, '
        f'{fmt(d["fuel_l_per_100km"], ".3f")} l/100 km',
        f'engine starts   {fmt(d["engine_starts"], "d")}'
        + (' (a fractional b_e: a bound, not a schedule)'
           if d['engine_starts'] is None and d['fuel_g'] is not None else ''),
        f'final battery   {fmt(d["eb_final_frac"], ".4f")} of capacity',
        *_braked_away(d),
        f'solve time      {d["solve_time_s"]:.3f} s',
        f'LP solves       {d["lp_solves"]}'
        + (' (the projected MILP, then the scheduled LP at its schedule)'
           if d['method'] == 'milp' and d['lp_solves'] == 2 else ''),
    ]
    if d['method'] == 'milp':
        lines.append(
            f'MILP gap        {fmt(None if d["mip_gap"] is None else 100 * d["mip_gap"], ".4f")} %'
        )
    if d['method'] == 'tblp':
        shown = [fmt(t, '.4g') for t in d['thresholds'][:MAX_THRESHOLDS_SHOWN]]
        more = len(d['thresholds']) - len(shown)
        lines.append(
            f'MPBVP parts     {len(d["segments"])}, thresholds ' + ', '.join(shown)
            + (f', ... ({more} more in --json)' if more > 0 else '')
        )
    for name, path in d.get('files', {}).items():
        lines.append(f'{name:<15} {path}')
    print('\n'.join(lines))
