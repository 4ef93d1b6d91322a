"""Bag sub-commands: ``bag info``, ``bags regenerate``, ``replay``, ``play`` and ``tune``.

The committed bags in ``bags/`` are closed-loop drives recorded in process with a virtual clock
(:func:`hev_ems.online.closed_loop.drive`), so ``make bags`` rewrites them byte for byte and ``make
test`` replays each of them against the current supervisor.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from hev_ems import messages as msgs
from hev_ems.bag import BagError, BagReader, bag_info, format_info
from hev_ems.bag.recorder import METADATA_NAME, Recorder
from hev_ems.cli.common import (
    DEFAULT_OUT,
    OutputSet,
    check_names,
    float_list,
    info,
    out_folder,
    positive,
    prepare_folder,
    print_json,
    warn,
    write_json,
)
from hev_ems.cli.online import (
    INTEGER,
    check_time_step,
    integer,
    parse_set,
    warn_fallbacks,
    warn_short_preview,
    with_set,
)
from hev_ems.cli.study import add_engine_args, engine_options
from hev_ems.errors import ConfigError, OutputError
from hev_ems.online.closed_loop import (
    DriveSetup,
    Mismatch,
    RecordedDrive,
    VirtualClock,
    defaulted_params,
    drive,
    recorded_drive,
    replay,
)
from hev_ems.online.simulation import PreviewParams
from hev_ems.online.supervisor import SupervisorParams
from hev_ems.powertrain.config import PAPER_VEHICLE_FILE, default_config_path, load_vehicle
from hev_ems.powertrain.cycles import load_cycle
from hev_ems.progress import Progress
from hev_ems.report import fuel_mass_g

TRANSPORT = 'none'
TIMING = 'virtual'
BAG_STEP = "that of the bag's cycle"
NEW_BAG = 'record a new bag with --dt to change it'
DEFAULT_HORIZONS = [30, 60, 120, 300]
DEFAULT_TOLERANCES = [1e-1, 1e-2, 1e-3]


@dataclass(frozen=True, kw_only=True, slots=True)
class BagSpec:
    """One committed bag: a closed-loop drive of one of the package's vehicles.

    Attributes:
        name: file name ('*.mcap').
        description: what the bag exercises.
        cycle: built-in cycle name.
        initial_energy_frac: battery at the start [-].
        changes: supervisor parameters changed from the defaults, as (name, value) pairs.
        preview_steps: horizon length the bus publishes [-].
        preview_noise: relative preview noise [-].
        seed: seed of the noise.
        vehicle_file: the vehicle, a file of the package's config folder (every committed
            bag drives the paper-style car).
    """

    name: str
    description: str
    cycle: str = 'nedc'
    initial_energy_frac: float = 0.5
    changes: tuple[tuple[str, Any], ...] = ()
    preview_steps: int = 300
    preview_noise: float = 0.0
    seed: int = 0
    vehicle_file: str = PAPER_VEHICLE_FILE

    def setup(self) -> DriveSetup:
        """The drive this bag records."""
        return DriveSetup(
            vehicle=load_vehicle(default_config_path(self.vehicle_file)),
            cycle=load_cycle(self.cycle),
            params=SupervisorParams().with_changes(**dict(self.changes)),
            initial_energy_frac=self.initial_energy_frac,
            preview=PreviewParams(steps=self.preview_steps, noise=self.preview_noise,
                                  seed=self.seed))


BAG_SPECS = (
    BagSpec(name='nedc-charge-sustaining.mcap',
            description='NEDC from half charge, the lower bound 0.2 never active.'),
    BagSpec(name='nedc-near-lower-bound.mcap', initial_energy_frac=0.25,
            changes=(('target_frac', 0.25), ('target_mode', 'fixed')),
            description='Charge-sustaining 0.05 above E_min, every horizon ending at the '
                        'target (fixed mode): the plans reach the lower bound and TB-LP splits '
                        'them (MPBVP). The target follows the start; with the default target '
                        '0.5 the plans climb away from the bound at once.'),
    BagSpec(name='nedc-near-upper-bound.mcap', initial_energy_frac=0.78,
            changes=(('target_frac', 0.78), ('target_mode', 'fixed')),
            description='Charge-sustaining 0.02 below E_max (fixed mode): braking would '
                        'overfill the battery, so plans reach the upper bound and TB-LP splits '
                        'them.'),
    BagSpec(name='nedc-noisy-preview.mcap', preview_noise=0.1, seed=1,
            description='NEDC from half charge with a noisy preview (sigma 0.1 at the far '
                        'end of the horizon, seed 1).'),
    BagSpec(name='nedc-recharge-from-low.mcap', initial_energy_frac=0.25,
            description='From 0.25 with the default target 0.5 (price mode): the price '
                        "estimator's feedback on the low battery raises lambda, so the plans "
                        'charge and the battery climbs back over the cycle.'),
    BagSpec(name='nedc-price-short-noisy-preview.mcap', changes=(('horizon_steps', 30),),
            preview_steps=30, preview_noise=0.1, seed=1,
            description='The default price terminal condition with a short, noisy preview: '
                        'the bus publishes 30 steps (sigma 0.1 at the far end, seed 1), the '
                        'horizon is 30 steps, lambda is estimated online.'),
)


@dataclass(frozen=True, kw_only=True, slots=True)
class BagSummary:
    """Headline numbers of a written bag.

    Attributes:
        spec: what was recorded.
        steps: control steps [-].
        fuel_g: fuel of the drive [g].
        final_energy_frac: battery at the end [-].
        min_energy_frac: lowest battery of the drive [-].
        max_energy_frac: highest battery of the drive [-].
        fallbacks: steps whose setpoints came from a fallback [-].
        plans_at_lower_bound: steps whose plan touches E_min [-].
        plans_at_upper_bound: steps whose plan touches E_max [-].
        size_bytes: file size [bytes].
        messages: messages recorded [-].
        params: the supervisor parameters.
    """

    spec: BagSpec
    steps: int
    fuel_g: float
    final_energy_frac: float
    min_energy_frac: float
    max_energy_frac: float
    fallbacks: int
    plans_at_lower_bound: int
    plans_at_upper_bound: int
    size_bytes: int
    messages: int
    params: dict[str, Any]


def write_bag(path: Path, spec: BagSpec, quiet: bool = False) -> BagSummary:
    """Record one spec's drive into ``path`` (virtual clock: byte-identical on a rerun)."""
    setup = spec.setup()
    cap = setup.vehicle.battery.energy_capacity_j
    low = setup.params.min_energy_frac * cap
    high = setup.params.max_energy_frac * cap
    touch = 1e-6 * cap
    at_bound = [0, 0]
    progress = Progress(setup.cycle.steps, path.name, enabled=not quiet)
    with Recorder(path, setup.metadata(transport=TRANSPORT, timing=TIMING)) as recorder:
        def tap(topic: str, plain: dict[str, Any], log_time_ns: int) -> None:
            recorder.tap(topic, plain, log_time_ns)
            if topic == 'plan/battery_energy' and plain['data']:
                at_bound[0] += min(plain['data']) <= low + touch
                at_bound[1] += max(plain['data']) >= high - touch

        try:
            result = drive(setup, tap=tap, clock=VirtualClock(),
                           progress=lambda k, n: progress.update())
        finally:
            progress.close()
        messages = recorder.count
    energy = np.asarray(result.battery_energy_j) / cap
    return BagSummary(
        spec=spec, steps=result.steps, fuel_g=fuel_mass_g(result.fuel_j, setup.vehicle),
        final_energy_frac=result.final_energy_frac, min_energy_frac=float(energy.min()),
        max_energy_frac=float(energy.max()), fallbacks=result.fallbacks,
        plans_at_lower_bound=at_bound[0], plans_at_upper_bound=at_bound[1],
        size_bytes=path.stat().st_size, messages=messages, params=asdict(setup.params))


