"""Generic conversion between rclpy message objects and the plain data of :mod:`hev_ems.messages`.

Plain data is nested dicts and lists with the message's field names; ``byte`` fields are ints.
"""

from __future__ import annotations

import array
import importlib
from typing import Any

import numpy as np

_CLASSES: dict[str, type] = {}


def message_class(type_name: str) -> type:
    """The rclpy class of 'pkg/msg/Type' (or 'pkg/Type')."""
    if type_name not in _CLASSES:
        parts = type_name.split('/')
        pkg, name = parts[0], parts[-1]
        _CLASSES[type_name] = getattr(importlib.import_module(f'{pkg}.msg'), name)
    return _CLASSES[type_name]


def to_plain(msg: Any) -> Any:
    """An rclpy message (or value) as plain data."""
    if hasattr(msg, 'get_fields_and_field_types'):
        return {name: to_plain(getattr(msg, name)) for name in msg.get_fields_and_field_types()}
    if isinstance(msg, (list, tuple)):
        return [to_plain(v) for v in msg]
    if isinstance(msg, (array.array, np.ndarray)):
        return [v.item() if isinstance(v, np.generic) else v for v in list(msg)]
    if isinstance(msg, bytes):
        return msg[0] if len(msg) == 1 else list(msg)
    if isinstance(msg, np.generic):
        return msg.item()
    return msg


def to_ros(data: dict[str, Any], type_name: str) -> Any:
    """Plain data as an rclpy message of ``type_name`` ('pkg/msg/Type')."""
    return _fill(message_class(type_name)(), data)


def _fill(msg: Any, data: dict[str, Any]) -> Any:
    types = msg.get_fields_and_field_types()
    for name, value in data.items():
        kind = types[name]
        if '/' in kind and not kind.startswith('sequence<'):
            setattr(msg, name, _fill(getattr(msg, name), value))
        elif kind.startswith('sequence<') and '/' in kind:
            inner = kind[len('sequence<'):].rstrip('>').split(',')[0]
            pkg, typ = inner.split('/')
            cls = message_class(f'{pkg}/msg/{typ}')
            setattr(msg, name, [_fill(cls(), item) for item in value])
        elif kind in ('byte', 'octet'):
            setattr(msg, name, bytes([int(value)]))
        else:
            setattr(msg, name, value)
    return msg
