"""Message definitions of the topics hev_ems records, as rosbag2 stores them.

The ``.msg`` texts below are verbatim copies of the files the ROS 2 Jazzy interface packages
install (``share/<pkg>/msg/<Type>.msg`` of ros-jazzy-common-interfaces 5.3.6 and
builtin_interfaces 2.0.3); the type hashes are the ``RIHS01_...`` strings of the generated type
descriptions next to them (``share/<pkg>/msg/<Type>.json``, key ``type_hashes``). The bag tests
check both against the installed files, so a drift fails a test instead of reaching a bag.

:func:`full_definition` joins a type's text with the texts of its dependencies exactly as
rosbag2 Jazzy does (``LocalMessageDefinitionSource::get_full_text`` in rosbag2_cpp): the root
text, then for each dependency not yet written, depth first and in sorted order, a newline, a
line of 80 ``=``, a line ``MSG: pkg/Type`` and that dependency's text. Embedding the texts keeps
the bag layer independent of a ROS install and the schema bytes independent of the machine.
"""

from __future__ import annotations

import functools
import re

from hev_ems.bag.errors import BagError

# Key 'pkg/Type': the name a .msg file uses for a field of another message type.
_MSG_TEXTS: dict[str, str] = {
    'builtin_interfaces/Time': """\
# This message communicates ROS Time defined here:
# https://design.ros2.org/articles/clock_and_time.html

# The seconds component, valid over all int32 values.
int32 sec

# The nanoseconds component, valid in the range [0, 1e9), to be added to the seconds component. 
# e.g.
# The time -1.7 seconds is represented as {sec: -2, nanosec: 3e8}
# The time 1.7 seconds is represented as {sec: 1, nanosec: 7e8}
uint32 nanosec
""",  # noqa: W291
    'std_msgs/Header': """\
# Standard metadata for higher-level stamped data types.
# This is generally used to communicate timestamped data
# in a particular coordinate frame.

# Two-integer timestamp that is expressed as seconds and nanoseconds.
builtin_interfaces/Time stamp

# Transform frame with which this data is associated.
string frame_id
""",
    'std_msgs/Bool': """\
# This was originally provided as an example message.
# It is deprecated as of Foxy
# It is recommended to create your own semantically meaningful message.
# However if you would like to continue using this please use the equivalent in example_msgs.

bool data
""",
    'std_msgs/Float64': """\
# This was originally provided as an example message.
# It is deprecated as of Foxy
# It is recommended to create your own semantically meaningful message.
# However if you would like to continue using this please use the equivalent in example_msgs.

float64 data
""",
    'std_msgs/MultiArrayDimension': """\
# This was originally provided as an example message.
# It is deprecated as of Foxy
# It is recommended to create your own semantically meaningful message.
# However if you would like to continue using this please use the equivalent in example_msgs.

string label   # label of given dimension
uint32 size    # size of given dimension (in type units)
uint32 stride  # stride of given dimension
""",
    'std_msgs/MultiArrayLayout': """\
# This was originally provided as an example message.
# It is deprecated as of Foxy
# It is recommended to create your own semantically meaningful message.
# However if you would like to continue using this please use the equivalent in example_msgs.

# The multiarray declares a generic multi-dimensional array of a
# particular data type.  Dimensions are ordered from outer most
# to inner most.
#
# Accessors should ALWAYS be written in terms of dimension stride
# and specified outer-most dimension first.
#
# multiarray(i,j,k) = data[data_offset + dim_stride[1]*i + dim_stride[2]*j + k]
#
# A standard, 3-channel 640x480 image with interleaved color channels
# would be specified as:
#
# dim[0].label  = "height"
# dim[0].size   = 480
# dim[0].stride = 3*640*480 = 921600  (note dim[0] stride is just size of image)
# dim[1].label  = "width"
# dim[1].size   = 640
# dim[1].stride = 3*640 = 1920
# dim[2].label  = "channel"
# dim[2].size   = 3
# dim[2].stride = 3
#
# multiarray(i,j,k) refers to the ith row, jth column, and kth channel.

MultiArrayDimension[] dim # Array of dimension properties
uint32 data_offset        # padding bytes at front of data
""",
    'std_msgs/Float64MultiArray': """\
# This was originally provided as an example message.
# It is deprecated as of Foxy
# It is recommended to create your own semantically meaningful message.
# However if you would like to continue using this please use the equivalent in example_msgs.

# Please look at the MultiArrayLayout message definition for
# documentation on all multiarrays.

MultiArrayLayout  layout        # specification of data layout
float64[]         data          # array of data
""",
    'std_msgs/Int32MultiArray': """\
# This was originally provided as an example message.
# It is deprecated as of Foxy
# It is recommended to create your own semantically meaningful message.
# However if you would like to continue using this please use the equivalent in example_msgs.

# Please look at the MultiArrayLayout message definition for
# documentation on all multiarrays.

MultiArrayLayout  layout        # specification of data layout
int32[]           data          # array of data
""",
    'rosgraph_msgs/Clock': """\
# This message communicates the current time.
#
# For more information, see https://design.ros2.org/articles/clock_and_time.html.
builtin_interfaces/Time clock
""",
    'sensor_msgs/BatteryState': """\

# Constants are chosen to match the enums in the linux kernel
# defined in include/linux/power_supply.h as of version 3.7
# The one difference is for style reasons the constants are
# all uppercase not mixed case.

# Power supply status constants
uint8 POWER_SUPPLY_STATUS_UNKNOWN = 0
uint8 POWER_SUPPLY_STATUS_CHARGING = 1
uint8 POWER_SUPPLY_STATUS_DISCHARGING = 2
uint8 POWER_SUPPLY_STATUS_NOT_CHARGING = 3
uint8 POWER_SUPPLY_STATUS_FULL = 4

# Power supply health constants
uint8 POWER_SUPPLY_HEALTH_UNKNOWN = 0
uint8 POWER_SUPPLY_HEALTH_GOOD = 1
uint8 POWER_SUPPLY_HEALTH_OVERHEAT = 2
uint8 POWER_SUPPLY_HEALTH_DEAD = 3
uint8 POWER_SUPPLY_HEALTH_OVERVOLTAGE = 4
uint8 POWER_SUPPLY_HEALTH_UNSPEC_FAILURE = 5
uint8 POWER_SUPPLY_HEALTH_COLD = 6
uint8 POWER_SUPPLY_HEALTH_WATCHDOG_TIMER_EXPIRE = 7
uint8 POWER_SUPPLY_HEALTH_SAFETY_TIMER_EXPIRE = 8

# Power supply technology (chemistry) constants
uint8 POWER_SUPPLY_TECHNOLOGY_UNKNOWN = 0 # Unknown battery technology
uint8 POWER_SUPPLY_TECHNOLOGY_NIMH = 1    # Nickel-Metal Hydride battery
uint8 POWER_SUPPLY_TECHNOLOGY_LION = 2    # Lithium-ion battery
uint8 POWER_SUPPLY_TECHNOLOGY_LIPO = 3    # Lithium Polymer battery
uint8 POWER_SUPPLY_TECHNOLOGY_LIFE = 4    # Lithium Iron Phosphate battery
uint8 POWER_SUPPLY_TECHNOLOGY_NICD = 5    # Nickel-Cadmium battery
uint8 POWER_SUPPLY_TECHNOLOGY_LIMN = 6    # Lithium Manganese Dioxide battery
uint8 POWER_SUPPLY_TECHNOLOGY_TERNARY = 7 # Ternary Lithium battery
uint8 POWER_SUPPLY_TECHNOLOGY_VRLA = 8    # Valve Regulated Lead-Acid battery

std_msgs/Header  header
float32 voltage          # Voltage in Volts (Mandatory)
float32 temperature      # Temperature in Degrees Celsius (If unmeasured NaN)
float32 current          # Negative when discharging (A)  (If unmeasured NaN)
float32 charge           # Current charge in Ah  (If unmeasured NaN)
float32 capacity         # Capacity in Ah (last full capacity)  (If unmeasured NaN)
float32 design_capacity  # Capacity in Ah (design capacity)  (If unmeasured NaN)
float32 percentage       # Charge percentage on 0 to 1 range  (If unmeasured NaN)
uint8   power_supply_status     # The charging status as reported. Values defined above
uint8   power_supply_health     # The battery health metric. Values defined above
uint8   power_supply_technology # The battery chemistry. Values defined above
bool    present          # True if the battery is present

float32[] cell_voltage   # An array of individual cell voltages for each cell in the pack
                         # If individual voltages unknown but number of cells known set each to NaN
float32[] cell_temperature # An array of individual cell temperatures for each cell in the pack
                           # If individual temperatures unknown but number of cells known set each to NaN
string location          # The location into which the battery is inserted. (slot number or plug)
string serial_number     # The best approximation of the battery serial number
""",  # noqa: E501
    'diagnostic_msgs/KeyValue': """\
# What to label this value when viewing.
string key
# A value to track over time.
string value
""",
    'diagnostic_msgs/DiagnosticStatus': """\
# This message holds the status of an individual component of the robot.

# Possible levels of operations.
byte OK=0
byte WARN=1
byte ERROR=2
byte STALE=3

# Level of operation enumerated above.
byte level
# A description of the test/component reporting.
string name
# A description of the status.
string message
# A hardware unique string.
string hardware_id
# An array of values associated with the status.
KeyValue[] values

""",
    'diagnostic_msgs/DiagnosticArray': """\
# This message is used to send diagnostic information about the state of the robot.
std_msgs/Header header # for timestamp
DiagnosticStatus[] status # an array of components being reported on
""",
}