README_TITLE = '# Recorded drives'
"""The first line of the bags README (``bags regenerate`` rewrites only its own)."""


def regenerate(directory: Path, specs: Sequence[BagSpec] = BAG_SPECS,
               quiet: bool = False) -> list[BagSummary]:
    """Write every spec's bag into ``directory`` and its README.md."""
    directory.mkdir(parents=True, exist_ok=True)
    summaries = [write_bag(directory / spec.name, spec, quiet) for spec in specs]
    (directory / 'README.md').write_text(readme(summaries), encoding='utf-8')
    return summaries


def _changes(spec: BagSpec) -> str:
    return ', '.join(f'{k}={v}' for k, v in spec.changes) or 'defaults'


def readme(summaries: Sequence[BagSummary]) -> str:
    """bags/README.md: what each bag holds and how to use it (no wall-clock numbers)."""
    defaults = asdict(SupervisorParams())
    lines = [
        README_TITLE,
        '',
        'Written by `make bags` (`hev-ems bags regenerate bags/`); do not edit by hand. Each bag',
        'is one closed-loop drive of the paper-style vehicle (`config/vehicle-paper.yaml`; the',
        'default vehicle is its convex-map sibling), recorded in process without DDS',
        '(`closed_loop.drive`, the same messages as the two nodes in lock-step) with a virtual',
        'clock: solve times read 0 and the time budget never binds, so a rerun writes the same',
        'bytes. A bag is a rosbag2 MCAP file (Jazzy layout, zstd chunks) with every input and',
        "output topic and a metadata record 'hev_ems' holding everything that determines the",
        'drive (vehicle, cycle, supervisor parameters, start, preview), so `hev-ems replay` can',
        'rebuild it. `make test` replays every bag here and fails on any difference.',
        '',
        '| bag | start | supervisor | preview | fuel [g] | final | battery range | fallbacks '
        '| plans at E_min / E_max | steps | size [MB] | messages |',
        '|---|---|---|---|---|---|---|---|---|---|---|---|',
    ]
    for s in summaries:
        spec = s.spec
        lines.append(
            f'| `{spec.name}` | {spec.initial_energy_frac:g} | {_changes(spec)} | '
            f'{spec.preview_steps} steps, noise {spec.preview_noise:g}, seed {spec.seed} | '
            f'{s.fuel_g:.2f} | {s.final_energy_frac:.4f} | {s.min_energy_frac:.4f} to '
            f'{s.max_energy_frac:.4f} | {s.fallbacks} | {s.plans_at_lower_bound} / '
            f'{s.plans_at_upper_bound} | {s.steps} | {s.size_bytes / 1e6:.2f} | {s.messages} |')
    lines += ['', '"Plans at E_min / E_max": steps whose planned battery trajectory '
              '(`/plan/battery_energy`) touches the bound; there TB-LP splits the horizon',
              '(MPBVP), which `test/test_replay.py::test_near_bound_bags_make_tblp_split` '
              'checks by re-running', 'TB-LP on recorded horizons. A noisy preview compresses '
              'less (its digits are random), hence the larger', 'size of that bag.', '']
    for s in summaries:
        lines += [f'## {s.spec.name}', '', s.spec.description, '',
                  f'Cycle {s.spec.cycle}, battery start {s.spec.initial_energy_frac:g}; '
                  'supervisor parameters (changed from the defaults in bold):', '']
        lines += [f'- {"**" if defaults[k] != v else ""}{k} = {v!r}'
                  f'{"**" if defaults[k] != v else ""}' for k, v in s.params.items()]
        lines.append('')
    lines += [
        '## Use',
        '',
        '```',
        'make bags                                  # regenerate all of them (and this file)',
        'hev-ems bag info bags/nedc-charge-sustaining.mcap        # topics, counts, parameters',
        'hev-ems replay bags/nedc-charge-sustaining.mcap          # exit 0: outputs reproduced',
        'hev-ems replay bags/nedc-charge-sustaining.mcap --set target_mode=fixed  # exit 1',
        'hev-ems tune bags/nedc-charge-sustaining.mcap --horizon 30,60,120,300 \\',
        '    --threshold-tol 1e-1,1e-2,1e-3                      # closed-loop sweep vs the MILP',
        'hev_ems_supervisor --ros-args -p use_sim_time:=true &   # a live supervisor, then',
        'hev-ems play bags/nedc-charge-sustaining.mcap --rate 10 # feed it the recorded inputs',
        'ros2 bag info bags/nedc-charge-sustaining.mcap          # ROS tools read them too',
        '```',
        '',
    ]
    return '\n'.join(lines)


