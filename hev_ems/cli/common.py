"""Arguments and set-up shared by the sub-commands."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hev_ems.algorithms.tblp import TblpOptions, ThresholdRule
from hev_ems.backends import Backend, BackendName, make_backend
from hev_ems.errors import ConfigError, OutputError
from hev_ems.fastsim.adapter import FASTSIM_PREFIX, resolve_cycle
from hev_ems.online.supervisor import RANGES
from hev_ems.powertrain.config import VehicleParams, load_vehicle
from hev_ems.powertrain.cycles import BUILTIN_CYCLES, TIME_STEP_RANGE_S, Cycle
from hev_ems.powertrain.model import StepMaps, check_drivable, step_maps
from hev_ems.powertrain.scenario import BatteryWindow, EnergyBounds
from hev_ems.problems import DEFAULT_SLACK_PENALTY, Formulation

DEFAULT_OUT = Path('hev-ems-output')


def fraction(text: str) -> float:
    """Argparse type: a finite float."""
    try:
        value = float(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from err
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f'{text!r} is not a finite number')
    return value


def positive(text: str) -> float:
    """Argparse type: a finite float > 0."""
    value = fraction(text)
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f'{text!r} must be positive')
    return value


def mip_gap(text: str) -> float:
    """Argparse type: a relative MIP gap in (0, 1) (HiGHS stops at once at 1 or more)."""
    value = positive(text)
    if value >= 1.0:
        raise argparse.ArgumentTypeError(f'{text} is outside (0, 1)')
    return value


def threshold_tol(text: str) -> float:
    """Argparse type: a TB-LP tolerance in the range of the node's ``threshold_tol`` parameter.

    Finer tolerances than about 1e-16 cannot be met by a bisection in floating point (it would
    never end), so the CLI, the node and ``--set`` accept the same range.
    """
    value = fraction(text)
    low, high = RANGES['threshold_tol']
    if not low <= value <= high:
        raise argparse.ArgumentTypeError(f'{text} is outside [{low:g}, {high:g}]')
    return value


def slack_penalty(text: str) -> float:
    """Argparse type: k_eps in the range every method accepts (the node's ``k_eps`` range).

    Below it the final-energy shortfall (k_eps / 10) would be cheaper than fuel; above it only
    the LPs' numerics suffer.
    """
    value = positive(text)
    low, high = RANGES['k_eps']
    if not low <= value <= high:
        raise argparse.ArgumentTypeError(f'{text} is outside [{low:g}, {high:g}]')
    return value


def time_step(text: str) -> float:
    """Argparse type: a sampling time in the range a cycle allows [s], checked before sampling."""
    value = fraction(text)
    low, high = TIME_STEP_RANGE_S
    if not low <= value <= high:
        raise argparse.ArgumentTypeError(f'{text} is outside [{low:g}, {high:g}] s')
    return value


def float_list(text: str) -> list[float]:
    """Argparse type: comma-separated floats, each once (a trailing comma is allowed)."""
    parts = text.split(',')
    if parts and not parts[-1].strip():
        parts = parts[:-1]
    if any(not part.strip() for part in parts):
        raise argparse.ArgumentTypeError(f'{text!r} has an empty item (two commas in a row?)')
    try:
        values = [float(part) for part in parts]
    except ValueError as err:
        raise argparse.ArgumentTypeError(
            f'{text!r} is not a comma-separated list of numbers'
        ) from err
    if not values or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f'{text!r} must list finite numbers')
    twice = next((v for i, v in enumerate(values) if v in values[:i]), None)
    if twice is not None:
        raise argparse.ArgumentTypeError(f'{text!r} lists {twice:g} twice')
    return values


def vehicle_file(text: str) -> Path:
    """Argparse type: the path of a vehicle file, not empty and not a folder."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f'{text!r} is an empty path, expected a vehicle file')
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f'{text} is a folder, expected a vehicle file')
    return path


