"""Read and validate a rosbag2 MCAP file: topics, metadata, and decoded messages in time order.

The reader checks what makes a file a closed rosbag2 bag before it hands anything out: the MCAP
magic at both ends, the ``ros2`` profile, a footer, the summary CRC, CDR channels with
``ros2msg`` schemas; while iterating, every chunk's CRC. Whatever is wrong surfaces as one
:class:`~hev_ems.bag.errors.BagError` whose one-line message names the file and the problem;
errors of the MCAP, zstd or CDR layers never escape raw. Messages are decoded with mcap_ros2's
pure-Python CDR reader from the definitions stored in the bag, so no ROS install or DDS is
needed. The whole file is read into memory: hev_ems bags are a few megabytes.
"""

from __future__ import annotations

import dataclasses
import io
import struct
import zlib
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, NamedTuple

import yaml
import zstandard
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Footer, Header, Message, Schema, Statistics
from mcap.stream_reader import StreamReader
from mcap.summary import Summary

from hev_ems.bag import cdr
from hev_ems.bag.errors import BagError

_MAGIC = b'\x89MCAP0\r\n'
_FOOTER_RECORD_BYTES = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, offset_start, crc
_ROSBAG2_METADATA = 'rosbag2'
# What a damaged file makes the MCAP, zstd and CDR layers raise (CRC errors are ValueErrors).
_DAMAGE = (McapError, struct.error, zstandard.ZstdError, EOFError, ValueError, KeyError,
           IndexError, OverflowError, NotImplementedError, yaml.YAMLError)


class BagMessage(NamedTuple):
    """One recorded message."""

    topic: str
    log_time_ns: int
    message: Any


@dataclasses.dataclass(frozen=True, kw_only=True, slots=True)
class TopicInfo:
    """What the bag holds for one topic.

    Attributes:
        name: Topic name.
        type_name: Message type, 'pkg/msg/Type'.
        message_count: Messages recorded.
        offered_qos_profiles: The channel's QoS YAML ('' if absent).
        type_hash: The channel's RIHS01 type hash ('' if absent).
    """

    name: str
    type_name: str
    message_count: int
    offered_qos_profiles: str
    type_hash: str