# --- bag info -----------------------------------------------------------------------------
def bag_setup(path: str | Path, meta: Mapping[str, str]) -> DriveSetup:
    """The drive a bag's 'hev_ems' metadata record describes; warns of defaulted parameters.

    Raises:
        ConfigError: a field is missing or malformed (``<bag>: metadata field ...``).
    """
    try:
        setup = DriveSetup.from_metadata(meta)
    except ConfigError as err:
        raise ConfigError(f'{path}: {err}') from err
    defaulted = defaulted_params(meta)
    if defaulted:
        warn(f"{path}: the bag's supervisor_params lack {', '.join(defaulted)} (recorded "
             "before they existed?); using today's defaults "
             + ', '.join(f'{k} = {v!r}' for k, v in defaulted.items()))
    return setup


def parameters(meta: Mapping[str, str], path: str | Path = 'bag') -> dict[str, Any]:
    """The 'hev_ems' metadata record as readable data (the cycle summarised, not listed).

    Raises:
        ConfigError: a value does not parse.
    """
    setup = bag_setup(path, meta)
    return {
        'version': meta.get('version', ''),
        'vehicle': setup.vehicle.name,
        'cycle': {'name': setup.cycle.name, 'steps': setup.cycle.steps,
                  'time_step_s': setup.cycle.time_step_s, 'duration_s': setup.cycle.duration_s},
        'initial_energy_frac': setup.initial_energy_frac,
        'preview': asdict(setup.preview),
        'max_input_age_s': setup.max_input_age_s,
        'transport': meta.get('transport', ''),
        'timing': meta.get('timing', ''),
        'supervisor_params': asdict(setup.params),
    }