def cycle_spec(text: str) -> str:
    """Argparse type: a cycle name or a CSV path, not empty and not a folder.

    A built-in name wins over a folder of that name, as in :func:`resolve_cycle`.
    """
    key = text.strip().lower()
    if not key:
        raise argparse.ArgumentTypeError(
            f'{text!r} is empty, expected a built-in cycle, fastsim:NAME or a CSV file'
        )
    if key not in BUILTIN_CYCLES and not key.startswith(FASTSIM_PREFIX) and Path(text).is_dir():
        raise argparse.ArgumentTypeError(f'{text} is a folder, expected a CSV file')
    return text


def add_vehicle_args(p: argparse.ArgumentParser, cycle: bool = True) -> None:
    """--vehicle, --cycle and --dt."""
    p.add_argument(
        '--vehicle',
        type=vehicle_file,
        default=None,
        help='vehicle parameter file (default: the package config/vehicle.yaml)',
    )
    if cycle:
        p.add_argument(
            '--cycle',
            type=cycle_spec,
            default='nedc',
            help='built-in cycle (nedc, ece15, eudc, nedc-hilly, synthetic-1, '
            'synthetic-2), fastsim:udds or fastsim:hwfet, or a CSV file (default: nedc)',
        )
        p.add_argument(
            '--dt',
            type=time_step,
            default=None,
            help="sampling time [s] (default: the cycle's own, 1 s for built-ins)",
        )


def add_battery_args(p: argparse.ArgumentParser, start: float = 0.5, target: bool = True) -> None:
    """Battery fractions of the usable capacity.

    Args:
        p: the parser.
        start: the default of --eb-start.
        target: whether --eb-target applies; if not, it is hidden and the command rejects it
            (a parse error would not say why).
    """
    g = p.add_argument_group('battery (fractions of the usable capacity)')
    g.add_argument('--eb-start', type=fraction, default=start, help=f'E_b,0 (default {start})')
    g.add_argument(
        '--eb-target',
        type=fraction,
        default=None,
        help='E_b,target (default: = --eb-start, charge-sustaining)'
        if target
        else argparse.SUPPRESS,
    )
    g.add_argument('--eb-min', type=fraction, default=0.0, help='E_b,min (default 0)')
    g.add_argument('--eb-max', type=fraction, default=1.0, help='E_b,max (default 1)')


SOLVER_READERS: dict[str, tuple[str, tuple[str, ...]]] = {
    'backend': ('--backend', ('tblp', 'relaxed')),
    'threshold_rule': ('--threshold-rule', ('tblp',)),
    'threshold_tol': ('--threshold-tol', ('tblp',)),
    'formulation': ('--formulation', ('tblp', 'milp', 'relaxed')),
    'k_eps': ('--k-eps', ('tblp', 'milp', 'relaxed')),
    'milp_time_limit': ('--milp-time-limit', ('milp',)),
    'milp_gap': ('--milp-gap', ('milp',)),
    'milp_form': ('--milp-form', ('milp',)),
}
"""Each solver option's flag and the methods that read it (DP and ECMS read none)."""

SOLVER_DEFAULTS: dict[str, Any] = {
    'backend': BackendName.FAST.value,
    'threshold_rule': ThresholdRule.PRICE.value,
    'threshold_tol': 1e-3,
    'formulation': Formulation.HULL.value,
    'k_eps': DEFAULT_SLACK_PENALTY,
    'milp_time_limit': 600.0,
    'milp_gap': 1e-4,
    'milp_form': 'projected',
}
"""The solver options' defaults (``add_solver_args``)."""


def check_solver_args(args: argparse.Namespace, command: str, methods: Iterable[str]) -> None:
    """Reject a solver option set away from its default that no method of the run reads.

    An option given at its default value cannot be told from one not given; it changes
    nothing either way.

    Args:
        args: the arguments.
        command: the command, for the message.
        methods: the methods the command runs.

    Raises:
        ConfigError: an option does not apply.
    """
    runs = list(methods)
    for name, (flag, readers) in SOLVER_READERS.items():
        value = getattr(args, name, None)
        if value != SOLVER_DEFAULTS[name] and not set(readers) & set(runs):
            shown = f'{value:g}' if isinstance(value, float) else value
            verb = 'reads' if len(readers) == 1 else 'read'
            raise ConfigError(f'{flag} {shown} does not apply: {command} runs '
                              f'{", ".join(runs)}; only {_and(readers)} {verb} it')


