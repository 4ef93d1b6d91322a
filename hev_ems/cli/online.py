"""Online sub-commands: demo (the main job) and record."""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hev_ems.bag.info import file_size
from hev_ems.cli.common import (
    OutputSet,
    add_vehicle_args,
    fraction,
    info,
    out_file,
    out_folder,
    positive,
    prepare_file,
    prepare_folder,
    print_json,
    resolve_cycle,
    warn,
    write_json,
)
from hev_ems.cli.offline import slug
from hev_ems.errors import ConfigError, OutputError
from hev_ems.messages import diagnostic_values
from hev_ems.online.closed_loop import DriveSetup, VirtualClock, drive, summarize_outputs
from hev_ems.online.simulation import PREVIEW_RANGES, PreviewParams
from hev_ems.online.supervisor import INTEGER_TEXT, SupervisorParams, parameter_from_text
from hev_ems.powertrain.config import load_vehicle
from hev_ems.powertrain.model import check_drivable, step_maps
from hev_ems.progress import Progress
from hev_ems.results import SLACK_TOLERANCE_J, energy_price, fuel_at_target_j

DEFAULT_DEMO_OUT = Path('demo-output')


INTEGER = INTEGER_TEXT


def integer(text: str) -> int:
    """Argparse type: an integer (not 1e2 or 1.0, which ``int`` refuses and ``float`` takes)."""
    if not INTEGER.fullmatch(text):
        raise argparse.ArgumentTypeError(f'{text!r} is not an integer')
    return int(text)


def preview_value(name: str) -> Callable[[str], float]:
    """Argparse type of a preview parameter, in its range (:data:`PREVIEW_RANGES`)."""
    low, high = PREVIEW_RANGES[name]
    parse: Callable[[str], float] = integer if isinstance(low, int) else fraction

    def check(text: str) -> float:
        value = parse(text)
        if not low <= value <= high:
            shown = f'[{low}, {high}]' if isinstance(low, int) else f'[{low:g}, {high:g}]'
            raise argparse.ArgumentTypeError(f'{text} is outside {shown}')
        return value

    return check


def parse_set(items: Sequence[str]) -> dict[str, object]:
    """--set name=value pairs for the supervisor parameters, typed like the defaults.

    Raises:
        ConfigError: not name=value, an unknown parameter, a value not of its type, or a
            parameter given twice.
    """
    out: dict[str, object] = {}
    texts: dict[str, str] = {}
    for item in items:
        name, sep, text = item.partition('=')
        if not sep or not name:
            raise ConfigError(f'--set {item!r}: expected name=value')
        if name not in SupervisorParams.__dataclass_fields__:
            raise ConfigError(f'--set {item!r}: unknown supervisor parameter {name!r}; known: '
                              f'{sorted(SupervisorParams.__dataclass_fields__)}')
        if name in texts:
            raise ConfigError(f'--set {name} is given twice ({texts[name]} and {text}): give '
                              'each parameter once')
        texts[name] = text
        try:
            out[name] = parameter_from_text(name, text)
        except ConfigError as err:
            raise ConfigError(f'--set {item!r}: {err}') from err
    return out


def with_set(params: SupervisorParams, overrides: Mapping[str, object]) -> SupervisorParams:
    """``params`` with the ``--set`` overrides; an error names them.

    Raises:
        ConfigError: a value outside its range, or values that do not fit together.
    """
    try:
        return params.with_changes(**overrides)
    except ConfigError as err:
        shown = ' '.join(f'{name}={value}' for name, value in overrides.items())
        raise ConfigError(f'--set {shown}: {err}') from err


def check_time_step(option: str, values: Iterable[object], time_step_s: float,
                    owner: str, how: str) -> None:
    """Refuse a supervisor time step other than the one of the cycle the bus drives.

    The supervisor plans in steps of the cycle it is fed; another ``time_step_s`` gave a
    plausible but wrong drive.

    Args:
        option: the option that gave the values ('--set', '--axis').
        values: the time steps it gave [s].
        time_step_s: the cycle's time step [s].
        owner: whose step it is, for the message ('that of the cycle').
        how: how to change the step instead, for the message.

    Raises:
        ConfigError: a value differs from the cycle's step.
    """
    for value in values:
        if not math.isclose(float(value), time_step_s, rel_tol=1e-9):  # type: ignore[arg-type]
            raise ConfigError(f'{option} time_step_s={value:g}: the time step is {owner} '
                              f'({time_step_s:g} s); {how}')