def format_parameters(p: Mapping[str, Any]) -> str:
    """The parameters of :func:`parameters` as aligned lines."""
    c, pv = p['cycle'], p['preview']
    rows = [
        ('cycle', f'{c["name"]} ({c["steps"]} steps of {c["time_step_s"]:g} s, '
                  f'{c["duration_s"]:g} s)'),
        ('vehicle', p['vehicle']),
        ('initial battery', f'{p["initial_energy_frac"]:g} of the capacity'),
        ('preview', f'{pv["steps"]} steps, noise {pv["noise"]:g}, seed {pv["seed"]}'),
        ('max input age', f'{p["max_input_age_s"]:g} s'),
        ('transport', p['transport']),
        ('timing', p['timing']),
        ('hev_ems version', p['version']),
    ]
    width = max(len(k) for k in p['supervisor_params'])
    lines = ['hev_ems parameters:'] + [f'  {k:<18}{v}' for k, v in rows]
    lines.append('  supervisor:')
    lines += [f'    {k:<{width}} = {v!r}' for k, v in p['supervisor_params'].items()]
    return '\n'.join(lines)


def drive_of(path: Path, meta: Mapping[str, str]) -> tuple[RecordedDrive, float]:
    """What the bag's answers drove, and its fuel [g].

    See :func:`~hev_ems.online.closed_loop.recorded_drive`; the metadata was already checked
    by :func:`parameters`, which warns of defaulted parameters.
    """
    setup = DriveSetup.from_metadata(meta)
    reader = BagReader(path)
    answers = (msgs.diagnostic_values(m.message) for m in reader.messages()
               if m.topic == '/diagnostics')
    drive = recorded_drive(setup, answers, measured=meta.get('timing') == 'measured')
    return drive, fuel_mass_g(drive.fuel_j, setup.vehicle)