def _and(names: Sequence[str]) -> str:
    """'a', 'a and b', 'a, b and c'."""
    return names[0] if len(names) == 1 else f'{", ".join(names[:-1])} and {names[-1]}'


def add_solver_args(p: argparse.ArgumentParser, *, threshold_rule: bool = True) -> None:
    """TB-LP and backend options (which methods read them: ``SOLVER_READERS``).

    Args:
        p: the sub-command's parser.
        threshold_rule: list ``--threshold-rule`` in the help; False for a command that
            refuses it with a reason (jcurve marks the plans of both rules).
    """
    g = p.add_argument_group('solver')
    g.add_argument(
        '--backend',
        choices=[b.value for b in BackendName],
        default=SOLVER_DEFAULTS['backend'],
        help='LP solver for TB-LP: fast (exact special-purpose, default) or highs',
    )
    g.add_argument(
        '--threshold-rule',
        choices=[r.value for r in ThresholdRule],
        default=SOLVER_DEFAULTS['threshold_rule'],
        help='price (default: threshold on the battery-energy price) or paper '
        '(Algorithm 1: largest feasible b_th)' if threshold_rule else argparse.SUPPRESS,
    )
    g.add_argument(
        '--threshold-tol',
        type=threshold_tol,
        default=SOLVER_DEFAULTS['threshold_tol'],
        help='bisection tolerance: Delta b_tol (paper rule) or relative price '
        f'bracket (price rule), in [{RANGES["threshold_tol"][0]:g}, '
        f'{RANGES["threshold_tol"][1]:g}] (default 1e-3)',
    )
    g.add_argument(
        '--formulation',
        choices=[f.value for f in Formulation],
        default=SOLVER_DEFAULTS['formulation'],
        help="form of Eq. (1): hull (default) or bigm (the paper's Eq. 3)",
    )
    g.add_argument(
        '--k-eps',
        type=slack_penalty,
        default=SOLVER_DEFAULTS['k_eps'],
        help=f'slack penalty k_eps of Eq. (36), in [{RANGES["k_eps"][0]:g}, '
        f'{RANGES["k_eps"][1]:g}] (default {DEFAULT_SLACK_PENALTY:g})',
    )
    g.add_argument(
        '--milp-time-limit',
        type=positive,
        default=SOLVER_DEFAULTS['milp_time_limit'],
        help='time limit of a MILP solve [s] (default 600)',
    )
    g.add_argument(
        '--milp-gap',
        type=mip_gap,
        default=SOLVER_DEFAULTS['milp_gap'],
        help='relative MIP gap at which the MILP stops (default 1e-4 = 0.01 %%)',
    )
    g.add_argument(
        '--milp-form',
        choices=('projected', 'rows'),
        default=SOLVER_DEFAULTS['milp_form'],
        help="the MILP on each step's value functions, then the scheduled LP at its schedule "
        "(projected, default: the same optimum, faster), or in its own rows (rows: to "
        'cross-check)',
    )


@dataclass(frozen=True, kw_only=True, slots=True)
class Inputs:
    """What a sub-command works on."""

    vehicle: VehicleParams
    cycle: Cycle
    maps: StepMaps
    window: BatteryWindow

    @property
    def bounds(self) -> EnergyBounds:
        """Solver keyword arguments of the battery window [J]."""
        return self.window.energies_j(self.vehicle.battery.energy_capacity_j)


def load_inputs(args: argparse.Namespace, window: BatteryWindow | None = None) -> Inputs:
    """Vehicle, cycle, per-step maps and battery window from the arguments.

    Raises:
        HevEmsError: any of them is invalid, or the vehicle cannot drive the cycle.
    """
    vehicle = load_vehicle(args.vehicle)
    cycle = resolve_cycle(args.cycle, args.dt)
    maps = step_maps(vehicle, cycle)
    check_drivable(maps)
    if window is None:
        window = BatteryWindow(
            start_frac=args.eb_start,
            target_frac=args.eb_target,
            min_frac=args.eb_min,
            max_frac=args.eb_max,
        )
    return Inputs(vehicle=vehicle, cycle=cycle, maps=maps, window=window)