def warn_short_preview(horizon_steps: int, preview_steps: int, preview: str) -> None:
    """Warn when the horizon is longer than the preview: the supervisor never sees more."""
    if horizon_steps > preview_steps:
        warn(f'horizon_steps = {horizon_steps} is longer than {preview}: the supervisor '
             f'sees at most {preview_steps} steps, so it plans at most {preview_steps} steps '
             'ahead')


def warn_fallbacks(steps: int, fallbacks: int, deadline_misses: int | None,
                   time_budget_s: float, missed_steps: int = 0,
                   step_timeout_s: float | None = None) -> None:
    """Warn when a step of a drive fell back, missed its deadline or was not answered.

    Args:
        steps: steps of the drive [-].
        fallbacks: steps whose setpoints came from a fallback [-].
        deadline_misses: answered steps whose solve took longer than the time budget [-]
            (None: not measured, as on the virtual clock of a replay).
        time_budget_s: the budget [s].
        missed_steps: steps the bus got no answer for in time and drove on with the previous
            setpoints [-]; a late answer may also be over the budget, so the two counts are
            not added.
        step_timeout_s: how long the bus waited (lock-step over DDS), or None.
    """
    if not (fallbacks or deadline_misses or missed_steps):
        return
    parts = [f'{fallbacks} of {steps} steps fell back (setpoints not from the plan)']
    if deadline_misses:
        parts.append(f'{deadline_misses} were answered over the time budget (time_budget_s = '
                     f'{time_budget_s:g} s)')
    if missed_steps:
        waited = ' in time' if step_timeout_s is None else f' within {step_timeout_s:g} s'
        parts.append(f'{missed_steps} were not answered{waited}, and the bus held the '
                     'previous setpoints')
    warn('; '.join(parts))


def warn_unmet(unmet_energy_j: float) -> None:
    """Warn when a drive left more of the demand unmet than a study's 'degraded' allows."""
    if unmet_energy_j > SLACK_TOLERANCE_J:
        warn(f'the drive left {unmet_energy_j:.4g} J of the demand unmet (unmet_energy_j): a '
             'request beyond the powertrain, or a battery at its limit (an empty one cannot '
             'drive the motor or feed the auxiliaries)')


def add_drive_args(p: argparse.ArgumentParser) -> None:
    """Arguments that define a closed-loop drive."""
    add_vehicle_args(p)
    p.add_argument('--initial-frac', type=fraction, default=0.5,
                   help='battery energy at the start, fraction of the capacity (default 0.5)')
    p.add_argument('--preview-steps', type=preview_value('steps'), default=300,
                   help='length of the horizons the bus publishes, in [1, 3600] (default 300)')
    p.add_argument('--preview-noise', type=preview_value('noise'), default=0.0,
                   help='relative preview noise at the far end of the horizon, in [0, 1] '
                        '(default 0)')
    p.add_argument('--seed', type=preview_value('seed'), default=0,
                   help='seed of the preview noise, an integer >= 0 (default 0)')
    p.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                   help='supervisor parameter (see config/supervisor.yaml), repeatable; '
                        "time_step_s is the cycle's (--dt)")
    p.add_argument('--max-input-age', type=positive, default=2.0,
                   help='staleness limit of the inputs [s] (default 2)')