def format_drive(d: RecordedDrive, vehicle_fuel_g: float) -> str:
    """A drive summary as aligned lines (``vehicle_fuel_g``: ``d.fuel_j`` in grams)."""
    share = d.engine_on_steps / d.steps_answered if d.steps_answered else math.nan
    timing = ('not measured (virtual clock)' if not math.isfinite(d.solve_time_p50_s) else
              f'p50 {1e3 * d.solve_time_p50_s:.2f} / p99 {1e3 * d.solve_time_p99_s:.2f} ms')
    rows = [
        ('steps', f'{d.steps_answered} answered of {d.cycle_steps} in the cycle'),
        ('engine', f'on in {d.engine_on_steps} steps ({100 * share:.0f} %), '
                   f'{d.engine_starts} starts'),
        ('fuel', f'{vehicle_fuel_g:.1f} g ({d.fuel_j / 1e6:.4f} MJ), the setpoints on the plant'),
        ('battery', f'{d.min_energy_frac:.3f} to {d.max_energy_frac:.3f}, '
                    f'{d.final_energy_frac:.4f} at the end'),
        ('fallbacks', f'{d.fallbacks}, over the budget {d.deadline_misses}'),
        ('solve time', timing),
    ]
    return '\n'.join(['drive (recorded answers):'] + [f'  {k:<18}{v}' for k, v in rows])


def cmd_bag_info(args: argparse.Namespace) -> int:
    """``hev-ems bag info FILE``."""
    data = bag_info(args.file)
    meta = data['metadata'].pop(METADATA_NAME, None)
    params = parameters(meta, args.file) if meta is not None else None
    summary = drive_of(args.file, meta) if meta is not None else None
    if args.json:
        print_json({**data, 'parameters': params, 'drive': None if summary is None
                    else {**asdict(summary[0]), 'fuel_g': summary[1]}})
        return 0
    print(format_info(data))
    print(format_parameters(params) if params is not None
          else f"hev_ems parameters: none (no '{METADATA_NAME}' metadata record)")
    if summary is not None:
        print(format_drive(*summary))
    return 0


# --- replay -------------------------------------------------------------------------------
def _setup_of(reader: BagReader, overrides: Mapping[str, object]) -> DriveSetup:
    """The bag's drive with ``--set`` overrides (a time step only if it is the bag's)."""
    meta = reader.metadata().get(METADATA_NAME)
    if meta is None:
        raise BagError(f'bag {str(reader.path)!r} has no {METADATA_NAME!r} metadata record, so '
                       'the drive cannot be rebuilt (record it with hev-ems record)')
    setup = bag_setup(reader.path, meta)
    if 'time_step_s' in overrides:
        check_time_step('--set', [overrides['time_step_s']], setup.cycle.time_step_s, BAG_STEP,
                        NEW_BAG)
    return replace(setup, params=with_set(setup.params, overrides)) if overrides else setup


def recorded(reader: BagReader) -> Iterator[tuple[str, Any, int]]:
    """(topic, message, log time [ns]) of a bag, as :func:`closed_loop.replay` takes them."""
    for m in reader.messages():
        yield m.topic, m.message, m.log_time_ns


def replay_bag(path: Path, overrides: Mapping[str, object] | None = None) -> Mismatch:
    """Replay a bag's inputs through a rebuilt supervisor and compare the outputs.

    Raises:
        BagError: the file is not a valid hev_ems bag.
        ConfigError: an override is invalid.
    """
    reader = BagReader(path)
    return _replayable(path, replay(_setup_of(reader, overrides or {}), recorded(reader)))


def _replayable(path: Path, m: Mismatch) -> Mismatch:
    """``m``, unless the bag recorded no step: then nothing was compared.

    Raises:
        BagError: the bag holds no recorded setpoints.
    """
    if m.steps_recorded == 0:
        raise BagError(f'bag {str(path)!r} holds no recorded steps (no engine_on messages), so '
                       'there is nothing to compare a replay with')
    return m


