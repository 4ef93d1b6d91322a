"""Arguments and set-up shared by the sub-commands."""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hev_ems.algorithms.tblp import TblpOptions, ThresholdRule
from hev_ems.backends import Backend, BackendName, make_backend
from hev_ems.errors import ConfigError
from hev_ems.powertrain.config import VehicleParams, load_vehicle
from hev_ems.powertrain.cycles import Cycle, load_cycle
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


def float_list(text: str) -> list[float]:
    """Argparse type: comma-separated floats."""
    try:
        values = [float(part) for part in text.split(',') if part.strip()]
    except ValueError as err:
        raise argparse.ArgumentTypeError(
            f'{text!r} is not a comma-separated list of numbers'
        ) from err
    if not values or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f'{text!r} must list finite numbers')
    return values


def add_vehicle_args(p: argparse.ArgumentParser, cycle: bool = True) -> None:
    """--vehicle, --cycle and --dt."""
    p.add_argument(
        '--vehicle',
        type=Path,
        default=None,
        help='vehicle parameter file (default: the package config/vehicle.yaml)',
    )
    if cycle:
        p.add_argument(
            '--cycle',
            default='nedc',
            help='built-in cycle (nedc, ece15, eudc, nedc-hilly, synthetic-1, '
            'synthetic-2), fastsim:udds or fastsim:hwfet, or a CSV file (default: nedc)',
        )
        p.add_argument(
            '--dt',
            type=positive,
            default=None,
            help="sampling time [s] (default: the cycle's own, 1 s for built-ins)",
        )


def add_battery_args(p: argparse.ArgumentParser, start: float = 0.5) -> None:
    """Battery fractions of the usable capacity."""
    g = p.add_argument_group('battery (fractions of the usable capacity)')
    g.add_argument('--eb-start', type=fraction, default=start, help=f'E_b,0 (default {start})')
    g.add_argument(
        '--eb-target',
        type=fraction,
        default=None,
        help='E_b,target (default: = --eb-start, charge-sustaining)',
    )
    g.add_argument('--eb-min', type=fraction, default=0.0, help='E_b,min (default 0)')
    g.add_argument('--eb-max', type=fraction, default=1.0, help='E_b,max (default 1)')


def add_solver_args(p: argparse.ArgumentParser) -> None:
    """TB-LP and backend options."""
    g = p.add_argument_group('solver')
    g.add_argument(
        '--backend',
        choices=[b.value for b in BackendName],
        default='fast',
        help='LP solver for TB-LP: fast (exact special-purpose, default) or highs',
    )
    g.add_argument(
        '--threshold-rule',
        choices=[r.value for r in ThresholdRule],
        default=ThresholdRule.PRICE.value,
        help='price (default: threshold on the battery-energy price) or paper '
        '(Algorithm 1: largest feasible b_th)',
    )
    g.add_argument(
        '--threshold-tol',
        type=positive,
        default=1e-3,
        help='bisection tolerance: Delta b_tol (paper rule) or relative price '
        'bracket (price rule) (default 1e-3)',
    )
    g.add_argument(
        '--formulation',
        choices=[f.value for f in Formulation],
        default='hull',
        help="form of Eq. (1): hull (default) or bigm (the paper's Eq. 3)",
    )
    g.add_argument(
        '--k-eps',
        type=positive,
        default=DEFAULT_SLACK_PENALTY,
        help=f'slack penalty k_eps of Eq. (36) (default {DEFAULT_SLACK_PENALTY:g})',
    )
    g.add_argument(
        '--milp-time-limit',
        type=positive,
        default=600.0,
        help='time limit of a MILP solve [s] (default 600)',
    )
    g.add_argument(
        '--milp-gap',
        type=positive,
        default=1e-4,
        help='relative MIP gap at which the MILP stops (default 1e-4 = 0.01 %%)',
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


FASTSIM_PREFIX = 'fastsim:'


def resolve_cycle(spec: str, time_step_s: float | None = None) -> Cycle:
    """A built-in cycle, a CSV file, or ``fastsim:NAME`` (a cycle shipped with FASTSim)."""
    if spec.strip().lower().startswith(FASTSIM_PREFIX):
        from hev_ems.fastsim.adapter import load_cycle as load_fastsim_cycle
        from hev_ems.powertrain.cycles import resample

        cycle = load_fastsim_cycle(spec.strip()[len(FASTSIM_PREFIX) :])
        return cycle if time_step_s is None else resample(cycle, time_step_s)
    return load_cycle(spec, time_step_s)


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


def milp_backend(args: argparse.Namespace) -> Backend:
    """HiGHS, configured for the MILP."""
    return make_backend(
        BackendName.HIGHS, time_limit_s=args.milp_time_limit, mip_rel_gap=args.milp_gap
    )


def print_json(data: Any) -> None:
    """One JSON object on stdout."""
    json.dump(data, sys.stdout, indent=2, sort_keys=False)
    sys.stdout.write('\n')


def info(message: str, quiet: bool = False) -> None:
    """A progress note on stderr (stdout stays clean for --json)."""
    if not quiet:
        print(message, file=sys.stderr)