#: RIHS01 type-description hash of each type, key 'pkg/msg/Type'.
TYPE_HASHES: dict[str, str] = {
    'builtin_interfaces/msg/Time':
        'RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197',
    'std_msgs/msg/Header':
        'RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01',
    'std_msgs/msg/Bool':
        'RIHS01_feb91e995ff9ebd09c0cb3d2aed18b11077585839fb5db80193b62d74528f6c9',
    'std_msgs/msg/Float64':
        'RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a',
    'std_msgs/msg/MultiArrayDimension':
        'RIHS01_5e773a60a4c7fc8a54985f307c7837aa2994252a126c301957a24e31282c9cbe',
    'std_msgs/msg/MultiArrayLayout':
        'RIHS01_4c66e6f78e740ac103a94cf63259f968e48c617e7699e829b63c21a5cb50dac6',
    'std_msgs/msg/Float64MultiArray':
        'RIHS01_1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f',
    'std_msgs/msg/Int32MultiArray':
        'RIHS01_84a7346323525d1b4dfca899df3820f245e54009dac5a6b69217d14fdefd1701',
    'rosgraph_msgs/msg/Clock':
        'RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564',
    'sensor_msgs/msg/BatteryState':
        'RIHS01_4bee5dfce981c98faa6828b868307a0a73f992ed0789f374ee96c8f840e69741',
    'diagnostic_msgs/msg/KeyValue':
        'RIHS01_d68081eaa540288c5440753baecef0c4e16e81a5f78ad68902ded5100413bb42',
    'diagnostic_msgs/msg/DiagnosticStatus':
        'RIHS01_b0e3e692ea2d54a8af2f4ef1930e81556a2db55216b771f8a7d2724ed47bf0e4',
    'diagnostic_msgs/msg/DiagnosticArray':
        'RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e',
}