def cmd_replay(args: argparse.Namespace) -> int:
    """``hev-ems replay FILE``: 0 on a match, 1 on a difference."""
    overrides = parse_set(args.set)
    reader = BagReader(args.file)
    setup = _setup_of(reader, overrides)
    warn_short_preview(setup.params.horizon_steps, setup.preview.steps,
                       f"the bag's preview ({setup.preview.steps} steps)")
    started = time.perf_counter()
    m = _replayable(args.file, replay(setup, recorded(reader)))
    wall = time.perf_counter() - started
    steps = m.steps_recorded + m.steps_unanswered_recorded
    driven_s = steps * setup.params.time_step_s
    if args.json:
        print_json({'file': str(args.file), 'overrides': overrides, 'ok': m.ok, **asdict(m),
                    'wall_time_s': wall, 'driven_s': driven_s})
    else:
        answers = (f', {m.steps_recorded} answered in the bag' if m.steps_unanswered_recorded
                   else '')
        print(f'replay of {args.file} ({setup.cycle.name}, {steps} steps{answers}'
              + (', overrides ' + ', '.join(f'{k}={v}' for k, v in overrides.items())
                 if overrides else '') + ')')
        print(m.table())
        if overrides and not m.ok:
            sets = ' '.join(f'--set {k}={v}' for k, v in overrides.items())
            print('the overrides give other plans, replayed on the recorded inputs (open loop); '
                  f'for their own closed-loop drive: hev-ems record ... {sets}')
        speed = driven_s / wall if wall > 0 else math.inf
        print(f'{wall:.2f} s wall for {driven_s:g} s of driving ({speed:.0f}x real time)')
    # On the virtual clock of a replay no deadline is measured.
    warn_fallbacks(m.steps_replayed, m.fallbacks_replayed, None, setup.params.time_budget_s)
    return 0 if m.ok else 1


