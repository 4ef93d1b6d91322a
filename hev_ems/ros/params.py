"""The supervisor node's ROS parameters: descriptors, validation, and the QoS profiles.

The core's parameters (:class:`SupervisorParams`) come with their ranges and choices from
:mod:`hev_ems.online.supervisor`; the node adds its own (``NODE_RANGES`` / ``NODE_CHOICES``):
staleness, the step window, the heartbeat rate, ``autostart`` and the input and output QoS.
The QoS defaults equal the profiles the bags record as ``offered_qos_profiles``
(:mod:`hev_ems.bag.topics`), which a test checks.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import fields
from pathlib import Path
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from hev_ems.errors import ConfigError
from hev_ems.online.supervisor import CHOICES, RANGES, SupervisorParams
from hev_ems.powertrain.config import default_config_path, load_vehicle, read_yaml
from hev_ems.ros.entry import params_files

NODE_NAME = 'hev_ems_supervisor'

DESCRIPTIONS = {
    'horizon_steps': 'steps planned ahead; a longer received horizon is cut',
    'time_step_s': 'time step of the horizons [s]',
    'threshold_tol': 'TB-LP bisection tolerance [-]',
    'threshold_rule': 'TB-LP threshold rule',
    'time_budget_s': 'wall time allowed per step [s]',
    'min_energy_frac': 'E_b,min / capacity [-]',
    'max_energy_frac': 'E_b,max / capacity [-]',
    'target_mode': 'final-energy condition of each horizon (price: valued at lambda)',
    'target_frac': 'E_b,target / capacity (the reference in reference mode) [-]',
    'reference_time_constant_s': 'time constant of the reference mode [s]',
    'price_default': 'price mode: starting battery-energy price lambda_0 [J fuel / J battery]',
    'price_gain_p': 'price mode: proportional gain on the energy-fraction error [-]',
    'price_gain_i': 'price mode: integral gain on the energy-fraction error [1/s]',
    'price_gain_cubic': 'price mode: gain on the cube of the energy-fraction error [-]',
    'price_time_constant_s': 'price mode: time constant of the preview-price filter [s]',
    'price_preview_weight': 'price mode: weight of the preview price in the base price [-]',
    'price_preview_time_s': 'price mode: preview length at which the weight is halved [s]',
    'price_kinetic_weight': 'price mode: share of kinetic energy expected back by braking [-]',
    'price_end_credit': 'price mode, start cost: credit of a run paying at the horizon end [-]',
    'k_eps': 'slack penalty k_eps of Eq. (36) [J/J]',
    'backend': 'LP solver',
    'strategy': 'energy management strategy',
    'vehicle_config': "vehicle YAML ('' = the package's config/vehicle.yaml)",
    'max_input_age_s': 'inputs older than this on the ROS clock are stale [s]',
    'input_sync_window_s': 'inputs of one step are sent within this of each other (0: off) [s]',
    'autostart': 'configure and activate at start-up (else wait for lifecycle transitions)',
    'heartbeat_rate_hz': '/diagnostics heartbeat rate, also without inputs [Hz]',
    'input_reliability': 'QoS reliability of the input subscriptions (from the next configure)',
    'input_depth': 'QoS keep-last depth of the input subscriptions (from the next configure)',
    'output_reliability': 'QoS reliability of the output publishers (from the next configure)',
    'output_depth': 'QoS keep-last depth of the output publishers (from the next configure)',
}
"""Parameter descriptions."""

NODE_RANGES: dict[str, tuple[float, float]] = {
    'max_input_age_s': (0.01, 3600.0),
    'input_sync_window_s': (0.0, 10.0),
    'heartbeat_rate_hz': (0.01, 100.0),
    'input_depth': (1, 1000),
    'output_depth': (1, 1000),
}
RELIABILITY = {'reliable': ReliabilityPolicy.RELIABLE,
               'best_effort': ReliabilityPolicy.BEST_EFFORT}
"""The QoS reliability choices of a parameter and the policies they stand for."""
NODE_CHOICES: dict[str, tuple[str, ...]] = {
    'input_reliability': tuple(RELIABILITY),
    'output_reliability': tuple(RELIABILITY),
}
#: Read at configure: a run-time change is accepted and takes effect at the next configure
#: (cleanup, then configure). The heartbeat rate applies at once (the timer's period changes).
AT_CONFIGURE = ('input_reliability', 'input_depth', 'output_reliability', 'output_depth')


def defaults() -> dict[str, Any]:
    """The node's defaults: the package's config/supervisor.yaml."""
    data = read_yaml(default_config_path('supervisor.yaml'))
    try:
        return dict(data[NODE_NAME]['ros__parameters'])
    except (KeyError, TypeError) as err:
        raise ConfigError(f'supervisor.yaml lacks {NODE_NAME}: ros__parameters: ({err})') from err


def descriptor(name: str) -> ParameterDescriptor:
    """Description and range of a parameter (ranges from the core's table and NODE_RANGES)."""
    return range_descriptor(name, NODE_RANGES.get(name) or RANGES.get(name),
                            NODE_CHOICES.get(name) or CHOICES.get(name),
                            DESCRIPTIONS.get(name, name))


def range_descriptor(name: str, span: tuple[float, float] | None,
                     choices: tuple[str, ...] | None, description: str = '',
                     ) -> ParameterDescriptor:
    """A descriptor that rclpy checks (the supervisor's and the bus's parameters).

    An integer range when both ends are ints, else a floating-point range; choices are only
    described (``validate`` checks them).
    """
    d = ParameterDescriptor(name=name, description=description)
    if choices:
        d.additional_constraints = 'one of: ' + ', '.join(choices)
    elif span is not None and isinstance(span[0], int) and isinstance(span[1], int):
        d.integer_range = [IntegerRange(from_value=span[0], to_value=span[1], step=1)]
    elif span is not None:
        d.floating_point_range = [FloatingPointRange(
            from_value=float(span[0]), to_value=float(span[1]), step=0.0)]
    return d


def unknown_overrides(names: Iterable[str], declared: Iterable[str]) -> list[str]:
    """Overrides (e.g. of a ``--params-file``) that name no parameter of the node, sorted.

    ROS ignores an override of an undeclared parameter, so a misspelt ``horizon_step: 60``
    would leave the default in force without a word. ``use_sim_time`` and rclpy's
    ``qos_overrides.*`` are parameters of every node.
    """
    known = set(declared) | {'use_sim_time'}
    return sorted(n for n in set(names) - known if not n.startswith('qos_overrides.'))


def _node_names(data: Any, prefix: str = '') -> list[str]:
    """The node names of a params file's mapping (namespaces may nest: ``ns: node: ...``)."""
    if not isinstance(data, dict):
        return []
    if 'ros__parameters' in data:
        return [prefix or '/']
    names: list[str] = []
    for key, value in data.items():
        name = str(key) if str(key).startswith('/') else f'{prefix}/{key}'
        names += _node_names(value, name.rstrip('/') if name != '/' else '')
    return names


def _matches(pattern: str, node: str) -> bool:
    """Whether a params-file node name (``*``: one token, ``**``: any) names ``node``."""
    pattern = pattern if pattern.startswith('/') else '/' + pattern
    for candidate in {pattern, pattern.replace('/**/', '/')}:  # '**' may stand for no token
        regex = ''.join('.*' if part == '**' else '[^/]*' if part == '*' else re.escape(part)
                        for part in re.split(r'(\*\*|\*)', candidate))
        if re.fullmatch(regex, node):
            return True
    return False


def stray_params_files(args: Sequence[str], node: str) -> list[str]:
    """Warnings for ``--params-file`` files with no entry for ``node`` (fully qualified).

    rcl applies only the entries whose name matches the node, so a file written for another
    name (``supervisor:``, or the node remapped with ``-r __node:=...``) would be ignored
    without a word.
    """
    warnings = []
    for path in params_files(args):
        try:
            names = _node_names(read_yaml(Path(path)))
        except (ConfigError, OSError):
            continue  # rcl has already read it; nothing to say that it did not
        if not any(_matches(name, node) for name in names):
            warnings.append(f'--params-file {path} holds no parameters for {node} (nor /**), '
                            f'only for {sorted(names)}: the file is ignored')
    return warnings


def params_of(values: dict[str, Any]) -> SupervisorParams:
    """ROS parameters onto the core's dataclass (the one place this mapping lives)."""
    known = {f.name for f in fields(SupervisorParams)}
    return SupervisorParams(**{k: v for k, v in values.items() if k in known})


def validate(merged: dict[str, Any], changes: dict[str, Any]) -> None:
    """Check a parameter set (the node's own and the core's).

    Raises:
        HevEmsError: a value outside its range or choices, or an unreadable vehicle file.
    """
    params_of(merged)
    if 'vehicle_config' in changes:
        load_vehicle(str(changes['vehicle_config']) or None)
    for name, (low, high) in NODE_RANGES.items():
        if name in merged and not low <= float(merged[name]) <= high:
            raise ConfigError(f'{name} = {merged[name]!r} is outside [{low:g}, {high:g}]')
    check_choices(merged, NODE_CHOICES)


def check_choices(values: dict[str, Any], choices: dict[str, tuple[str, ...]]) -> None:
    """Each given parameter of ``choices`` is one of its values (the supervisor's and the bus's).

    Raises:
        ConfigError: a value outside its choices.
    """
    for name, allowed in choices.items():
        if name in values and values[name] not in allowed:
            raise ConfigError(f'{name} = {values[name]!r}; allowed: {", ".join(allowed)}')


def qos(reliability: str, depth: int, name: str = 'reliability') -> QoSProfile:
    """A keep-last, volatile QoS profile (as the bags record it: hev_ems.bag.topics).

    Raises:
        ConfigError: ``reliability`` (the parameter ``name``) is not reliable or best_effort.
    """
    if reliability not in RELIABILITY:
        raise ConfigError(f'{name} = {reliability!r}; allowed: {", ".join(RELIABILITY)}')
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth),
                      reliability=RELIABILITY[reliability])


def qos_of(values: dict[str, Any], direction: str) -> QoSProfile:
    """The QoS of the node's ``direction`` ('input' or 'output') from its parameter values."""
    return qos(values[f'{direction}_reliability'], values[f'{direction}_depth'],
               f'{direction}_reliability')
