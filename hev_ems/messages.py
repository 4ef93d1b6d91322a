"""The project's ROS messages as plain data (dicts with the message fields), without ROS.

The supervisor runtime, the bag layer and replay all speak these; the ROS node converts them to
and from rclpy message objects in one generic place (:mod:`hev_ems.ros.convert`). Field names
and nesting follow the message definitions; ``byte`` fields are ints here.
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np

Plain = dict[str, Any]

TOPIC_TYPES = {
    'horizon/velocity': 'std_msgs/msg/Float64MultiArray',
    'horizon/gear': 'std_msgs/msg/Int32MultiArray',
    'horizon/power_request': 'std_msgs/msg/Float64MultiArray',
    'battery_state': 'sensor_msgs/msg/BatteryState',
    '/clock': 'rosgraph_msgs/msg/Clock',
    'engine_on': 'std_msgs/msg/Bool',
    'motor_power': 'std_msgs/msg/Float64',
    'plan/battery_energy': 'std_msgs/msg/Float64MultiArray',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
}
"""Every topic of the supervisor and the bus, with its type (relative names are remappable)."""

def bag_topic(topic: str) -> str:
    """The absolute name a topic has in a bag (the node runs in the root namespace)."""
    return '/' + topic.lstrip('/')


INPUT_TOPICS = ('/clock', 'horizon/velocity', 'horizon/gear', 'horizon/power_request',
                'battery_state')
OUTPUT_TOPICS = ('engine_on', 'motor_power', 'plan/battery_energy', '/diagnostics')

DIAGNOSTIC_NAME = 'hev_ems_supervisor: energy management'
LEVELS = {'ok': 0, 'warn': 1, 'error': 2, 'stale': 3}


def time_of(seconds: float) -> Plain:
    """builtin_interfaces/Time of a time in seconds (rounded to the nanosecond)."""
    ns = round(seconds * 1e9)
    return {'sec': int(ns // 1_000_000_000), 'nanosec': int(ns % 1_000_000_000)}


def seconds_of(stamp: Plain) -> float:
    """Seconds of a builtin_interfaces/Time."""
    return float(stamp['sec']) + 1e-9 * float(stamp['nanosec'])


def header(stamp_s: float, frame_id: str = '') -> Plain:
    """std_msgs/Header."""
    return {'stamp': time_of(stamp_s), 'frame_id': frame_id}


def _layout(label: str, size: int) -> Plain:
    return {'dim': [{'label': label, 'size': size, 'stride': size}], 'data_offset': 0}


def float_array(values: Any, label: str) -> Plain:
    """std_msgs/Float64MultiArray with one labelled dimension."""
    data = [float(v) for v in np.asarray(values, dtype=float).ravel()]
    return {'layout': _layout(label, len(data)), 'data': data}


def int_array(values: Any, label: str) -> Plain:
    """std_msgs/Int32MultiArray with one labelled dimension."""
    data = [int(v) for v in np.asarray(values).ravel()]
    return {'layout': _layout(label, len(data)), 'data': data}


def clock(seconds: float) -> Plain:
    """rosgraph_msgs/Clock."""
    return {'clock': time_of(seconds)}


def boolean(value: bool) -> Plain:
    """std_msgs/Bool."""
    return {'data': bool(value)}


def float64(value: float) -> Plain:
    """std_msgs/Float64."""
    return {'data': float(value)}


def battery_state(fraction: float, stamp_s: float, capacity_j: float) -> Plain:
    """sensor_msgs/BatteryState: percentage = E_b / capacity (0..1); unmeasured fields NaN.

    The percentage is a float32 in the message, so it is rounded here, where the message is
    made: the in-process drive, the DDS node and a replay of the bag then all see the same value.
    """
    nan = math.nan
    return {
        'header': header(stamp_s, 'battery'),
        'voltage': nan, 'temperature': nan, 'current': nan, 'charge': nan, 'capacity': nan,
        'design_capacity': nan, 'percentage': float(np.float32(fraction)),
        'power_supply_status': 0, 'power_supply_health': 0, 'power_supply_technology': 0,
        'present': True, 'cell_voltage': [], 'cell_temperature': [],
        'location': f'{_CAPACITY_PREFIX}{capacity_j:.6g} J', 'serial_number': '',
    }


_CAPACITY_PREFIX = 'usable energy capacity '
_CAPACITY_TEXT = re.compile(re.escape(_CAPACITY_PREFIX) + r'(\S+) J')


def stated_capacity_j(message: Any) -> float | None:
    """The capacity a :func:`battery_state` states in ``location`` [J], None if it states none.

    A BatteryState from another source (no such text, or none readable) states none.
    """
    try:
        found = _CAPACITY_TEXT.fullmatch(str(field(message, 'location')).strip())
        return float(found.group(1)) if found else None
    except (KeyError, AttributeError, TypeError, ValueError):
        return None


def diagnostics(stamp_s: float, level: str, message: str, values: dict[str, Any]) -> Plain:
    """diagnostic_msgs/DiagnosticArray with the supervisor's one DiagnosticStatus."""
    return {
        'header': header(stamp_s),
        'status': [{
            'level': LEVELS[level],
            'name': DIAGNOSTIC_NAME,
            'message': message,
            'hardware_id': 'hev_ems',
            'values': [{'key': str(k), 'value': _text(v)} for k, v in values.items()],
        }],
    }


def diagnostic_values(msg: Any) -> dict[str, str]:
    """Key/values of the supervisor's status in a DiagnosticArray (plain or decoded object)."""
    for status in _get(msg, 'status'):
        if _get(status, 'name') == DIAGNOSTIC_NAME:
            return {_get(kv, 'key'): _get(kv, 'value') for kv in _get(status, 'values')}
    return {}


def _get(obj: Any, name: str) -> Any:
    return obj[name] if isinstance(obj, dict) else getattr(obj, name)


def field(msg: Any, name: str) -> Any:
    """A field of a plain or decoded message."""
    return _get(msg, name)


def _text(value: Any) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return str(value)