def tblp_options(args: argparse.Namespace) -> TblpOptions:
    """TB-LP options from the arguments."""
    try:
        return TblpOptions(
            threshold_tol=args.threshold_tol,
            rule=ThresholdRule(args.threshold_rule),
            slack_penalty=args.k_eps,
            formulation=Formulation(args.formulation),
        )
    except ValueError as err:
        raise ConfigError(str(err)) from err


def lp_backend(args: argparse.Namespace) -> Backend:
    """The backend for TB-LP's LPs."""
    return make_backend(args.backend)


def milp_projected(args: argparse.Namespace) -> bool:
    """Whether ``--milp-form`` asks for the projected MILP (the default)."""
    return str(getattr(args, 'milp_form', SOLVER_DEFAULTS['milp_form'])) == 'projected'


def milp_backend(args: argparse.Namespace) -> Backend:
    """HiGHS, configured for the MILP."""
    return make_backend(
        BackendName.HIGHS, time_limit_s=args.milp_time_limit, mip_rel_gap=args.milp_gap
    )


def finite(value: Any) -> Any:
    """``value`` with every NaN or infinity replaced by None (JSON null), numpy scalars as floats.

    JSON has no NaN: Python's ``NaN`` token is rejected by strict parsers.
    """
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, (str, int)):
        return value
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def json_text(data: Any) -> str:
    """Strict JSON of ``data`` (non-finite numbers as null), indented, with a final newline."""
    return json.dumps(finite(data), indent=2, allow_nan=False) + '\n'


def print_json(data: Any) -> None:
    """One JSON object on stdout."""
    sys.stdout.write(json_text(data))


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as strict JSON (see :func:`json_text`)."""
    path.write_text(json_text(data), encoding='utf-8')


def out_folder(text: str) -> Path:
    """Argparse type: an output folder, not empty (Path('') would be the current folder)."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f'{text!r} is an empty path, expected a folder')
    return Path(text)