#: The message types the bag layer can write, 'pkg/msg/Type'.
TYPE_NAMES: tuple[str, ...] = tuple(key.replace('/', '/msg/') for key in _MSG_TEXTS)

_SEPARATOR = '=' * 80
# rosbag2's MSG_FIELD_TYPE_REGEX: the first token of a line is a field (or constant) type.
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_PRIMITIVES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string',
})


def short_name(type_name: str) -> str:
    """Return 'pkg/Type' for 'pkg/msg/Type', the form used inside .msg files.

    Args:
        type_name: A message type name, 'pkg/msg/Type' or 'pkg/Type'.

    Returns:
        The name without the 'msg' namespace.

    Raises:
        BagError: If the name has neither form.
    """
    parts = type_name.split('/')
    if len(parts) == 3 and parts[1] == 'msg' and parts[0] and parts[2]:
        return f'{parts[0]}/{parts[2]}'
    if len(parts) == 2 and parts[0] and parts[1]:
        return type_name
    msg = f"type_name {type_name!r} is not of the form 'pkg/msg/Type'"
    raise BagError(msg)


def msg_text(type_name: str) -> str:
    """Return the verbatim .msg text of one type, without its dependencies.

    Args:
        type_name: 'pkg/msg/Type' or 'pkg/Type'.

    Returns:
        The text of the installed .msg file.

    Raises:
        BagError: If the bag layer has no definition of the type.
    """
    try:
        return _MSG_TEXTS[short_name(type_name)]
    except KeyError:
        msg = (f'type_name {type_name!r} has no message definition in hev_ems.bag; '
               f'known: {", ".join(TYPE_NAMES)}')
        raise BagError(msg) from None


def dependencies(type_name: str) -> list[str]:
    """Return the message types the fields of one type use, sorted, as 'pkg/Type'.

    Args:
        type_name: 'pkg/msg/Type' or 'pkg/Type'.

    Returns:
        Sorted unique names; a type of the same package is qualified with the package.
    """
    package = short_name(type_name).split('/')[0]
    found: set[str] = set()
    for match in _FIELD_TYPE.finditer(msg_text(type_name)):
        field_type = match.group(1)
        if field_type not in _PRIMITIVES:
            found.add(field_type if '/' in field_type else f'{package}/{field_type}')
    return sorted(found)


@functools.cache
def full_definition(type_name: str) -> str:
    """Return the full ``ros2msg`` schema text of a type, as rosbag2 Jazzy writes it.

    Args:
        type_name: 'pkg/msg/Type'.

    Returns:
        The type's .msg text followed by the delimited texts of all its dependencies.

    Raises:
        BagError: If the type or one of its dependencies is unknown.
    """
    seen: set[str] = set()

    def append(name: str) -> str:
        text = msg_text(name)
        for dep in dependencies(name):
            if dep not in seen:
                seen.add(dep)
                text += f'\n{_SEPARATOR}\nMSG: {dep}\n' + append(dep)
        return text

    return append(type_name)


def type_hash(type_name: str) -> str:
    """Return the RIHS01 type-description hash of a type.

    Args:
        type_name: 'pkg/msg/Type'.

    Returns:
        The hash string, 'RIHS01_' and 64 hex digits.

    Raises:
        BagError: If the type is unknown.
    """
    try:
        return TYPE_HASHES[type_name]
    except KeyError:
        msg = f"type_name {type_name!r} has no type hash in hev_ems.bag (form 'pkg/msg/Type')"
        raise BagError(msg) from None