def setup_from(args: argparse.Namespace) -> DriveSetup:
    """A drive setup from the arguments (validated).

    Raises:
        HevEmsError: an argument is invalid, or the vehicle cannot drive the cycle (as
            ``solve`` checks it: a drive would only count fallbacks).
    """
    overrides = parse_set(args.set)
    step = overrides.pop('time_step_s', None)
    params = with_set(SupervisorParams(), overrides)
    cycle = resolve_cycle(args.cycle, args.dt)
    check_time_step('--set', [] if step is None else [step], cycle.time_step_s,
                    'that of the cycle', 'use --dt to resample the cycle')
    try:
        params = params.with_changes(time_step_s=cycle.time_step_s)
    except ConfigError as err:  # the supervisor's range is narrower than the cycles'
        raise ConfigError(f'the cycle steps by {cycle.time_step_s:g} s (--dt), which the '
                          f'supervisor cannot run: {err}') from err
    if not 0.0 <= args.initial_frac <= 1.0:
        raise ConfigError(f'--initial-frac = {args.initial_frac} is outside [0, 1]')
    vehicle = load_vehicle(args.vehicle)
    check_drivable(step_maps(vehicle, cycle))
    return DriveSetup(
        vehicle=vehicle, cycle=cycle, params=params,
        initial_energy_frac=args.initial_frac,
        preview=PreviewParams(steps=args.preview_steps, noise=args.preview_noise,
                              seed=args.seed),
        max_input_age_s=args.max_input_age,
    )


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the online sub-commands."""
    p = sub.add_parser('demo', help='the supervisor and the bus over DDS on this machine, '
                                    'closed loop over a cycle, against the offline optimum')
    add_drive_args(p)
    p.add_argument('--bag', type=out_file, default=None,
                   help='record the run into this .mcap file (make demo: '
                        'demo-output/nedc-demo.mcap)')
    p.add_argument('--overwrite', action='store_true',
                   help='replace the --bag file if it exists (without it an existing bag is '
                        'kept and the run refused)')
    p.add_argument('--out', type=out_folder, default=DEFAULT_DEMO_OUT,
                   help=f'folder for the PNG, JSON and logs (default {DEFAULT_DEMO_OUT})')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.add_argument('--milp-time-limit', type=positive, default=300.0,
                   help='time limit of the offline MILP the drive is compared with [s] '
                        '(default 300)')
    p.add_argument('--step-timeout', type=positive, default=5.0,
                   help='lock-step: a step the supervisor has not answered after this long '
                        'counts as a missed deadline [s] (default 5)')
    p.set_defaults(handler=cmd_demo)

    p = sub.add_parser('record', help='record a closed-loop drive into a rosbag2 MCAP bag')
    add_drive_args(p)
    p.add_argument('--out', type=out_file, required=True, help='the .mcap file to write')
    p.add_argument('--overwrite', action='store_true',
                   help='replace the --out file if it exists (without it an existing bag is '
                        'kept and the run refused)')
    p.add_argument('--transport', choices=['dds', 'none'], default='dds',
                   help='dds: the two nodes over DDS (default); none: in this process, the '
                        'same messages without DDS')
    p.add_argument('--virtual-clock', action='store_true',
                   help='solve times read 0 and the budget never binds: byte-identical reruns')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.set_defaults(handler=cmd_record)


class _Collector:
    """Taps a drive: forwards to a recorder and keeps what the summary and the figure need."""

    def __init__(self, recorder: Any = None) -> None:
        self.recorder = recorder
        self.diagnostics: list[dict[str, str]] = []
        self.battery_frac: list[float] = []
        self.engine_on: list[bool] = []
        self.motor_power_w: list[float] = []
        self._answered: set[str] = set()

    def __call__(self, topic: str, plain: dict[str, Any], log_time_ns: int) -> None:
        if self.recorder is not None:
            self.recorder.tap(topic, plain, log_time_ns)
        if topic == '/diagnostics':
            self._on_diagnostics(diagnostic_values(plain))
        elif topic == 'battery_state':
            self.battery_frac.append(float(plain['percentage']))

    def _on_diagnostics(self, values: dict[str, str]) -> None:
        """One entry per step: the setpoints as the bus takes them, from the step's answer.

        Over DDS the bus sends its first step again until it is answered, so a slow first
        answer can come twice; the second is not another step (the figure had 196 setpoints
        for 195 steps). An answer without finite setpoints holds the previous ones, as the bus
        does.
        """
        stamp = values.get('input_stamp')
        if stamp is not None:
            if stamp in self._answered:
                return
            self._answered.add(stamp)
            try:
                motor = float(values.get('motor_power_w', 'nan'))
            except ValueError:
                motor = math.nan
            if math.isfinite(motor):
                self.engine_on.append(values.get('engine_on') == 'true')
                self.motor_power_w.append(motor)
            else:
                self.engine_on.append(self.engine_on[-1] if self.engine_on else False)
                self.motor_power_w.append(self.motor_power_w[-1] if self.motor_power_w else 0.0)
        self.diagnostics.append(values)


def _recorder(path: Path | None, setup: DriveSetup, transport: str, timing: str) -> Any:
    if path is None:
        return None
    from hev_ems.bag.recorder import Recorder

    return Recorder(path, setup.metadata(transport=transport, timing=timing))


def run_drive(args: argparse.Namespace, setup: DriveSetup, transport: str, bag: Path | None,
              virtual: bool, log_dir: Path, quiet: bool) -> tuple[Any, _Collector, float]:
    """Drive once (over DDS or in process), optionally recording; returns the totals."""
    recorder = _recorder(bag, setup, transport, 'virtual' if virtual else 'measured')
    collector = _Collector(recorder)
    progress = Progress(setup.cycle.steps, f'{setup.cycle.name} closed loop', enabled=not quiet)
    started = time.perf_counter()
    total: Any
    ok = False
    try:
        if transport == 'dds':
            from hev_ems.ros.launch import drive_over_dds

            total = drive_over_dds(setup, cycle_spec=args.cycle, vehicle_file=args.vehicle,
                                   log_path=log_dir / 'supervisor.log', tap=collector,
                                   progress=lambda k, n: progress.update(),
                                   step_timeout_s=getattr(args, 'step_timeout', 5.0))
        else:
            total = drive(setup, tap=collector, clock=VirtualClock() if virtual else None,
                          progress=lambda k, n: progress.update())
        ok = True
    finally:
        progress.close()
        if recorder is not None and ok:
            recorder.close()
        elif recorder is not None:  # an interrupted drive leaves an older bag as it was
            recorder.abort()
    return total, collector, time.perf_counter() - started


def cmd_record(args: argparse.Namespace) -> int:
    """``hev-ems record``."""
    if args.virtual_clock and args.transport == 'dds':
        # The node over DDS plans on its own clock: the bag would claim a timing it was not.
        raise ConfigError('--virtual-clock applies to --transport none (in this process); over '
                          'DDS the supervisor node measures its solve times on its own clock')
    setup = setup_from(args)
    prepare_file(args.out, '--out', suffix='.mcap')
    keep_recording(args.out, '--out', args.overwrite)
    _warn_preview(setup)
    total, collector, wall = run_drive(args, setup, args.transport, args.out,
                                       args.virtual_clock, args.out.parent, quiet=args.json)
    s = summarize_outputs(collector.diagnostics)
    from hev_ems.report import fuel_mass_g

    if args.json:
        print_json({
            'bag': str(args.out), 'cycle': setup.cycle.name,
            'horizon_steps': setup.params.horizon_steps, 'target_mode': setup.params.target_mode,
            'preview_steps': setup.preview.steps, 'preview_noise': setup.preview.noise,
            'seed': setup.preview.seed, 'fuel_j': total.fuel_j,
            'fuel_g': fuel_mass_g(total.fuel_j, setup.vehicle),
            'final_energy_frac': total.final_energy_frac, 'steps': s['steps'],
            'fallbacks': s['fallbacks'],
            # answered over the budget, and not answered in time (a step may be both)
            'deadline_misses': s['deadline_misses'], 'missed_steps': total.missed_deadlines,
            # not measured on the virtual clock: null, as every number that does not exist
            'solve_time_p50_s': None if args.virtual_clock else s['solve_time_p50_s'],
            'solve_time_p99_s': None if args.virtual_clock else s['solve_time_p99_s'],
            'unmet_energy_j': total.unmet_energy_j, 'messages': collector.recorder.count,
            'wall_time_s': wall,
        })
    else:
        print(f'recorded {args.out} ({file_size(args.out.stat().st_size)}, '
              f'{collector.recorder.count} messages) in {wall:.1f} s')
        timing = ('solve time not measured (virtual clock)' if args.virtual_clock else
                  f'solve time p50 {1e3 * s["solve_time_p50_s"]:.2f} ms / p99 '
                  f'{1e3 * s["solve_time_p99_s"]:.2f} ms')
        print(f'fuel {fuel_mass_g(total.fuel_j, setup.vehicle):.1f} g '
              f'({total.fuel_j / 1e6:.4f} MJ), final battery {total.final_energy_frac:.4f}, '
              f'{timing}, fallbacks {s["fallbacks"]}')
    warn_fallbacks(total.steps, s['fallbacks'], s['deadline_misses'],
                   setup.params.time_budget_s, total.missed_deadlines,
                   getattr(args, 'step_timeout', 5.0) if args.transport == 'dds' else None)
    warn_unmet(total.unmet_energy_j)
    return 0


def keep_recording(path: Path, option: str, overwrite: bool) -> None:
    """Refuse to replace an existing bag unless asked to (as ros2 bag record does).

    A recorded drive may have taken minutes over DDS and cannot be recomputed byte for byte
    from its measured solve times, so it is not lost to a repeated command.

    Raises:
        OutputError: ``path`` exists and ``overwrite`` is false.
    """
    if path.exists() and not overwrite:
        raise OutputError(f'{option} {path}: the file exists; a recorded bag is not replaced '
                          'without --overwrite (or choose another name)')


def _warn_preview(setup: DriveSetup) -> None:
    warn_short_preview(setup.params.horizon_steps, setup.preview.steps,
                       f'the preview (--preview-steps {setup.preview.steps})')


def cmd_demo(args: argparse.Namespace) -> int:
    """``hev-ems demo``: the main job."""
    from hev_ems.algorithms.reference import solve_milp
    from hev_ems.algorithms.tblp import tblp
    from hev_ems.backends.fast import FastBackend
    from hev_ems.backends.highs import HighsBackend
    from hev_ems.powertrain.model import step_maps
    from hev_ems.powertrain.plant_check import ENERGY_TOLERANCE_J
    from hev_ems.problems import FinalEnergy
    from hev_ems.report import fuel_l_per_100km, fuel_mass_g

    setup = setup_from(args)
    out: Path = prepare_folder(args.out)
    if args.bag is not None:
        prepare_file(args.bag, '--bag', suffix='.mcap')
        keep_recording(args.bag, '--bag', args.overwrite)
    _warn_preview(setup)
    started = time.perf_counter()
    info(f'starting hev_ems_supervisor and hev_ems_vehicle_sim over DDS (log: '
         f'{out / "supervisor.log"})', args.json)
    total, collector, wall_loop = run_drive(args, setup, 'dds', args.bag, False, out,
                                            quiet=args.json)
    stats = summarize_outputs(collector.diagnostics)
    info('offline reference: TB-LP and the MILP on the same cycle and battery window ...',
         args.json)
    vehicle = setup.vehicle
    cap = vehicle.battery.energy_capacity_j
    p = setup.params
    e0 = setup.initial_energy_frac * cap
    bounds: dict[str, Any] = dict(initial_energy_j=e0, target_energy_j=e0,
                                  min_energy_j=p.min_energy_frac * cap,
                                  max_energy_j=p.max_energy_frac * cap)
    maps = step_maps(vehicle, setup.cycle)
    offline = tblp(maps, FastBackend(), **bounds)
    milp = solve_milp(maps, HighsBackend(time_limit_s=args.milp_time_limit), **bounds)
    # The fair comparison for a drive that ends off its start: an offline plan that ends where
    # the drive did (a trajectory, plant-checked; with start costs a price on the difference
    # is no bound, since the fuel is not linear in the final energy).
    # The plant lets a drive pass its window by ENERGY_TOLERANCE_J; one that did so just
    # before its end may end where no plan inside the window can, so that much lower counts.
    at_end_j, at_end_energy_j = math.nan, None
    for below_j in (0.0, ENERGY_TOLERANCE_J):
        at_end = tblp(maps, FastBackend(), final_energy=FinalEnergy.EXACT,
                      **(bounds | {'target_energy_j': total.final_energy_j - below_j}))
        if at_end.is_trajectory():
            at_end_j, at_end_energy_j = at_end.fuel_j, at_end.values['battery_energy_j']
            break
    distance = setup.cycle.distance_m
    corrected = fuel_at_target_j(total.fuel_j, total.final_energy_j, e0,
                                 energy_price(offline.thresholds))
    report: dict[str, Any] = {
        'cycle': setup.cycle.name,
        'closed_loop_fuel_g': fuel_mass_g(total.fuel_j, vehicle),
        'closed_loop_fuel_l_per_100km': fuel_l_per_100km(total.fuel_j, vehicle, distance),
        'closed_loop_fuel_corrected_g': fuel_mass_g(corrected, vehicle),
        'final_battery_frac': total.final_energy_frac,
        'initial_battery_frac': setup.initial_energy_frac,
        'tblp_fuel_g': fuel_mass_g(offline.fuel_j, vehicle),
        'milp_fuel_g': fuel_mass_g(milp.fuel_j, vehicle),
        'milp_status': milp.status.value,
        'milp_gap': milp.mip_gap,
        'gap_to_milp_pct': _gap_pct(total.fuel_j, milp.fuel_j),
        'gap_to_milp_corrected_pct': _gap_pct(corrected, milp.fuel_j),
        'tblp_at_final_battery_fuel_g': fuel_mass_g(at_end_j, vehicle),
        'gap_to_tblp_at_final_battery_pct': _gap_pct(total.fuel_j, at_end_j),
        'solve_time_p50_s': stats['solve_time_p50_s'],
        'solve_time_p99_s': stats['solve_time_p99_s'],
        'solve_time_max_s': stats['solve_time_max_s'],
        'time_budget_s': p.time_budget_s,
        'horizon_steps': p.horizon_steps,
        'strategy': p.strategy,
        # answered over the budget, and not answered within --step-timeout (a step may be both)
        'deadline_misses': stats['deadline_misses'],
        'missed_steps': total.missed_deadlines,
        'fallbacks': stats['fallbacks'],
        'unmet_energy_j': total.unmet_energy_j,
        'closed_loop_wall_time_s': wall_loop,
        'wall_time_s': time.perf_counter() - started,
        'bag': str(args.bag) if args.bag else None,
    }
    # named after the cycle, as every other command's files: another cycle's do not replace them
    stem = slug(setup.cycle.name)
    png = out / f'{stem}-demo.png'
    report['png'] = str(png)
    report['json'] = str(out / f'{stem}-demo.json')
    with OutputSet(out) as files:
        _plot(files.path(png.name), setup, collector, maps, milp, report, total,
              at_end_energy_j)
        write_json(files.path(f'{stem}-demo.json'), report)
    if args.json:
        print_json(report)
    else:
        print(_table(report))
    warn_fallbacks(total.steps, report['fallbacks'], report['deadline_misses'], p.time_budget_s,
                   report['missed_steps'], args.step_timeout)
    warn_unmet(total.unmet_energy_j)
    return 0


def _gap_pct(fuel_j: float, reference_j: float) -> float:
    """Fuel above the reference [%].

    0 where both burn nothing (a drive on the battery alone); NaN (JSON null) without a positive
    reference otherwise.
    """
    if reference_j == 0.0 and fuel_j == 0.0:
        return 0.0
    return (fuel_j / reference_j - 1.0) * 100.0 if reference_j > 0.0 else math.nan


def _table(r: dict[str, Any]) -> str:
    def row(name: str, value: str) -> str:
        return f'{name:<40}{value}'

    lines = [
        f'hev_ems demo: {r["cycle"]} closed loop over DDS, '
        + (f'horizon {r["horizon_steps"]} steps' if r['strategy'] == 'tblp' else
           f'strategy {r["strategy"]} (no horizon)')
        + f', budget {1e3 * r["time_budget_s"]:.0f} ms',
        '-' * 72,
        row('closed-loop fuel', f'{r["closed_loop_fuel_g"]:.1f} g '
                                f'({r["closed_loop_fuel_l_per_100km"]:.3f} l/100 km)'),
        row('battery start -> end', f'{r["initial_battery_frac"]:.4f} -> '
                                    f'{r["final_battery_frac"]:.4f}'),
        row('offline TB-LP (same cycle, bounds)', f'{r["tblp_fuel_g"]:.1f} g'),
        row('offline MILP optimum', f'{r["milp_fuel_g"]:.1f} g ({r["milp_status"]}, gap '
                                    f'{100 * r["milp_gap"]:.3f} %)'),
        row('gap to the MILP', f'{r["gap_to_milp_pct"]:+.2f} % '
                               f'({r["gap_to_milp_corrected_pct"]:+.2f} % with the final battery '
                               'valued at the offline price)'),
        row('gap at the same final battery',
            f'{r["gap_to_tblp_at_final_battery_pct"]:+.2f} % (to offline TB-LP, '
            f'{r["tblp_at_final_battery_fuel_g"]:.1f} g, ending where the drive did)'
            if math.isfinite(r['gap_to_tblp_at_final_battery_pct'])
            else 'none (offline TB-LP found no plan that ends where the drive did)'),
        row('solve time p50 / p99 / max', f'{1e3 * r["solve_time_p50_s"]:.2f} / '
                                          f'{1e3 * r["solve_time_p99_s"]:.2f} / '
                                          f'{1e3 * r["solve_time_max_s"]:.2f} ms'),
        row('deadline misses', f"{r['deadline_misses']} over the budget, {r['missed_steps']} "
                               'steps not answered in time'),
        row('fallbacks', str(r['fallbacks'])),
        row('unmet demand', f'{r["unmet_energy_j"]:.3g} J'),
        row('wall time (closed loop / all)', f'{r["closed_loop_wall_time_s"]:.1f} s / '
                                             f'{r["wall_time_s"]:.1f} s'),
        row('figure', r['png']),
        row('summary', r['json']),
    ]
    if r['bag']:
        lines.append(row('bag', r['bag']))
    return '\n'.join(lines)


def _title(cycle: str, r: dict[str, Any]) -> str:
    """The demo figure's title: the fuel and both gaps of the report."""
    start = r['initial_battery_frac']
    title = (f'{cycle} closed loop: {r["closed_loop_fuel_g"]:.1f} g, '
             f'{r["gap_to_milp_pct"]:+.2f} % vs the MILP from {start:.2f} to {start:.2f}')
    if math.isfinite(r['gap_to_tblp_at_final_battery_pct']):
        title += (f', {r["gap_to_tblp_at_final_battery_pct"]:+.2f} % vs offline TB-LP ending at '
                  f'{r["final_battery_frac"]:.3f}')
    return title


