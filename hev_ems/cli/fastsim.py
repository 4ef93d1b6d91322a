"""Sub-commands ``vehicle import-fastsim`` and ``fastsim-compare`` (FASTSim is an extra)."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

from hev_ems.cli.common import (
    FASTSIM_PREFIX,
    Inputs,
    OutputSet,
    add_output_args,
    add_solver_args,
    cycle_spec,
    info,
    out_file,
    prepare_file,
    prepare_folder,
    print_json,
    warn,
    write_json,
)
from hev_ems.cli.offline import add_baseline_args, check_baseline_args, run_method, slug
from hev_ems.errors import ConfigError, CycleError
from hev_ems.fastsim.fits import FitRule
from hev_ems.fastsim.vehicle import DEFAULT_SEGMENTS, MAX_FIT_SEGMENTS, default_segments
from hev_ems.powertrain.config import load_vehicle
from hev_ems.powertrain.cycles import BUILTIN_CYCLES, Cycle
from hev_ems.units import J_PER_KWH


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``vehicle import-fastsim`` and ``fastsim-compare``."""
    p = sub.add_parser('vehicle', help='vehicle files: import one from FASTSim')
    vsub = p.add_subparsers(dest='vehicle_command', metavar='COMMAND')
    vsub.required = True
    q = vsub.add_parser(
        'import-fastsim',
        help='build an hev_ems vehicle from a FASTSim 3 HEV (a shipped name or a YAML file)',
    )
    q.add_argument('source', metavar='NAME|FILE.yaml', help='e.g. prius, sonata, or a file')
    q.add_argument('--out', type=out_file, required=True, help='the hev_ems vehicle YAML to write')
    add_fit_arg(q)
    add_min_on_arg(q)
    q.set_defaults(handler=cmd_import)

    p = sub.add_parser(
        'fastsim-compare',
        help="FASTSim's own controller against MILP, TB-LP, DP and ECMS on the imported vehicle",
    )
    p.add_argument(
        '--vehicle', required=True,
        help='FASTSim vehicle: prius, sonata, a part of a shipped name, or a FASTSim 3 vehicle '
             'file (.yaml; an hev_ems vehicle file is not one)'
    )
    p.add_argument(
        '--cycle',
        type=cycle_spec,
        default='udds',
        help="udds or hwfet (FASTSim's, also as fastsim:NAME), a built-in cycle (nedc, ece15, "
        '...) or a CSV file (default udds)',
    )
    p.add_argument(
        '--methods',
        default='milp,tblp,dp,ecms',
        help='comma-separated hev_ems methods, any of milp, tblp, dp, ecms (default all four)',
    )
    add_fit_arg(p)
    add_min_on_arg(p)
    add_solver_args(p)
    add_baseline_args(p)
    p.add_argument('--json', action='store_true', help='print one JSON object')
    add_output_args(p, 'the PNG and JSON')
    p.set_defaults(handler=cmd_compare)


def add_fit_arg(p: argparse.ArgumentParser) -> None:
    """--fit and --segments."""
    p.add_argument(
        '--fit',
        choices=[r.value for r in FitRule],
        default=FitRule.HULL.value,
        help='fit of each map: hull (lines of the lower convex envelope: never above '
        "FASTSim's curve; default) or lsq (one least-squares segment, intercept >= 0)",
    )
    p.add_argument(
        '--segments',
        type=int,
        default=None,
        metavar='K',
        help=f'most affine segments per map, base line included, 1 to {MAX_FIT_SEGMENTS} '
        f'(default {DEFAULT_SEGMENTS} with hull, 1 with lsq; 1: a Willans line and constant '
        'efficiencies, as before convex maps)',
    )


def add_min_on_arg(p: argparse.ArgumentParser) -> None:
    """--min-on-time."""
    p.add_argument(
        '--min-on-time',
        type=float,
        default=None,
        metavar='S',
        help="the engine's minimum on-time in seconds, engine.min_on_time_s (default: that of "
        "FASTSim's controller, RGWDB fc_min_time_on_seconds: 5 s on the Prius Two, 12.72 s on "
        "the Sonata Hybrid; a rule of FASTSim's controller, kept so that the optimum obeys what "
        "FASTSim's controller obeys; 0: none)",
    )


def fit_segments_arg(args: argparse.Namespace) -> int:
    """The segments K of --segments, or the fit rule's default."""
    rule = FitRule(args.fit)
    return default_segments(rule) if args.segments is None else int(args.segments)