def out_file(text: str) -> Path:
    """Argparse type: an output file's path, not empty."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f'{text!r} is an empty path, expected a file name')
    return Path(text)


def add_output_args(p: argparse.ArgumentParser, files: str) -> None:
    """--out FOLDER and --no-files, one or the other (--out with --no-files would be ignored).

    Args:
        p: the command's parser.
        files: what the folder receives, for the help ('the trajectory CSV, PNG and JSON').
    """
    group = p.add_mutually_exclusive_group()
    group.add_argument('--out', type=out_folder, default=DEFAULT_OUT,
                       help=f'folder for {files} (default {DEFAULT_OUT})')
    group.add_argument('--no-files', action='store_true', help=f'write none of {files}')


def prepare_folder(folder: Path, option: str = '--out', named: Path | None = None) -> Path:
    """Create an output folder and check that files can be written in it, before computing.

    Args:
        folder: the folder.
        option: the command-line option that named it, for the message.
        named: what the option named, if not the folder itself (a file in it).

    Raises:
        OutputError: the folder cannot be created or written.
    """
    what = f'{option} {named if named is not None else folder}'
    where = '' if named is None else f' {folder}'
    existing = next((p for p in (folder, *folder.parents) if p.exists()), None)
    if existing is not None and not existing.is_dir():
        raise OutputError(f'{what}: {existing} is a file, not a folder')
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as err:
        raise OutputError(
            f'{what}: cannot write in the folder{where}: {err.strerror or err}'
        ) from err
    return folder


def check_names(folder: Path, names: Iterable[str], option: str = '--out') -> None:
    """Check that no output file of a run would replace a folder, before computing.

    Raises:
        OutputError: a folder has the name of one of the files.
    """
    for name in names:
        if (folder / name).is_dir():
            raise OutputError(
                f'{option} {folder}: {folder / name} is a folder, expected a file name '
                '(the output file would replace it)'
            )


def prepare_file(path: Path, option: str, suffix: str | None = None) -> Path:
    """Check an output file's name and that its folder can be written, before computing.

    Raises:
        ConfigError: the name does not end in ``suffix``.
        OutputError: the path is a folder, or its folder cannot be created or written.
    """
    if suffix is not None and path.suffix != suffix:
        raise ConfigError(f'{option} {path}: the file name must end in {suffix}')
    if path.is_dir():
        raise OutputError(f'{option} {path}: is a folder, expected a file name')
    prepare_folder(path.parent, option, named=path)
    return path


class OutputSet:
    """Output files written as one set: under temporary names, renamed only when all are done.

    So a failure or an interrupt never leaves a new CSV beside an older PNG and JSON of the
    same names. Use as a context manager: on an exception the temporary files are removed.
    """

    def __init__(self, folder: Path, option: str = '--out') -> None:
        self.folder = folder
        self.option = option
        self._pending: list[tuple[Path, Path]] = []

    def path(self, name: str) -> Path:
        """A temporary path for the file ``name`` in the folder (same suffix, hidden)."""
        final = self.folder / name
        self._pending.append((self._hidden(final, 'partial'), final))
        return self._pending[-1][0]

    def _hidden(self, final: Path, kind: str) -> Path:
        return self.folder / f'.{final.stem}.{os.getpid()}.{kind}{final.suffix}'

    def commit(self) -> None:
        """Rename every temporary file to its final name: all of them, or none.

        The older files are kept under a second name (a hard link) until every rename has
        succeeded, and put back if one fails.

        Raises:
            OutputError: a final name cannot be written (nothing is replaced, as far as the
                file system allows: where it has no hard links an older file is not kept).
        """
        try:
            check_names(self.folder, [final.name for _, final in self._pending], self.option)
            older = self._keep_older()
            done: list[Path] = []
            try:
                for temp, final in self._pending:
                    os.replace(temp, final)
                    done.append(final)
            except BaseException as err:
                lost = self._put_back(done, older)
                if isinstance(err, OSError):
                    left = ', '.join(map(str, lost)) + ' replaced' if lost else 'none replaced'
                    raise OutputError(
                        f'{self.option} {self.folder}: cannot write {final}: '
                        f'{err.strerror or err} (files of the set: {left})'
                    ) from err
                raise
            for kept in older.values():
                kept.unlink(missing_ok=True)
        finally:
            self.discard()

    def _keep_older(self) -> dict[Path, Path]:
        """A second name of each older file that the set replaces (final name -> kept)."""
        older: dict[Path, Path] = {}
        for _, final in self._pending:
            kept = self._hidden(final, 'previous')
            with contextlib.suppress(OSError):  # no such file, or no hard links here
                kept.unlink(missing_ok=True)
                os.link(final, kept, follow_symlinks=False)
                older[final] = kept
        return older

    def _put_back(self, done: list[Path], older: dict[Path, Path]) -> list[Path]:
        """Undo the renames in ``done``: the older file back, or no file where none was.

        Returns:
            The files that stay replaced (an older file that could not be kept or put back).
        """
        lost = []
        for final in done:
            try:
                if final in older:
                    os.replace(older.pop(final), final)
                else:
                    final.unlink()
            except OSError:
                lost.append(final)
        for kept in older.values():
            kept.unlink(missing_ok=True)
        return lost

    def discard(self) -> None:
        """Remove the temporary files."""
        for temp, _ in self._pending:
            temp.unlink(missing_ok=True)
        self._pending.clear()

    def __enter__(self) -> OutputSet:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.discard()


def info(message: str, quiet: bool = False) -> None:
    """A progress note on stderr (stdout stays clean for --json)."""
    if not quiet:
        print(message, file=sys.stderr)


def warn(message: str) -> None:
    """One ``hev-ems: warning: ...`` line on stderr (the exit status stays as it is)."""
    print(f'hev-ems: warning: {message}', file=sys.stderr)
