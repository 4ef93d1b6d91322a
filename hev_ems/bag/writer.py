"""Write one rosbag2-compatible ``.mcap`` file, deterministically.

The file is what rosbag2 Jazzy's MCAP storage plugin writes, so ``ros2 bag info FILE.mcap`` and
``ros2 bag play FILE.mcap`` accept it:

- MCAP profile ``ros2``; schemas named ``pkg/msg/Type``, encoding ``ros2msg``, holding the full
  definition text (msgdefs.full_definition); channels with message encoding ``cdr`` and the
  metadata ``offered_qos_profiles`` (topics.qos_yaml) and ``topic_type_hash`` (RIHS01), as
  ``MCAPStorage::create_topic`` writes them;
- zstd-compressed chunks of a fixed size, message indexes, chunk indexes, statistics, repeated
  schemas and channels, metadata indexes and summary offsets, with chunk and summary CRCs;
- a Metadata record ``rosbag2`` whose key ``serialized_metadata`` holds the bag information YAML
  (metadata version 9), as ``MCAPStorage::update_metadata`` writes it on close.

Nothing in the file depends on the wall clock or on hash order: times come from the messages'
log times, schemas and channels appear in registration order, and records in write order. Two
runs writing the same messages to files of the same name produce identical bytes.
"""

from __future__ import annotations

import types
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from mcap import __version__ as mcap_version
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter

from hev_ems import __version__ as hev_ems_version
from hev_ems.bag import cdr, msgdefs
from hev_ems.bag.errors import BagError
from hev_ems.bag.topics import TOPIC_TYPES, QosProfile, dump_yaml, qos_for, qos_yaml

#: Uncompressed size [bytes] after which a chunk is closed.
DEFAULT_CHUNK_SIZE_BYTES = 1024 * 1024
#: rosbag2 bag-information format written (Jazzy writes version 9).
ROSBAG2_METADATA_VERSION = 9
#: The MCAP header's library string.
LIBRARY = f'hev_ems/{hev_ems_version} mcap-python/{mcap_version}'
_RESERVED_METADATA = 'rosbag2'
# rosbag2 keeps times as int64 (rcutils_time_point_value_t).
_MAX_TIME_NS = 2**63 - 1


@dataclass(kw_only=True, slots=True)
class _Channel:
    channel_id: int
    type_name: str
    qos: QosProfile
    encode: cdr.Encoder
    message_count: int = 0