def cmd_import(args: argparse.Namespace) -> int:
    """``hev-ems vehicle import-fastsim``."""
    from hev_ems.fastsim import adapter
    from hev_ems.fastsim.vehicle import import_vehicle, report_lines

    out: Path = prepare_file(args.out, '--out')
    source = Path(args.source)
    if source.is_file() and out.exists() and out.samefile(source):
        raise ConfigError(f'--out {out} is the FASTSim file being imported: it would be '
                          'overwritten; choose another name')
    segments = fit_segments_arg(args)
    imported = import_vehicle(
        adapter.vehicle_data(args.source),
        air_density_kg_m3=adapter.air_density_kg_m3(),
        rule=FitRule(args.fit),
        segments=segments,
        min_on_time_s=args.min_on_time,
    )
    lines = report_lines(imported)
    asked = '' if args.min_on_time is None else f' --min-on-time {args.min_on_time:g}'
    header = [f'# hev_ems vehicle imported from FASTSim 3 ({args.source}) by hev-ems vehicle '
              f'import-fastsim --fit {args.fit} --segments {segments}{asked}.']
    header += ['# ' + line for line in lines]
    text = '\n'.join(header) + '\n' + yaml.safe_dump(
        imported.params.to_dict(), sort_keys=False, width=99, default_flow_style=None
    )
    with OutputSet(out.parent) as files:
        temp = files.path(out.name)
        temp.write_text(text, encoding='utf-8')
        try:
            load_vehicle(temp)  # what is written loads with the normal loader
        except ConfigError as err:
            raise ConfigError(f'--out {out}: the vehicle written does not load: {err}') from err
    print('\n'.join(lines))
    print(f'wrote    {out}')
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    """``hev-ems fastsim-compare``."""
    from hev_ems.fastsim.compare import METHODS, compare

    methods = list(dict.fromkeys(m.strip() for m in args.methods.split(',') if m.strip()))
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise ConfigError(f'--methods {args.methods!r}: choose from {", ".join(METHODS)}')
    check_baseline_args(args, 'fastsim-compare', methods)
    if not args.no_files:
        prepare_folder(args.out)
    cycle = compare_cycle(args.cycle)
    if cycle.speed_m_s[0] > 0.0:
        warn(f'{cycle.name} starts at {cycle.speed_m_s[0]:g} m/s: FASTSim starts every drive at '
             'rest and does not use the first speed, hev_ems starts at it, so the two drives '
             'differ in the first step')
    result = compare(args.vehicle, cycle, runner(args), methods, FitRule(args.fit),
                     fit_segments_arg(args), args.min_on_time)
    data = as_dict(result)
    if not args.no_files:
        from hev_ems.plotting import plot_fastsim_compare

        # a file's own name, so that an edited copy does not overwrite the shipped vehicle's
        source = Path(args.vehicle)
        name = source.stem if source.is_file() else result.vehicle.params.name.split(' (')[0]
        stem = f'fastsim-{slug(name)}-{slug(cycle.name)}'
        png, path = args.out / f'{stem}.png', args.out / f'{stem}.json'
        with OutputSet(args.out) as files:
            plot_fastsim_compare(
                files.path(png.name),
                [r.label for r in result.rows],
                [r.fuel_l_per_100km for r in result.rows],
                [r.at_target_l_per_100km for r in result.rows],
                [r.recost_l_per_100km for r in result.rows],
                [(r.battery_change_j - result.rows[0].battery_change_j) / (J_PER_KWH / 1e3)
                 for r in result.rows],
                (result.fastsim_tractive_j_per_km, result.tractive_j_per_km),
                f'{data["vehicle"]} on {cycle.name} ({args.fit} fit, K = {data["segments"]})',
            )
            write_json(files.path(path.name), data)
        data['files'] = {'png': str(png), 'json': str(path)}
    if args.json:
        print_json(data)
    else:
        print('\n'.join(summary_lines(data)))
    return 0


def compare_cycle(spec: str) -> Cycle:
    """The cycle of ``fastsim-compare --cycle``.

    Raises:
        CycleError: it is none of the cycles fastsim-compare takes, or is invalid.
    """
    from hev_ems.fastsim import adapter
    from hev_ems.fastsim.compare import comparison_cycle

    key = spec.strip().lower()
    fastsim_names = adapter.cycle_names()
    path = Path(spec)
    known = key.removeprefix(FASTSIM_PREFIX) in fastsim_names or key in BUILTIN_CYCLES
    if not known and path.suffix.lower() != '.csv' and not path.exists():
        raise CycleError(
            f"--cycle {spec!r}: unknown cycle: give one of FASTSim's "
            f'{", ".join(fastsim_names)} (also as {FASTSIM_PREFIX}NAME), a built-in cycle '
            f'({", ".join(BUILTIN_CYCLES)}) or a CSV file path'
        )
    return comparison_cycle(spec)