class BagReader:
    """A validated rosbag2 MCAP file, read into memory."""

    def __init__(self, path: str | Path) -> None:
        """Read the file and validate its structure and summary.

        Args:
            path: The ``.mcap`` file.

        Raises:
            BagError: If the file cannot be read, is not MCAP, is not a ros2 bag, is truncated
                or not closed, or is damaged.
        """
        self._path = Path(path)
        try:
            self._data = self._path.read_bytes()
        except OSError as err:
            raise self._error(f'cannot read: {err.strerror or err}') from err
        self._check_frame()
        try:
            self._reader = SeekingReader(io.BytesIO(self._data), validate_crcs=True,
                                         record_size_limit=len(self._data))
            header = self._reader.get_header()
            summary = self._reader.get_summary()
        except _DAMAGE as err:
            raise self._error(f'damaged file structure ({_describe(err)})') from err
        if not isinstance(header, Header) or header.profile != 'ros2':
            profile = getattr(header, 'profile', None)
            raise self._error(f"MCAP profile is {profile!r}, expected 'ros2' (not a ROS 2 bag)")
        if summary is None:
            raise self._error('truncated or not closed: the file has no summary section')
        self._header = header
        self._summary: Summary = summary
        self._check_channels()
        self._statistics = self._scan(summary.statistics)
        self._decoders: dict[int, cdr.Decoder] = {}

    @property
    def path(self) -> Path:
        """The bag file."""
        return self._path

    @property
    def library(self) -> str:
        """The MCAP header's library string (the writer)."""
        return self._header.library

    @property
    def size_bytes(self) -> int:
        """File size [bytes]."""
        return len(self._data)

    @property
    def message_count(self) -> int:
        """Messages in the bag."""
        return self._statistics.message_count

    @property
    def start_time_ns(self) -> int:
        """Earliest log time [ns] (0 for an empty bag)."""
        return self._statistics.message_start_time

    @property
    def end_time_ns(self) -> int:
        """Latest log time [ns] (0 for an empty bag)."""
        return self._statistics.message_end_time

    @property
    def compression(self) -> str:
        """Chunk compression ('zstd', 'lz4', '' for none), several joined by ','."""
        found = sorted({index.compression for index in self._summary.chunk_indexes})
        return ','.join(found)

    @property
    def chunk_count(self) -> int:
        """Chunks in the bag."""
        return len(self._summary.chunk_indexes)

    def topics(self) -> dict[str, TopicInfo]:
        """Return the topics in channel order, with types and message counts."""
        counts = self._statistics.channel_message_counts
        out: dict[str, TopicInfo] = {}
        for channel in self._summary.channels.values():
            out[channel.topic] = TopicInfo(
                name=channel.topic,
                type_name=self._summary.schemas[channel.schema_id].name,
                message_count=counts.get(channel.id, 0),
                offered_qos_profiles=channel.metadata.get('offered_qos_profiles', ''),
                type_hash=channel.metadata.get('topic_type_hash', ''))
        return out

    def metadata(self) -> dict[str, dict[str, str]]:
        """Return the Metadata records other than rosbag2's, name -> {key: value}."""
        return {name: data for name, data in self._metadata_records().items()
                if name != _ROSBAG2_METADATA}

    def rosbag2_metadata(self) -> dict[str, Any]:
        """Return the parsed ``serialized_metadata`` of the rosbag2 record ({} if absent).

        Raises:
            BagError: If the record holds no valid YAML mapping.
        """
        text = self._metadata_records().get(_ROSBAG2_METADATA, {}).get('serialized_metadata')
        if text is None:
            return {}
        try:
            parsed = yaml.safe_load(text)
        except yaml.YAMLError as err:
            problem = f'rosbag2 serialized_metadata is not YAML ({_describe(err)})'
            raise self._error(problem) from err
        if not isinstance(parsed, dict):
            raise self._error('rosbag2 serialized_metadata is not a YAML mapping')
        return parsed

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Yield (topic, log_time_ns, decoded message) in log-time order.

        Args:
            topics: Only these topics; default all.

        Yields:
            BagMessage tuples; messages have one attribute per field.

        Raises:
            BagError: If a chunk is damaged or a message does not decode.
        """
        wanted = None if topics is None else list(topics)
        try:
            for schema, channel, record in self._reader.iter_messages(topics=wanted,
                                                                       log_time_order=True):
                yield BagMessage(channel.topic, record.log_time,
                                 self._decode(schema, channel, record))
        except BagError:
            raise
        except _DAMAGE as err:
            raise self._error(f'damaged data ({_describe(err)})') from err

    def _decode(self, schema: Schema | None, channel: Channel, record: Message) -> Any:
        decode = self._decoders.get(channel.id)
        if decode is None:
            if schema is None:
                raise self._error(f'channel {channel.topic!r} has no schema')
            try:
                decode = cdr.decoder(schema.name, schema.data.decode())
            except (BagError, UnicodeDecodeError) as err:
                raise self._error(f'topic {channel.topic!r}: {err}') from err
            self._decoders[channel.id] = decode
        try:
            return decode(record.data)
        except _DAMAGE as err:
            raise self._error(f'message on {channel.topic!r} at log time {record.log_time} ns '
                              f'does not decode ({_describe(err)})') from err

    def _metadata_records(self) -> dict[str, dict[str, str]]:
        try:
            return {record.name: dict(record.metadata)
                    for record in self._reader.iter_metadata()}
        except _DAMAGE as err:
            raise self._error(f'damaged metadata record ({_describe(err)})') from err

    def _check_frame(self) -> None:
        """Check the magic at both ends and the footer's summary CRC."""
        data = self._data
        if not data.startswith(_MAGIC):
            what = 'empty file' if not data else 'no MCAP magic at the start'
            raise self._error(f'not an MCAP file ({what})')
        if len(data) < 2 * len(_MAGIC) + _FOOTER_RECORD_BYTES or not data.endswith(_MAGIC):
            raise self._error('truncated or not closed: no MCAP footer and magic at the end')
        footer_start = len(data) - len(_MAGIC) - _FOOTER_RECORD_BYTES
        try:
            footer = next(StreamReader(io.BytesIO(data[footer_start:]), skip_magic=True).records)
        except (*_DAMAGE, StopIteration) as err:
            raise self._error(f'damaged footer ({_describe(err)})') from err
        if not isinstance(footer, Footer):
            raise self._error('truncated or not closed: no MCAP footer before the end magic')
        if footer.summary_start > footer_start:
            raise self._error(f'damaged footer (summary start {footer.summary_start} is past '
                              f'the footer at {footer_start})')
        if footer.summary_crc and footer.summary_start:
            crc = zlib.crc32(data[footer.summary_start:footer_start + _FOOTER_RECORD_BYTES - 4])
            if crc != footer.summary_crc:
                raise self._error('damaged summary section (summary CRC mismatch)')

    def _check_channels(self) -> None:
        for channel in self._summary.channels.values():
            schema = self._summary.schemas.get(channel.schema_id)
            if channel.message_encoding != 'cdr':
                raise self._error(f'topic {channel.topic!r} has message encoding '
                                  f"{channel.message_encoding!r}, expected 'cdr'")
            if schema is None or schema.encoding != 'ros2msg':
                encoding = None if schema is None else schema.encoding
                raise self._error(f'topic {channel.topic!r} has schema encoding {encoding!r}, '
                                  "expected 'ros2msg'")

    def _scan(self, stored: Statistics | None) -> Statistics:
        """Read every record once (validating chunk CRCs) and check the stored statistics."""
        counts: dict[int, int] = {}
        times: list[int] = []
        try:
            for record in StreamReader(io.BytesIO(self._data), validate_crcs=True,
                                       record_size_limit=len(self._data)).records:
                if isinstance(record, Message):
                    counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
                    times.append(record.log_time)
        except _DAMAGE as err:
            raise self._error(f'damaged data ({_describe(err)})') from err
        unknown = sorted(set(counts) - set(self._summary.channels))
        if unknown:
            raise self._error(f'messages on channel id {unknown[0]}, which has no channel record')
        found = Statistics(
            message_count=len(times), schema_count=len(self._summary.schemas),
            channel_count=len(self._summary.channels), attachment_count=0, metadata_count=0,
            chunk_count=len(self._summary.chunk_indexes),
            message_start_time=min(times, default=0), message_end_time=max(times, default=0),
            channel_message_counts=counts)
        if stored is None:
            return found
        stored_counts = {key: value for key, value in stored.channel_message_counts.items()
                         if value}
        if (stored.message_count, stored_counts) != (found.message_count, counts):
            raise self._error(f'damaged summary: statistics count {stored.message_count} '
                              f'messages, the data section holds {found.message_count}')
        if found.message_count and (stored.message_start_time, stored.message_end_time) != (
                found.message_start_time, found.message_end_time):
            raise self._error('damaged summary: statistics log-time range differs from the data')
        return stored

    def _error(self, problem: str) -> BagError:
        return BagError(f'bag {str(self._path)!r}: {problem}')


def read_bag(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """Validate a bag and return its messages in log-time order.

    Args:
        path: The ``.mcap`` file.
        topics: Only these topics; default all.

    Returns:
        An iterator of (topic, log_time_ns, message); the file is validated before it returns.

    Raises:
        BagError: If the file is not a valid, closed rosbag2 MCAP bag.
    """
    return BagReader(path).messages(topics)


def _describe(err: BaseException) -> str:
    """Return a one-line description of a lower-layer error."""
    text = ' '.join(str(err).split())
    return f'{type(err).__name__}: {text}' if text else type(err).__name__