class BagWriter:
    """Record plain-data messages into one rosbag2-compatible MCAP file.

    Example::

        with BagWriter('run.mcap', metadata={'hev_ems': {'cycle': 'nedc'}}) as bag:
            bag.write('motor_power', 1_000_000_000, {'data': 12.5e3})

    A topic of TOPIC_TYPES is registered on its first write; any other needs add_topic first.
    """

    def __init__(self, path: str | Path, *,
                 metadata: Mapping[str, Mapping[str, str]] | None = None,
                 chunk_size_bytes: int = DEFAULT_CHUNK_SIZE_BYTES) -> None:
        """Create (truncate) the file and write the MCAP header.

        Args:
            path: Output file; its name must end in '.mcap'.
            metadata: Metadata records to store, name -> {key: value} strings; more may be added
                with add_metadata before close.
            chunk_size_bytes: Uncompressed chunk size [bytes] at which a chunk is closed.

        Raises:
            BagError: If an argument is invalid or the file cannot be created.
        """
        self._path = Path(path)
        self._closed = False
        if self._path.suffix != '.mcap':
            msg = f"path {str(self._path)!r} must end in '.mcap' (ros2 bag reads it by suffix)"
            raise BagError(msg)
        if (isinstance(chunk_size_bytes, bool) or not isinstance(chunk_size_bytes, int)
                or chunk_size_bytes <= 0):
            msg = f'chunk_size_bytes = {chunk_size_bytes!r}; must be a positive integer'
            raise BagError(msg)
        self._metadata: dict[str, dict[str, str]] = {}
        for name, data in (metadata or {}).items():
            self.add_metadata(name, data)
        try:
            self._file: IO[bytes] = self._path.open('wb')
        except OSError as err:
            msg = f'cannot create bag {str(self._path)!r}: {err.strerror or err}'
            raise BagError(msg) from err
        self._mcap = McapWriter(
            self._file, chunk_size=chunk_size_bytes, compression=CompressionType.ZSTD,
            index_types=IndexType.ALL, repeat_channels=True, repeat_schemas=True,
            use_chunking=True, use_statistics=True, use_summary_offsets=True, enable_crcs=True,
            enable_data_crcs=True)
        self._mcap.start(profile='ros2', library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, _Channel] = {}
        self._start_ns: int | None = None
        self._end_ns = 0

    @property
    def path(self) -> Path:
        """The file being written."""
        return self._path

    def add_topic(self, topic: str, type_name: str, *, qos: QosProfile | None = None) -> None:
        """Register a topic (schema and channel) before its first message.

        Args:
            topic: Topic name, e.g. 'motor_power'.
            type_name: Message type, 'pkg/msg/Type', one of msgdefs.TYPE_NAMES.
            qos: Offered QoS to store; default topics.qos_for(topic).

        Raises:
            BagError: If the bag is closed, the type is unknown, or the topic is registered
                with another type or QoS.
        """
        self._check_open()
        if not isinstance(topic, str) or not topic:
            msg = f'topic = {topic!r}; must be a non-empty string'
            raise BagError(msg)
        qos = qos or qos_for(topic)
        known = self._channels.get(topic)
        if known is not None:
            if (known.type_name, known.qos) != (type_name, qos):
                msg = (f'topic {topic!r} is already registered as {known.type_name} with '
                       f'{known.qos}; cannot re-register as {type_name} with {qos}')
                raise BagError(msg)
            return
        encode = cdr.encoder(type_name)
        type_hash = msgdefs.type_hash(type_name)
        schema_id = self._schemas.get(type_name)
        if schema_id is None:
            schema_id = self._mcap.register_schema(
                name=type_name, encoding=SchemaEncoding.ROS2,
                data=msgdefs.full_definition(type_name).encode())
            self._schemas[type_name] = schema_id
        channel_id = self._mcap.register_channel(
            topic=topic, message_encoding=MessageEncoding.CDR, schema_id=schema_id,
            metadata={'offered_qos_profiles': qos_yaml([qos]), 'topic_type_hash': type_hash})
        self._channels[topic] = _Channel(channel_id=channel_id, type_name=type_name, qos=qos,
                                         encode=encode)

    def write(self, topic: str, log_time_ns: int, message: Mapping[str, Any],
              publish_time_ns: int | None = None) -> None:
        """Encode one message and append it to the bag.

        Args:
            topic: Topic name; registered on first use if it is in TOPIC_TYPES.
            log_time_ns: Receive time [ns], the time rosbag2 plays the message at.
            message: Plain data matching the type's fields (see hev_ems.bag.cdr).
            publish_time_ns: Publish time [ns]; default log_time_ns.

        Raises:
            BagError: If the bag is closed, the topic is unknown, a time is invalid or the
                message does not match its type.
        """
        self._check_open()
        channel = self._channels.get(topic)
        if channel is None:
            type_name = TOPIC_TYPES.get(topic)
            if type_name is None:
                msg = (f'topic {topic!r} is not in TOPIC_TYPES; call add_topic(topic, '
                       f'type_name) first (known: {", ".join(TOPIC_TYPES)})')
                raise BagError(msg)
            self.add_topic(topic, type_name)
            channel = self._channels[topic]
        _check_time('log_time_ns', log_time_ns)
        publish_time_ns = log_time_ns if publish_time_ns is None else publish_time_ns
        _check_time('publish_time_ns', publish_time_ns)
        try:
            data = channel.encode(message)
        except BagError as err:
            msg = f'message on topic {topic!r} at log_time_ns {log_time_ns}: {err}'
            raise BagError(msg) from err
        channel.message_count += 1
        self._mcap.add_message(channel_id=channel.channel_id, log_time=log_time_ns, data=data,
                               publish_time=publish_time_ns, sequence=channel.message_count)
        self._start_ns = log_time_ns if self._start_ns is None else min(self._start_ns,
                                                                          log_time_ns)
        self._end_ns = max(self._end_ns, log_time_ns)

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Store a Metadata record (written on close, in the order added).

        Args:
            name: Record name, e.g. 'hev_ems'; 'rosbag2' is reserved.
            data: Key -> value, both strings (serialise YAML/JSON to text first).

        Raises:
            BagError: If the bag is closed, the name is taken or a key or value is not a str.
        """
        self._check_open()
        if not isinstance(name, str) or not name or name == _RESERVED_METADATA:
            msg = f"metadata name = {name!r}; must be a non-empty str other than 'rosbag2'"
            raise BagError(msg)
        if name in self._metadata:
            msg = f'metadata name {name!r} is already stored'
            raise BagError(msg)
        if not isinstance(data, Mapping):
            msg = f'metadata[{name!r}] = {data!r}; must be a mapping of str to str'
            raise BagError(msg)
        for key, value in data.items():
            if not isinstance(key, str) or not isinstance(value, str):
                msg = f'metadata[{name!r}][{key!r}] = {value!r}; keys and values must be str'
                raise BagError(msg)
        self._metadata[name] = dict(data)

    def close(self) -> None:
        """Write the metadata records, the rosbag2 record and the summary; close the file.

        Calling close again does nothing.
        """
        if self._closed:
            return
        self._closed = True
        try:
            self._mcap.flush()  # the last chunk goes before the metadata records
            for name, data in self._metadata.items():
                self._mcap.add_metadata(name, data)
            self._mcap.add_metadata(_RESERVED_METADATA,
                                    {'serialized_metadata': self._rosbag2_yaml()})
            self._mcap.finish()
        finally:
            self._file.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 traceback: types.TracebackType | None) -> None:
        self.close()

    def _check_open(self) -> None:
        if self._closed:
            msg = f'bag {str(self._path)!r} is closed'
            raise BagError(msg)

    def _rosbag2_yaml(self) -> str:
        """Return the bag information YAML of rosbag2_storage's convert<BagMetadata>::encode."""
        start_ns = self._start_ns or 0
        duration_ns = self._end_ns - start_ns if self._start_ns is not None else 0
        count = sum(channel.message_count for channel in self._channels.values())
        name = self._path.name
        return dump_yaml({
            'version': ROSBAG2_METADATA_VERSION,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': duration_ns},
            'starting_time': {'nanoseconds_since_epoch': start_ns},
            'message_count': count,
            'topics_with_message_count': [
                {
                    'topic_metadata': {
                        'name': topic,
                        'type': channel.type_name,
                        'serialization_format': MessageEncoding.CDR,
                        'offered_qos_profiles': [channel.qos.to_yaml_dict()],
                        'type_description_hash': msgdefs.type_hash(channel.type_name),
                    },
                    'message_count': channel.message_count,
                }
                for topic, channel in self._channels.items()
            ],
            # Chunk compression is MCAP's own; rosbag2's file/message compression is unused.
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [name],
            'files': [{
                'path': name,
                'starting_time': {'nanoseconds_since_epoch': start_ns},
                'duration': {'nanoseconds': duration_ns},
                'message_count': count,
            }],
            'custom_data': None,
            'ros_distro': 'jazzy',
        })


def _check_time(name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= _MAX_TIME_NS:
        msg = f'{name} = {value!r}; must be an integer number of nanoseconds in [0, 2**63)'
        raise BagError(msg)