def runner(args: argparse.Namespace) -> Callable[..., Any]:
    """Solve one method with the solver and baseline options of ``args`` (as ``solve`` does)."""

    def run(method: str, imported: Any, cycle: Any, maps: Any, window: Any) -> Any:
        info(f'{method} on {cycle.name} ...', args.json)
        inputs = Inputs(vehicle=imported.params, cycle=cycle, maps=maps, window=window)
        return run_method(method, inputs, args)

    return run


def _num(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def as_dict(c: Any) -> dict[str, Any]:
    """The comparison as plain data (the --json keys)."""
    return {
        'vehicle': c.vehicle.params.name.split(' (')[0],
        'fit': c.vehicle.rule.value,
        'segments': c.vehicle.segments,
        'min_on_time_s': c.vehicle.params.engine.min_on_time_s,
        'min_on_steps': c.maps.min_on_steps,
        'notes': list(c.vehicle.notes) + list(c.drive.notes),
        'cycle': c.cycle.name,
        'distance_km': c.cycle.distance_m / 1e3,
        'tractive_wh_per_km': c.tractive_j_per_km / 3600.0,
        'fastsim_tractive_wh_per_km': c.fastsim_tractive_j_per_km / 3600.0,
        'tractive_rel_diff': c.tractive_rel_diff,
        'battery_change_kwh': c.drive.battery_change_j / J_PER_KWH,
        'eb_start_frac': c.window.start_frac,
        'eb_target_frac': c.window.target,
        'fit_errors': {
            f.name: {
                'max_rel': f.error.max_rel,
                'rms_rel': f.error.rms_rel,
                'loaded_max_rel': f.loaded_error.max_rel,
                'loaded_rms_rel': f.loaded_error.rms_rel,
                'lines': len(f.segments),
            }
            for f in c.vehicle.fits
        },
        'rows': [
            {
                'label': r.label,
                'fuel_l_per_100km': _num(r.fuel_l_per_100km),
                'at_target_l_per_100km': _num(r.at_target_l_per_100km),
                'recost_l_per_100km': _num(r.recost_l_per_100km),
                'engine_starts': r.engine_starts,
                'battery_change_kwh': _num(r.battery_change_j / J_PER_KWH),
                'saving': _num(r.saving),
                'solve_time_s': _num(r.solve_time_s),
                'status': r.status,
            }
            for r in c.rows
        ],
    }


def summary_lines(d: dict[str, Any]) -> list[str]:
    """The printed table."""
    def fmt(value: Any, spec: str) -> str:
        return 'n/a' if value is None else format(value, spec)

    lines = [
        f'vehicle   {d["vehicle"]} ({d["fit"]} fit, {d["segments"]} segments per map)',
        f'cycle     {d["cycle"]} ({d["distance_km"]:.2f} km)',
        f'min on    {d["min_on_time_s"]:g} s, {d["min_on_steps"]} '
        f'{"step" if d["min_on_steps"] == 1 else "steps"}, for every method',
        *(f'note      {n}' for n in d['notes']),
        f'tractive  FASTSim {d["fastsim_tractive_wh_per_km"]:.2f} Wh/km, hev_ems '
        f'{d["tractive_wh_per_km"]:.2f} Wh/km ({100 * d["tractive_rel_diff"]:+.3f} %)',
        f'battery   FASTSim\'s net change {1000 * d["battery_change_kwh"]:+.1f} Wh, the target '
        f'of every method (E_b {d["eb_start_frac"]:.4f} -> {d["eb_target_frac"]:.4f} of '
        'usable); dE_b: what each ended with',
        f'{"method":<9}{"l/100km":>9}{"at target":>10}{"on FASTSim map":>16}{"starts":>8}'
        f'{"dE_b Wh":>9}{"saving":>9}{"time s":>8}  status',
    ]
    for r in d['rows']:
        saving = None if r['saving'] is None else 100 * r['saving']
        de = None if r['battery_change_kwh'] is None else 1000 * r['battery_change_kwh']
        lines.append(
            f'{r["label"]:<9}{fmt(r["fuel_l_per_100km"], ".3f"):>9}'
            f'{fmt(r["at_target_l_per_100km"], ".3f"):>10}'
            f'{fmt(r["recost_l_per_100km"], ".3f"):>16}{r["engine_starts"]:>8}'
            f'{fmt(de, "+.1f"):>9}{fmt(saving, "+.1f"):>8} %{fmt(r["solve_time_s"], ".2f"):>8}'
            f'  {r["status"]}'
        )
    lines.append(
        "at target: the final battery energy's miss valued at TB-LP's price; saving: 1 - fuel "
        "at target / FASTSim's fuel; on FASTSim map: the engine power trajectory costed on "
        "FASTSim's engine curve"
    )
    for name, path in d.get('files', {}).items():
        lines.append(f'{name:<9} {path}')
    return lines
