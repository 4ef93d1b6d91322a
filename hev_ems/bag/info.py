"""A summary of a bag, as data and as a table like ``ros2 bag info`` prints."""

from __future__ import annotations

import datetime
from pathlib import Path
from typing import Any

from hev_ems.bag.reader import BagReader

_NS_PER_S = 1_000_000_000
_LABEL_WIDTH = 19


def bag_info(path: str | Path) -> dict[str, Any]:
    """Validate a bag and describe it in plain, JSON-serialisable data.

    Args:
        path: The ``.mcap`` file.

    Returns:
        A dict with path, size_bytes, library, ros_distro, compression, chunk_count,
        message_count, start_time_ns, end_time_ns, duration_s [s], topics (name ->
        {type, message_count}, in channel order) and metadata (name -> {key: value}).

    Raises:
        BagError: If the file is not a valid, closed rosbag2 MCAP bag.
    """
    reader = BagReader(path)
    rosbag2 = reader.rosbag2_metadata()
    return {
        'path': str(reader.path),
        'size_bytes': reader.size_bytes,
        'library': reader.library,
        'ros_distro': str(rosbag2.get('ros_distro', '')),
        'compression': reader.compression,
        'chunk_count': reader.chunk_count,
        'message_count': reader.message_count,
        'start_time_ns': reader.start_time_ns,
        'end_time_ns': reader.end_time_ns,
        'duration_s': (reader.end_time_ns - reader.start_time_ns) / _NS_PER_S,
        'topics': {
            name: {'type': topic.type_name, 'message_count': topic.message_count}
            for name, topic in reader.topics().items()
        },
        'metadata': reader.metadata(),
    }


def format_info(info: dict[str, Any]) -> str:
    """Format bag_info's result as an aligned text table.

    Args:
        info: The dict bag_info returns.

    Returns:
        Lines 'Label: value'; topics one per line; a multi-line metadata value is shown by its
        line count.
    """
    rows: list[tuple[str, str]] = [
        ('Files', Path(info['path']).name),
        ('Bag size', file_size(info['size_bytes'])),
        ('Storage id', 'mcap'),
        ('ROS Distro', info['ros_distro'] or 'unknown'),
        ('Writer', info['library']),
        ('Compression', f"{info['compression'] or 'none'} ({info['chunk_count']} chunks)"),
        ('Duration', f"{info['duration_s']:.9f}s"),
        ('Start', _time(info['start_time_ns'])),
        ('End', _time(info['end_time_ns'])),
        ('Messages', str(info['message_count'])),
    ]
    topics = info['topics']
    name_width = max((len(name) for name in topics), default=0)
    type_width = max((len(topic['type']) for topic in topics.values()), default=0)
    for index, (name, topic) in enumerate(topics.items()):
        rows.append(('Topic information' if index == 0 else '',
                     f"Topic: {name:<{name_width}} | Type: {topic['type']:<{type_width}} | "
                     f"Count: {topic['message_count']} | Serialization Format: cdr"))
    if not topics:
        rows.append(('Topic information', 'none'))
    first = True
    for record, data in info['metadata'].items():
        for key, value in data.items():
            lines = value.splitlines()
            shown = value if len(lines) <= 1 else f'<{len(lines)} lines>'
            rows.append(('Metadata' if first else '', f'{record}.{key}: {shown}'))
            first = False
    return '\n'.join(f'{label + ":" if label else "":<{_LABEL_WIDTH}}{value}'.rstrip()
                     for label, value in rows)


def file_size(size_bytes: int) -> str:
    """A file size as `bag info` and `record` print it (1024-based: 186.0 KiB)."""
    if size_bytes < 1024:
        return f'{size_bytes} B'
    value = size_bytes / 1024
    for unit in ('KiB', 'MiB'):
        if value < 1024:
            return f'{value:.1f} {unit}'
        value /= 1024
    return f'{value:.1f} GiB'


def _time(time_ns: int) -> str:
    """Format a log time as UTC date and seconds, as ros2 bag info does (but in UTC)."""
    seconds, nanoseconds = divmod(time_ns, _NS_PER_S)
    stamp = datetime.datetime.fromtimestamp(seconds, tz=datetime.timezone.utc)
    return f'{stamp:%b %d %Y %H:%M:%S}.{nanoseconds:09d} ({seconds}.{nanoseconds:09d})'