def _plot(path: Path, setup: DriveSetup, collector: _Collector, maps: Any, milp: Any,
          report: dict[str, Any], total: Any, at_end_energy_j: Any = None) -> Path:
    """The demo's figure: the setpoints the bus applied in each step, not the answers in order.

    ``at_end_energy_j``: the battery of the offline plan that ends where the drive ended.

    A step the supervisor did not answer in time ran on held (or default) setpoints, and its
    late answer was never applied: drawn in answer order, 53 answers of 195 steps filled the
    first 53 s.
    """
    from hev_ems.plotting import plot_closed_loop

    cap = setup.vehicle.battery.energy_capacity_j
    energy = np.array([*collector.battery_frac, total.final_energy_j / cap]) * cap
    applied = len(total.engine_on) == maps.steps
    # each answer's solve time at its step (its input stamp), none where no answer came
    times = np.full(maps.steps, np.nan)
    for d in collector.diagnostics:
        if 'solve_time_s' in d and 'input_stamp' in d:
            k = round(float(d['input_stamp']) / maps.time_step_s)
            if 0 <= k < maps.steps and math.isnan(times[k]):
                times[k] = float(d['solve_time_s'])
    return plot_closed_loop(
        path,
        time_step_s=maps.time_step_s,
        speed_m_s=maps.speed_m_s,
        engine_on=np.array(total.engine_on if applied else collector.engine_on, dtype=bool),
        motor_power_w=np.array(total.motor_power_w if applied else collector.motor_power_w),
        battery_energy_j=energy,
        reference_energy_j=milp.values.get('battery_energy_j') if milp.has_solution else None,
        solve_time_s=times,
        time_budget_s=setup.params.time_budget_s,
        capacity_j=cap,
        bounds_frac=(setup.params.min_energy_frac, setup.params.max_energy_frac),
        title=_title(setup.cycle.name, report),
        end_reference_energy_j=at_end_energy_j,
    )
