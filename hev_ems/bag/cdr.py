"""CDR encoding of plain-data messages and decoding of recorded ones, without DDS.

Encoding goes through mcap_ros2's pure-Python CDR writer, driven by the full message definition;
it writes little-endian CDR with the 4-byte encapsulation header and zero-filled alignment
padding, which is what DDS (Fast DDS) puts on the wire, except that rclpy's
``serialize_message`` leaves padding bytes uninitialised. Zero padding makes a re-recording
byte-identical.

Messages are plain data: a mapping from field name to value, nested mappings for message
fields, sequences (lists, tuples, numpy arrays) for array fields. A missing field takes its
default (zero, empty, False), as a ROS message constructor does. An unknown field, a value of
the wrong kind (a float for an integer field, a string for a number) or an integer out of its
type's range raises BagError naming the field, because mcap_ros2 would silently drop, truncate
or coerce it.
"""

from __future__ import annotations

import functools
import math
import numbers
import struct
from collections.abc import Callable, Mapping
from typing import Any

from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic
from mcap_ros2._vendor.rosidl_adapter.parser import MessageSpecification, parse_message_string

from hev_ems.bag import msgdefs
from hev_ems.bag.errors import BagError

Encoder = Callable[[Mapping[str, Any]], bytes]
Decoder = Callable[[bytes], Any]

_INT_RANGES: dict[str, tuple[int, int]] = {
    'byte': (0, 2**8 - 1), 'char': (-(2**7), 2**7 - 1),
    'int8': (-(2**7), 2**7 - 1), 'uint8': (0, 2**8 - 1),
    'int16': (-(2**15), 2**15 - 1), 'uint16': (0, 2**16 - 1),
    'int32': (-(2**31), 2**31 - 1), 'uint32': (0, 2**32 - 1),
    'int64': (-(2**63), 2**63 - 1), 'uint64': (0, 2**64 - 1),
}
_FLOAT32_MAX = 3.4028234663852886e38


@functools.cache
def _spec(short: str) -> MessageSpecification:
    package, name = short.split('/')
    return parse_message_string(package, name, msgdefs.msg_text(short))


@functools.cache
def encoder(type_name: str) -> Encoder:
    """Return a function that encodes a plain-data message of one type to CDR bytes.

    Args:
        type_name: 'pkg/msg/Type', one of msgdefs.TYPE_NAMES.

    Returns:
        A function of the message mapping; it raises BagError for a malformed message.

    Raises:
        BagError: If the type is unknown.
    """
    raw = serialize_dynamic(type_name, msgdefs.full_definition(type_name))[type_name]
    spec = _spec(msgdefs.short_name(type_name))

    def encode(message: Mapping[str, Any]) -> bytes:
        plain = _normalise(spec, message, type_name)
        try:
            return raw(plain)
        except (ValueError, TypeError, OverflowError, struct.error) as err:
            msg = f'cannot encode {type_name}: {err}'
            raise BagError(msg) from err

    return encode


def decoder(schema_name: str, schema_text: str) -> Decoder:
    """Return a function that decodes CDR bytes of a recorded schema into attribute objects.

    Args:
        schema_name: The schema's type name, 'pkg/msg/Type'.
        schema_text: The schema's full ``ros2msg`` definition, as stored in the bag.

    Returns:
        A function of the CDR bytes returning an object with one attribute per field (nested
        messages are objects, arrays are lists or bytes).

    Raises:
        BagError: If the definition cannot be parsed.
    """
    try:
        decoders = generate_dynamic(schema_name, schema_text)
        return decoders[schema_name]
    except (ValueError, KeyError, IndexError, TypeError) as err:
        msg = f'schema {schema_name!r} cannot be parsed: {err}'
        raise BagError(msg) from err


def _normalise(spec: MessageSpecification, value: object, where: str) -> dict[str, Any]:
    """Check a message mapping against its spec and return plain lists, ints, floats."""
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        msg = f'{where} must be a mapping of field names, got {type(value).__name__}'
        raise BagError(msg)
    names = [field.name for field in spec.fields]
    unknown = sorted(str(key) for key in value if key not in names)
    if unknown:
        msg = (f'{where} has no field {unknown[0]!r}; fields of {spec.base_type}: '
               f'{", ".join(names)}')
        raise BagError(msg)
    out: dict[str, Any] = {}
    for field in spec.fields:
        if field.name not in value:
            continue
        item = value[field.name]
        path = f'{where}.{field.name}'
        ftype = field.type
        if ftype.is_array:
            items = _as_list(item, path, ftype)
            if ftype.is_primitive_type():
                out[field.name] = [_primitive(ftype.type, x, f'{path}[{i}]')
                                   for i, x in enumerate(items)]
            else:
                nested = _spec(f'{ftype.pkg_name}/{ftype.type}')
                out[field.name] = [_normalise(nested, x, f'{path}[{i}]')
                                   for i, x in enumerate(items)]
        elif ftype.is_primitive_type():
            out[field.name] = _primitive(ftype.type, item, path)
        else:
            out[field.name] = _normalise(_spec(f'{ftype.pkg_name}/{ftype.type}'), item, path)
    return out


def _as_list(value: object, where: str, ftype: Any) -> list[Any]:
    if hasattr(value, 'tolist'):  # numpy arrays
        value = value.tolist()
    if isinstance(value, (bytes, bytearray)):
        value = list(value)
    if not isinstance(value, (list, tuple)):
        msg = f'{where} must be a sequence for type {ftype}, got {type(value).__name__}'
        raise BagError(msg)
    size = ftype.array_size
    if size is not None and (len(value) > size if ftype.is_upper_bound else len(value) != size):
        msg = f'{where} has {len(value)} elements; type {ftype} allows {size}'
        raise BagError(msg)
    return list(value)


def _primitive(type_name: str, value: object, where: str) -> object:
    if type_name == 'string':
        if not isinstance(value, str):
            msg = f'{where} = {value!r} must be a str'
            raise BagError(msg)
        return value
    if type_name == 'bool':
        if isinstance(value, bool) or type(value).__name__ == 'bool_':  # numpy.bool_
            return bool(value)
        msg = f'{where} = {value!r} must be a bool'
        raise BagError(msg)
    if type_name in _INT_RANGES:
        low, high = _INT_RANGES[type_name]
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            msg = f'{where} = {value!r} must be an integer for type {type_name}'
            raise BagError(msg)
        if not low <= int(value) <= high:
            msg = f'{where} = {value} is out of range [{low}, {high}] of type {type_name}'
            raise BagError(msg)
        return int(value)
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        msg = f'{where} = {value!r} must be a number for type {type_name}'
        raise BagError(msg)
    number = float(value)
    if type_name == 'float32' and math.isfinite(number) and abs(number) > _FLOAT32_MAX:
        msg = f'{where} = {value} is out of the range of type float32'
        raise BagError(msg)
    return number
