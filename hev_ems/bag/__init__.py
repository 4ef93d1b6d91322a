"""MCAP bags: recording, reading, replay (the only home of mcap).

Bags are single ``.mcap`` files in rosbag2 Jazzy's layout, so ``ros2 bag info`` and
``ros2 bag play`` take them as they are. Messages go in and come out as plain data: a mapping
of field names in, an object with one attribute per field out; no DDS is involved.

Public API:

- ``BagWriter(path, *, metadata=None, chunk_size_bytes=...)``: ``add_topic(topic, type_name,
  *, qos=None)``, ``write(topic, log_time_ns, message, publish_time_ns=None)``,
  ``add_metadata(name, data)``, ``close()``; a context manager.
- ``BagReader(path)``: ``messages(topics=None)``, ``topics()``, ``metadata()``,
  ``rosbag2_metadata()``; ``read_bag(path, topics=None)`` iterates (topic, log_time_ns,
  message) in log-time order.
- ``bag_info(path) -> dict`` and ``format_info(info) -> str``.
- ``TOPIC_TYPES`` (topic -> 'pkg/msg/Type'), ``QosProfile``; ``BagError`` for every failure.
"""

from hev_ems.bag.errors import BagError
from hev_ems.bag.info import bag_info, format_info
from hev_ems.bag.reader import BagMessage, BagReader, TopicInfo, read_bag
from hev_ems.bag.topics import TOPIC_TYPES, QosProfile
from hev_ems.bag.writer import BagWriter

__all__ = [
    'TOPIC_TYPES',
    'BagError',
    'BagMessage',
    'BagReader',
    'BagWriter',
    'QosProfile',
    'TopicInfo',
    'bag_info',
    'format_info',
    'read_bag',
]
