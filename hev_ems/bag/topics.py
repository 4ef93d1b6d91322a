"""Topics hev_ems records, their message types, and the QoS profiles rosbag2 stores for them.

Every topic's channel carries ``offered_qos_profiles``, the YAML rosbag2 Jazzy writes (metadata
version 9: policy names as strings, durations as ``sec``/``nsec``; ``qos.cpp`` of
rosbag2_storage), so ``ros2 bag play`` offers the same QoS the recording saw. The choices:

- Data topics (``horizon/*``, ``battery_state``, ``engine_on``, ``motor_power``,
  ``plan/battery_energy``): reliable, keep_last, depth 10, volatile. That is rclpy's
  ``QoSProfile(depth=10)``, what ``create_publisher(type, topic, 10)`` gives, and lets a late
  subscriber miss nothing while it is connected.
- ``/clock``: best_effort, keep_last, depth 1, volatile. That is ``rclcpp::ClockQoS`` (the sensor
  data profile with depth 1), which ``ros2 bag play --clock`` itself publishes with, and it
  matches rclpy's time source, which subscribes with ``QoSProfile(depth=1,
  reliability=BEST_EFFORT)`` (``rclpy/time_source.py``); only the newest time matters.
- ``/diagnostics``: reliable, keep_last, depth 10, volatile, like the data topics: aggregators
  subscribe reliably, and a reliable offer serves both reliable and best-effort subscribers.

The supervisor node's QoS parameters default to these profiles (``input_reliability`` /
``input_depth``, ``output_reliability`` / ``output_depth``: reliable, 10; see
``config/supervisor.yaml``), and ``test/ros/test_lifecycle.py`` checks that they stay equal.

Deadline, lifespan and liveliness lease duration are infinite (sec 9223372036, nsec 854775807,
``RMW_DURATION_INFINITE``) and liveliness is automatic: the values a Jazzy recorder reads back
from the middleware for a publisher that leaves these policies at their defaults.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import yaml

from hev_ems import messages
from hev_ems.bag.errors import BagError
from hev_ems.messages import bag_topic

#: Topic -> message type of everything hev_ems records, by the absolute names a recorder sees
#: (the nodes' relative names resolved in the root namespace).
TOPIC_TYPES: Mapping[str, str] = {
    bag_topic(name): type_name for name, type_name in messages.TOPIC_TYPES.items()
}

#: RMW_DURATION_INFINITE as nanoseconds: {sec: 9223372036, nsec: 854775807}.
DURATION_INFINITE_NS = 9_223_372_036_854_775_807
_NS_PER_S = 1_000_000_000

_HISTORY = ('keep_last', 'keep_all', 'system_default')
_RELIABILITY = ('reliable', 'best_effort', 'system_default')
_DURABILITY = ('volatile', 'transient_local', 'system_default')
_LIVELINESS = ('automatic', 'manual_by_topic', 'system_default')


@dataclasses.dataclass(frozen=True, kw_only=True, slots=True)
class QosProfile:
    """One offered QoS profile, in the terms rosbag2 serialises.

    Attributes:
        history: 'keep_last', 'keep_all' or 'system_default'.
        depth: Queue depth [messages] (kept for keep_last).
        reliability: 'reliable', 'best_effort' or 'system_default'.
        durability: 'volatile', 'transient_local' or 'system_default'.
        deadline_ns: Deadline [ns].
        lifespan_ns: Lifespan [ns].
        liveliness: 'automatic', 'manual_by_topic' or 'system_default'.
        liveliness_lease_duration_ns: Liveliness lease duration [ns].
        avoid_ros_namespace_conventions: As in rmw_qos_profile_t.
    """

    history: str = 'keep_last'
    depth: int = 10
    reliability: str = 'reliable'
    durability: str = 'volatile'
    deadline_ns: int = DURATION_INFINITE_NS
    lifespan_ns: int = DURATION_INFINITE_NS
    liveliness: str = 'automatic'
    liveliness_lease_duration_ns: int = DURATION_INFINITE_NS
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self) -> None:
        for name, allowed in (('history', _HISTORY), ('reliability', _RELIABILITY),
                              ('durability', _DURABILITY), ('liveliness', _LIVELINESS)):
            value = getattr(self, name)
            if value not in allowed:
                msg = f'QosProfile.{name} = {value!r}; allowed: {", ".join(allowed)}'
                raise BagError(msg)
        if isinstance(self.depth, bool) or not isinstance(self.depth, int) or self.depth < 0:
            msg = f'QosProfile.depth = {self.depth!r}; must be an integer >= 0'
            raise BagError(msg)
        for name in ('deadline_ns', 'lifespan_ns', 'liveliness_lease_duration_ns'):
            value = getattr(self, name)
            if (isinstance(value, bool) or not isinstance(value, int)
                    or not 0 <= value <= DURATION_INFINITE_NS):
                msg = f'QosProfile.{name} = {value!r}; must be an integer in [0, 2**63 - 1]'
                raise BagError(msg)

    def to_yaml_dict(self) -> dict[str, Any]:
        """Return the profile as the mapping rosbag2's ``convert<Rosbag2QoS>::encode`` writes."""
        return {
            'history': self.history,
            'depth': self.depth,
            'reliability': self.reliability,
            'durability': self.durability,
            'deadline': _duration(self.deadline_ns),
            'lifespan': _duration(self.lifespan_ns),
            'liveliness': self.liveliness,
            'liveliness_lease_duration': _duration(self.liveliness_lease_duration_ns),
            'avoid_ros_namespace_conventions': self.avoid_ros_namespace_conventions,
        }