# --- play and tune ------------------------------------------------------------------------
def rate(text: str) -> float:
    """Argparse type: a finite float >= 0."""
    try:
        value = float(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from err
    if not (math.isfinite(value) and value >= 0.0):
        raise argparse.ArgumentTypeError(f'{text!r} must be a finite number >= 0')
    return value


def cmd_play(args: argparse.Namespace) -> int:
    """``hev-ems play FILE``."""
    from hev_ems.ros.play import run

    return run(args.file, rate=args.rate, wait_timeout_s=args.wait_timeout, clock=args.clock,
               loops=args.loop)


def int_list(text: str) -> list[int]:
    """Argparse type: comma-separated integers (not 1e2 or 1.0, as for ``--set``)."""
    parts = [part for part in text.split(',') if part.strip()]
    if not parts or not all(INTEGER.fullmatch(part) for part in parts):
        raise argparse.ArgumentTypeError(f'{text!r} is not a comma-separated list of integers')
    return [int(part) for part in parts]


def loop_count(text: str) -> int:
    """Argparse type: passes of ``play --loop``, an integer >= 0 (0: until interrupted)."""
    value = integer(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f'{text} must be >= 0 (0: until interrupted)')
    return value


def tune_axes(args: argparse.Namespace,
              parse_axis: Any) -> tuple[dict[str, list[Any]], dict[str, str]]:
    """The sweep's axes: --horizon, --threshold-tol, then each --axis, in that order.

    Returns:
        (parameter -> values, parameter -> the option that gave them, ready for a value:
        '--horizon ' or '--axis target_mode=').

    Raises:
        ConfigError: a parameter given twice (two --axis, or a flag and an --axis).
    """
    flags: dict[str, tuple[str, list[Any] | None, list[Any]]] = {
        'horizon_steps': ('--horizon', args.horizon, DEFAULT_HORIZONS),
        'threshold_tol': ('--threshold-tol', args.threshold_tol, DEFAULT_TOLERANCES)}
    axes = {name: list(default if given is None else given)
            for name, (_, given, default) in flags.items()}
    options = {name: f'{option} ' for name, (option, _, _) in flags.items()}
    seen: set[str] = set()
    for text in args.axis:
        name, values = parse_axis(text)
        if name in seen:
            raise ConfigError(f'--axis {name} is given twice: give each parameter once, with '
                              'all its values (NAME=V1,V2,...)')
        if name in flags and flags[name][1] is not None:
            raise ConfigError(f'{flags[name][0]} and --axis {name} both give {name}: give one')
        seen.add(name)
        axes[name] = values
        options[name] = f'--axis {name}='
    return axes, options


def check_axes(meta: Mapping[str, str], axes: Mapping[str, Sequence[Any]],
               options: Mapping[str, str]) -> None:
    """Each value of the sweep on the bag's drive, the error naming the option that gave it.

    Raises:
        ConfigError: a value the supervisor does not accept.
    """
    for name, values in axes.items():
        for value in values:
            try:
                DriveSetup.from_metadata(meta, {name: value})
            except ConfigError as err:
                raise ConfigError(f'{options[name]}{value}: {err}') from err


def cmd_tune(args: argparse.Namespace) -> int:
    """``hev-ems tune FILE``: the closed-loop sweep against the offline optimum.

    Every check comes first (the bag, the grid, the output folder and the final names), then
    the MILP and the drives; the PNG and the JSON are written as one set.
    """
    from hev_ems.online import tuning
    from hev_ems.plotting import plot_lines

    engine = engine_options(args)
    axes, options = tune_axes(args, tuning.parse_axis)
    reader = BagReader(args.file)
    setup = _setup_of(reader, {})
    meta = reader.metadata()[METADATA_NAME]
    check_time_step('--axis', axes.get('time_step_s', ()), setup.cycle.time_step_s, BAG_STEP,
                    NEW_BAG)
    check_axes(meta, axes, options)
    warnings = tuning.check_grid(meta, axes)
    out = prepare_folder(args.out)
    stem = f'tune-{Path(args.file).stem}'
    names = {'png': f'{stem}.png', 'json': f'{stem}.json'}
    check_names(out, names.values())
    for warning in warnings:
        warn(warning)
    combos = len(tuning.combinations(axes))
    started = time.perf_counter()
    info(f'offline optimum of {setup.cycle.name}: MILP (HiGHS, time limit '
         f'{args.milp_time_limit:g} s) ...', args.json)
    offline = tuning.offline_optimum(setup, args.milp_time_limit)
    progress = Progress(combos, f'{combos} closed-loop drives', enabled=not args.json)

    def done(case: tuning.CaseResult) -> None:
        progress.update(note=', '.join(f'{k}={v}' for k, v in case.params))

    try:
        cases = tuning.sweep(meta, axes, engine=engine, on_done=done)
    finally:
        progress.close()
    wall = time.perf_counter() - started
    x, series = tuning.gap_series(cases, offline)
    plot = {'png': str(out / names['png'])} if series else {}
    data = {'file': str(args.file), 'cycle': setup.cycle.name, 'axes': axes,
            'scheduler': engine.scheduler, **tuning.report(cases, offline),
            'wall_time_s': wall, **plot}
    with OutputSet(out) as written:
        if series:
            plot_lines(
                written.path(names['png']), series, x, 'fuel above the offline optimum, final '
                'battery priced [%]', f'{setup.cycle.name} closed loop from '
                f'{setup.initial_energy_frac:g}: gap to the offline {offline.method.upper()}',
                logx=x == 'threshold_tol')
        write_json(written.path(names['json']), data)
    if args.json:
        print_json(data)
    else:
        print(tuning.table(cases, offline))
        print(f'{combos} drives ({engine.scheduler}) in {wall:.1f} s wall; wrote '
              f'{", ".join([*plot.values(), str(out / names["json"])])}')
    return 0


# --- registration -------------------------------------------------------------------------
def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the bag sub-commands."""
    p = sub.add_parser('bag', help='inspect a recorded bag')
    bag_sub = p.add_subparsers(dest='bag_command', metavar='COMMAND')
    bag_sub.required = True
    q = bag_sub.add_parser('info', help="topics, counts, duration and the stored 'hev_ems' "
                                        'parameters of a bag')
    q.add_argument('file', type=Path)
    q.add_argument('--json', action='store_true', help='print one JSON object')
    q.set_defaults(handler=cmd_bag_info)

    p = sub.add_parser('bags', help='the committed bags')
    bags_sub = p.add_subparsers(dest='bags_command', metavar='COMMAND')
    bags_sub.required = True
    q = bags_sub.add_parser('regenerate', help='rewrite the committed bags and their README '
                                               '(virtual clock, in process: byte-identical)')
    q.add_argument('dir', type=out_folder)
    q.set_defaults(handler=cmd_regenerate)

    p = sub.add_parser('replay', help="feed a bag's inputs to a rebuilt supervisor and "
                                      'compare its setpoints and fallbacks with the recorded '
                                      'ones, step by step (exit 1 on a difference)')
    p.add_argument('file', type=Path)
    p.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                   help='change a supervisor parameter from the recorded one, repeatable '
                        "(time_step_s is the bag's)")
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.set_defaults(handler=cmd_replay)

    p = sub.add_parser('play', help="publish a bag's inputs and /clock to a running "
                                    'supervisor (use_sim_time:=true)')
    p.add_argument('file', type=Path)
    p.add_argument('--rate', type=rate, default=1.0,
                   help='playback speed, a multiple of real time (default 1); 0 = no pacing, '
                        'inputs a busy supervisor answers late then count as stale')
    p.add_argument('--wait-timeout', type=positive, default=30.0,
                   help='how long to wait for the supervisor to subscribe, and at most for '
                        'its last answers [s] (default 30; those stop being waited for once '
                        'none came for 3 s)')
    p.add_argument('--clock', choices=('recorded', 'generated', 'none'), default='recorded',
                   help="/clock: the bag's (default), one made from the log times (as ros2 "
                        'bag play --clock), or none (the four inputs only)')
    p.add_argument('--loop', type=loop_count, nargs='?', const=0, default=1, metavar='N',
                   help='play N passes (no N: until Ctrl-C, as ros2 bag play --loop); the '
                        'clock jumps back at each pass')
    p.set_defaults(handler=cmd_play)

    p = sub.add_parser('tune', help='closed-loop sweep of supervisor parameters (horizon x '
                                    "tolerance x ...) over a bag's drive, against the offline "
                                    'optimum')
    p.add_argument('file', type=Path)
    p.add_argument('--horizon', type=int_list, default=None,
                   help='horizons [steps], comma-separated (default 30,60,120,300)')
    p.add_argument('--threshold-tol', type=float_list, default=None,
                   help='TB-LP tolerances, comma-separated (default 1e-1,1e-2,1e-3)')
    p.add_argument('--axis', action='append', default=[], metavar='NAME=V1,V2',
                   help='one more axis: any parameter of the supervisor algorithm '
                        '(SupervisorParams), e.g. target_mode=fixed,'
                        'reference (repeatable, each parameter once; horizon_steps/'
                        'threshold_tol instead of the two above)')
    add_engine_args(p, default='local')
    p.add_argument('--milp-time-limit', type=positive, default=120.0,
                   help='time limit of the offline MILP [s]; beyond it offline TB-LP is the '
                        'reference (default 120)')
    p.add_argument('--out', type=out_folder, default=DEFAULT_OUT,
                   help=f'folder for the PNG and the JSON (default {DEFAULT_OUT})')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.set_defaults(handler=cmd_tune)


def cmd_regenerate(args: argparse.Namespace) -> int:
    """``hev-ems bags regenerate DIR``."""
    started = time.perf_counter()
    folder: Path = args.dir
    prepare_folder(folder, 'bags regenerate')
    names = [spec.name for spec in BAG_SPECS] + ['README.md']
    check_names(folder, names, 'bags regenerate')
    # The README is rewritten; one that this command did not write is somebody's work.
    readme_file = folder / 'README.md'
    if readme_file.is_file() and not readme_file.read_text(
            encoding='utf-8', errors='replace').startswith(README_TITLE):
        raise OutputError(f'{readme_file} exists and is not the bags README ({README_TITLE!r}); '
                          'regenerate into the bags folder or an empty one')
    summaries = regenerate(folder)
    for s in summaries:
        print(f'{args.dir / s.spec.name}: {s.size_bytes / 1e6:.2f} MB, {s.messages} messages, '
              f'{s.steps} steps, fuel {s.fuel_g:.2f} g, final battery {s.final_energy_frac:.4f},'
              f' fallbacks {s.fallbacks}')
    print(f'wrote {len(summaries)} bags and {args.dir / "README.md"} in '
          f'{time.perf_counter() - started:.1f} s')
    return 0