#: The profile of the data topics and /diagnostics (rclpy's QoSProfile(depth=10)).
RELIABLE_QOS = QosProfile()
#: The /clock profile (rclcpp::ClockQoS).
CLOCK_QOS = QosProfile(depth=1, reliability='best_effort')

#: Topic -> offered QoS; a topic not listed offers RELIABLE_QOS.
TOPIC_QOS: Mapping[str, QosProfile] = {'/clock': CLOCK_QOS}


def qos_for(topic: str) -> QosProfile:
    """Return the QoS profile hev_ems offers on a topic.

    Args:
        topic: Topic name.

    Returns:
        The entry of TOPIC_QOS, or RELIABLE_QOS.
    """
    return TOPIC_QOS.get(topic, RELIABLE_QOS)


def _duration(value_ns: int) -> dict[str, int]:
    return {'sec': value_ns // _NS_PER_S, 'nsec': value_ns % _NS_PER_S}


def qos_yaml(profiles: Sequence[QosProfile]) -> str:
    """Return the ``offered_qos_profiles`` channel metadata string rosbag2 Jazzy writes.

    Args:
        profiles: Offered profiles, one per publisher (hev_ems has one).

    Returns:
        A YAML block sequence of mappings, without a final newline (as yaml-cpp dumps it).
    """
    if not profiles:
        return ''
    return dump_yaml([profile.to_yaml_dict() for profile in profiles])


class _YamlCppStyleDumper(yaml.SafeDumper):
    """A PyYAML dumper whose output reads like yaml-cpp's: indented block sequences, ``~``."""

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> None:
        """Indent sequences inside mappings, as yaml-cpp does."""
        super().increase_indent(flow, False)


def _represent_none(dumper: yaml.SafeDumper, _: None) -> yaml.ScalarNode:
    return dumper.represent_scalar('tag:yaml.org,2002:null', '~')


def _represent_str(dumper: yaml.SafeDumper, value: str) -> yaml.ScalarNode:
    if not value:
        return dumper.represent_scalar('tag:yaml.org,2002:str', '', style='"')
    return dumper.represent_str(value)


_YamlCppStyleDumper.add_representer(type(None), _represent_none)
_YamlCppStyleDumper.add_representer(str, _represent_str)


def dump_yaml(data: object) -> str:
    """Dump plain data as block YAML in yaml-cpp's layout, keys in insertion order.

    Args:
        data: Nested dicts, lists, strings, integers, booleans and None.

    Returns:
        The YAML text without a final newline.
    """
    text = yaml.dump(data, Dumper=_YamlCppStyleDumper, default_flow_style=False,
                     sort_keys=False, allow_unicode=True, width=2**31 - 1)
    return text.rstrip('\n')
