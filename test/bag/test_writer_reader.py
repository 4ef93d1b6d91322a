"""The MCAP bag layer: rosbag2 layout, determinism, validation, and what other readers see."""

from __future__ import annotations

import importlib
import io
import json
import struct
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter

from hev_ems.bag import (
    TOPIC_TYPES,
    BagError,
    BagReader,
    BagWriter,
    QosProfile,
    bag_info,
    format_info,
    msgdefs,
    read_bag,
)
from hev_ems.errors import HevEmsError

SHARE = Path(sys.prefix) / 'share'
NS = 1_000_000_000


def _header(sec: int) -> dict[str, Any]:
    return {'stamp': {'sec': sec, 'nanosec': 250_000_000}, 'frame_id': 'vehicle'}


def _multiarray(label: str, data: list[Any]) -> dict[str, Any]:
    return {'layout': {'dim': [{'label': label, 'size': len(data), 'stride': len(data)}],
                       'data_offset': 0},
            'data': data}


def _battery(k: int) -> dict[str, Any]:
    # float32 fields hold values a float32 represents exactly, so round trips compare equal.
    return {
        'header': _header(k), 'voltage': 355.5 - k, 'temperature': 25.0, 'current': -12.25 * k,
        'charge': 5.5, 'capacity': 6.5, 'design_capacity': 6.5, 'percentage': 0.625,
        'power_supply_status': 2, 'power_supply_health': 1, 'power_supply_technology': 2,
        'present': True, 'cell_voltage': [3.5, 3.75], 'cell_temperature': [],
        'location': 'rear', 'serial_number': 'HEV-0001',
    }


def _diagnostics(k: int) -> dict[str, Any]:
    return {'header': _header(k), 'status': [{
        'level': k % 3, 'name': 'hev_ems: supervisor', 'message': f'step {k}',
        'hardware_id': 'sim',
        'values': [{'key': 'solve_time_s', 'value': f'{0.01 * (k + 1):.2f}'},
                   {'key': 'status', 'value': 'optimal'}],
    }]}


def sample_messages() -> list[tuple[str, int, dict[str, Any]]]:
    """Three messages on every recorded topic, one time step apart."""
    out: list[tuple[str, int, dict[str, Any]]] = []
    for k in range(3):
        t = k * NS
        out += [
            ('/clock', t, {'clock': {'sec': k, 'nanosec': 0}}),
            ('/horizon/velocity', t, _multiarray('step', [10.0 + k, 12.5, 15.25])),
            ('/horizon/gear', t, _multiarray('step', [1, 2, 3 + k])),
            ('/horizon/power_request', t, _multiarray('step', [1.5e4, -2.0e3 * k, 0.0])),
            ('/battery_state', t, _battery(k)),
            ('/engine_on', t, {'data': k % 2 == 0}),
            ('/motor_power', t, {'data': 1234.5 * k - 100.0}),
            ('/plan/battery_energy', t, _multiarray('step', [3.6e6, 3.5e6 - k, 3.4e6])),
            ('/diagnostics', t, _diagnostics(k)),
        ]
    return out


METADATA = {
    'hev_ems': {
        'version': '0.1.0',
        'vehicle_config': 'mass_kg: 1500\nbattery:\n  capacity_kwh: 1.8\n',
        'supervisor_params': json.dumps({'horizon_s': 20, 'time_step_s': 1.0}),
        'cycle': 'nedc',
        'seed': '0',
    },
    'extra': {'note': 'unicode ok: λ, ü'},
}


def write_sample(path: Path, messages: list[tuple[str, int, dict[str, Any]]] | None = None,
                 **kwargs: Any) -> Path:
    with BagWriter(path, metadata=METADATA, **kwargs) as bag:
        for topic, t, message in sample_messages() if messages is None else messages:
            bag.write(topic, t, message)
    return path


@pytest.fixture
def bag_path(tmp_path: Path) -> Path:
    return write_sample(tmp_path / 'sample.mcap')


def plain(value: Any) -> Any:
    """Turn a decoded message (mcap_ros2 object or rclpy message) into dicts and lists."""
    if hasattr(value, 'get_fields_and_field_types'):  # rclpy message
        return {name: plain(getattr(value, name)) for name in value.get_fields_and_field_types()}
    if hasattr(value, '__slots__') and not isinstance(value, (str, bytes)):
        return {name: plain(getattr(value, name)) for name in value.__slots__}
    if isinstance(value, bytes) and len(value) == 1:  # rclpy's 'byte' field
        return value[0]
    if isinstance(value, (list, tuple)) or hasattr(value, 'tolist'):
        items = value.tolist() if hasattr(value, 'tolist') else value
        return [plain(item) for item in items]
    return value


def raw_messages(path: Path) -> list[tuple[str, int, bytes]]:
    with path.open('rb') as stream:
        return [(channel.topic, message.log_time, message.data)
                for _, channel, message in make_reader(stream).iter_messages()]


def test_round_trip_every_topic(bag_path: Path) -> None:
    expected = sorted(sample_messages(), key=lambda m: m[1])
    got = list(read_bag(bag_path))
    assert [(topic, t) for topic, t, _ in got] == [(topic, t) for topic, t, _ in expected]
    for (_, _, message), (_, _, want) in zip(got, expected, strict=True):
        assert plain(message) == want
    assert {m[0] for m in got} == set(TOPIC_TYPES)


def test_messages_come_in_log_time_order_and_filter(tmp_path: Path) -> None:
    path = tmp_path / 'order.mcap'
    with BagWriter(path, chunk_size_bytes=64) as bag:  # many chunks
        for t in (5, 1, 4, 2, 3):
            bag.write('/motor_power', t * NS, {'data': float(t)})
            bag.write('/engine_on', t * NS + 1, {'data': True})
    got = [(t, m.data) for _, t, m in read_bag(path, topics=['/motor_power'])]
    assert got == [(t * NS, float(t)) for t in (1, 2, 3, 4, 5)]
    assert BagReader(path).chunk_count > 1


def test_topics_counts_and_info(bag_path: Path) -> None:
    reader = BagReader(bag_path)
    topics = reader.topics()
    assert {name: (info.type_name, info.message_count) for name, info in topics.items()} == {
        name: (type_name, 3) for name, type_name in TOPIC_TYPES.items()}
    assert topics['/motor_power'].type_hash == msgdefs.type_hash('std_msgs/msg/Float64')
    info = bag_info(bag_path)
    assert info['message_count'] == 27
    assert (info['start_time_ns'], info['end_time_ns'], info['duration_s']) == (0, 2 * NS, 2.0)
    assert info['compression'] == 'zstd'
    assert info['size_bytes'] == bag_path.stat().st_size
    assert info['ros_distro'] == 'jazzy'
    assert info['metadata'] == METADATA
    assert info['topics']['/battery_state'] == {'type': 'sensor_msgs/msg/BatteryState',
                                               'message_count': 3}
    json.dumps(info)
    text = format_info(info)
    assert 'Messages:          27' in text
    assert 'Topic: /diagnostics' in text and 'diagnostic_msgs/msg/DiagnosticArray' in text
    assert 'hev_ems.vehicle_config: <3 lines>' in text


def test_metadata_round_trip(bag_path: Path) -> None:
    assert BagReader(bag_path).metadata() == METADATA


def test_second_write_is_byte_identical(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / 'a').mkdir()
    first = write_sample(tmp_path / 'a' / 'run.mcap')
    # A wall clock that moved on by a day must change nothing.
    monkeypatch.setattr(time, 'time', lambda: 1.9e9)
    monkeypatch.setattr(time, 'time_ns', lambda: 1_900_000_000 * NS)
    (tmp_path / 'b').mkdir()
    second = write_sample(tmp_path / 'b' / 'run.mcap')
    assert first.read_bytes() == second.read_bytes()
    changed = sample_messages()
    changed[0] = ('/clock', 0, {'clock': {'sec': 0, 'nanosec': 1}})
    (tmp_path / 'c').mkdir()
    assert write_sample(tmp_path / 'c' / 'run.mcap', changed).read_bytes() != first.read_bytes()


def test_mcap_layout_is_rosbag2s(bag_path: Path) -> None:
    with bag_path.open('rb') as stream:
        reader = make_reader(stream)
        header = reader.get_header()
        summary = reader.get_summary()
        assert summary is not None
        records = {record.name: record.metadata for record in reader.iter_metadata()}
    assert header.profile == 'ros2'
    assert header.library.startswith('hev_ems/')
    first_topics = [topic for topic, _, _ in sample_messages()[:9]]  # registration order
    assert [schema.name for schema in summary.schemas.values()] == list(
        dict.fromkeys(TOPIC_TYPES[topic] for topic in first_topics))
    for schema in summary.schemas.values():
        assert schema.encoding == 'ros2msg'
        assert schema.data.decode() == msgdefs.full_definition(schema.name)
    assert [channel.topic for channel in summary.channels.values()] == first_topics
    for channel in summary.channels.values():
        assert channel.message_encoding == 'cdr'
        assert set(channel.metadata) == {'offered_qos_profiles', 'topic_type_hash'}
        assert channel.metadata['topic_type_hash'].startswith('RIHS01_')
    assert summary.statistics is not None and summary.statistics.message_count == 27
    assert summary.chunk_indexes and {c.compression for c in summary.chunk_indexes} == {'zstd'}
    assert all(c.message_index_length > 0 for c in summary.chunk_indexes)
    assert [m.name for m in summary.metadata_indexes] == ['hev_ems', 'extra', 'rosbag2']
    assert set(records['rosbag2']) == {'serialized_metadata'}


def test_rosbag2_metadata_record(bag_path: Path) -> None:
    with bag_path.open('rb') as stream:
        records = {r.name: r.metadata for r in make_reader(stream).iter_metadata()}
    meta = yaml.safe_load(records['rosbag2']['serialized_metadata'])
    assert list(meta) == ['version', 'storage_identifier', 'duration', 'starting_time',
                          'message_count', 'topics_with_message_count', 'compression_format',
                          'compression_mode', 'relative_file_paths', 'files', 'custom_data',
                          'ros_distro']
    assert meta['version'] == 9
    assert meta['storage_identifier'] == 'mcap'
    assert meta['duration'] == {'nanoseconds': 2 * NS}
    assert meta['starting_time'] == {'nanoseconds_since_epoch': 0}
    assert meta['message_count'] == 27
    assert meta['relative_file_paths'] == ['sample.mcap']
    assert meta['files'] == [{'path': 'sample.mcap', 'starting_time':
                              {'nanoseconds_since_epoch': 0},
                              'duration': {'nanoseconds': 2 * NS}, 'message_count': 27}]
    assert (meta['compression_format'], meta['compression_mode']) == ('', '')
    assert meta['custom_data'] is None and meta['ros_distro'] == 'jazzy'
    topics = {entry['topic_metadata']['name']: entry for entry in
              meta['topics_with_message_count']}
    assert set(topics) == set(TOPIC_TYPES)
    for name, entry in topics.items():
        topic = entry['topic_metadata']
        assert entry['message_count'] == 3
        assert topic['type'] == TOPIC_TYPES[name]
        assert topic['serialization_format'] == 'cdr'
        assert topic['type_description_hash'] == msgdefs.type_hash(TOPIC_TYPES[name])
        assert isinstance(topic['offered_qos_profiles'], list)  # version 9: a list, not a string
    assert BagReader(bag_path).rosbag2_metadata() == meta


def test_offered_qos_profiles_parse_as_yaml(bag_path: Path) -> None:
    with bag_path.open('rb') as stream:
        channels = make_reader(stream).get_summary().channels.values()
    infinite = {'sec': 9223372036, 'nsec': 854775807}
    for channel in channels:
        profiles = yaml.safe_load(channel.metadata['offered_qos_profiles'])
        assert isinstance(profiles, list) and len(profiles) == 1
        profile = profiles[0]
        assert list(profile) == ['history', 'depth', 'reliability', 'durability', 'deadline',
                                 'lifespan', 'liveliness', 'liveliness_lease_duration',
                                 'avoid_ros_namespace_conventions']
        assert profile['deadline'] == profile['lifespan'] == infinite
        assert profile['liveliness_lease_duration'] == infinite
        assert (profile['history'], profile['durability'], profile['liveliness']) == (
            'keep_last', 'volatile', 'automatic')
        assert profile['avoid_ros_namespace_conventions'] is False
        if channel.topic == '/clock':
            assert (profile['reliability'], profile['depth']) == ('best_effort', 1)
        else:
            assert (profile['reliability'], profile['depth']) == ('reliable', 10)


def test_rosbags_anyreader_sees_the_same_bag(bag_path: Path) -> None:
    from rosbags.highlevel import AnyReader

    expected = sample_messages()
    with AnyReader([bag_path]) as reader:
        seen = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
        assert seen == {name: (type_name, 3) for name, type_name in TOPIC_TYPES.items()}
        assert reader.message_count == 27
        decoded = {(c.topic, t): reader.deserialize(raw, c.msgtype)
                   for c, t, raw in reader.messages()}
    assert decoded[('/motor_power', NS)].data == expected[6 + 9][2]['data']
    assert list(decoded[('/horizon/velocity', 2 * NS)].data) == [12.0, 12.5, 15.25]
    assert list(decoded[('/horizon/gear', 0)].data) == [1, 2, 3]
    assert decoded[('/clock', 2 * NS)].clock.sec == 2
    battery = decoded[('/battery_state', NS)]
    assert (battery.voltage, battery.current, battery.header.frame_id) == (354.5, -12.25,
                                                                            'vehicle')
    status = decoded[('/diagnostics', 2 * NS)].status[0]
    assert (status.level, status.values[1].value) == (2, 'optimal')


def test_rclpy_deserialises_our_cdr(bag_path: Path) -> None:
    from rclpy.serialization import deserialize_message

    expected = {(topic, t): message for topic, t, message in sample_messages()}
    for topic, t, data in raw_messages(bag_path):
        package, _, name = TOPIC_TYPES[topic].split('/')
        cls = getattr(importlib.import_module(f'{package}.msg'), name)
        assert plain(deserialize_message(data, cls)) == expected[(topic, t)], topic


def test_embedded_definitions_match_installed_files() -> None:
    for type_name in msgdefs.TYPE_NAMES:
        package, _, name = type_name.split('/')
        installed = (SHARE / package / 'msg' / f'{name}.msg').read_text()
        assert msgdefs.msg_text(type_name) == installed, type_name
        description = json.loads((SHARE / package / 'msg' / f'{name}.json').read_text())
        hashes = {h['type_name']: h['hash_string'] for h in description['type_hashes']}
        assert msgdefs.type_hash(type_name) == hashes[type_name]


def test_full_definition_is_rosbag2s_concatenation() -> None:
    def text(package: str, name: str) -> str:
        return (SHARE / package / 'msg' / f'{name}.msg').read_text()

    bar = '=' * 80
    assert msgdefs.full_definition('std_msgs/msg/Float64MultiArray') == (
        text('std_msgs', 'Float64MultiArray')
        + f'\n{bar}\nMSG: std_msgs/MultiArrayLayout\n' + text('std_msgs', 'MultiArrayLayout')
        + f'\n{bar}\nMSG: std_msgs/MultiArrayDimension\n'
        + text('std_msgs', 'MultiArrayDimension'))
    # Depth first, sorted, each dependency once (Header is also used by DiagnosticArray).
    assert msgdefs.full_definition('diagnostic_msgs/msg/DiagnosticArray') == (
        text('diagnostic_msgs', 'DiagnosticArray')
        + f'\n{bar}\nMSG: diagnostic_msgs/DiagnosticStatus\n'
        + text('diagnostic_msgs', 'DiagnosticStatus')
        + f'\n{bar}\nMSG: diagnostic_msgs/KeyValue\n' + text('diagnostic_msgs', 'KeyValue')
        + f'\n{bar}\nMSG: std_msgs/Header\n' + text('std_msgs', 'Header')
        + f'\n{bar}\nMSG: builtin_interfaces/Time\n' + text('builtin_interfaces', 'Time'))
    assert msgdefs.full_definition('std_msgs/msg/Bool') == text('std_msgs', 'Bool')


def _assert_bag_error(path: Path, *phrases: str) -> BagError:
    with pytest.raises(BagError) as caught:
        reader = BagReader(path)
        list(reader.messages())
    message = str(caught.value)
    assert str(path) in message and '\n' not in message
    for phrase in phrases:
        assert phrase in message
    assert isinstance(caught.value, HevEmsError) and isinstance(caught.value, ValueError)
    return caught.value


def test_flipped_bytes_in_a_chunk_raise(bag_path: Path) -> None:
    with bag_path.open('rb') as stream:
        chunk = make_reader(stream).get_summary().chunk_indexes[0]
    data = bytearray(bag_path.read_bytes())
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2
    for offset in range(middle, middle + 4):
        data[offset] ^= 0xFF
    bag_path.write_bytes(bytes(data))
    _assert_bag_error(bag_path, 'damaged')


def test_flipped_bytes_in_the_summary_raise(bag_path: Path) -> None:
    data = bytearray(bag_path.read_bytes())
    data[-200] ^= 0x55
    bag_path.write_bytes(bytes(data))
    _assert_bag_error(bag_path, 'damaged')


def test_any_flipped_byte_raises_bag_error(bag_path: Path) -> None:
    # Chunk, data-section and summary CRCs cover every byte: no damage goes unnoticed, and
    # none escapes as a raw MCAP, zstd, struct or decode error.
    data = bag_path.read_bytes()
    damaged = bag_path.with_name('damaged.mcap')
    for offset in range(0, len(data), 61):
        flipped = bytearray(data)
        flipped[offset] ^= 0x10
        damaged.write_bytes(bytes(flipped))
        with pytest.raises(BagError, match='damaged|truncated|not an MCAP|profile'):
            reader = BagReader(damaged)
            list(reader.messages())
            reader.metadata()


def test_truncated_file_raises(bag_path: Path) -> None:
    data = bag_path.read_bytes()
    bag_path.write_bytes(data[: len(data) // 2])
    _assert_bag_error(bag_path, 'truncated or not closed')


@pytest.mark.parametrize('content', [b'', b'hello, this is text\n' * 10,
                                     b'\x89PNG\r\n\x1a\n' + bytes(64)])
def test_foreign_files_raise(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / 'foreign.mcap'
    path.write_bytes(content)
    _assert_bag_error(path, 'not an MCAP file')


def test_mcap_without_ros2_profile_raises(tmp_path: Path) -> None:
    stream = io.BytesIO()
    writer = McapWriter(stream)
    writer.start(profile='', library='other')
    writer.finish()
    path = tmp_path / 'plain.mcap'
    path.write_bytes(stream.getvalue())
    _assert_bag_error(path, "profile is ''", 'ros2')


def _foreign_ros2_bag(path: Path, data: bytes, **options: Any) -> Path:
    """A ros2-profile MCAP written without hev_ems: Float64 on 'x', no QoS, no rosbag2 record."""
    with path.open('wb') as stream:
        writer = McapWriter(stream, **options)
        writer.start(profile='ros2', library='someone else')
        schema = writer.register_schema('std_msgs/msg/Float64', 'ros2msg',
                                        msgdefs.full_definition('std_msgs/msg/Float64').encode())
        channel = writer.register_channel('x', 'cdr', schema)
        for t in (3, 1):
            writer.add_message(channel, log_time=t, data=data, publish_time=t)
        writer.finish()
    return path


def test_bag_of_another_writer_without_statistics(tmp_path: Path) -> None:
    data = bytes.fromhex('00010000') + struct.pack('<d', 2.5)  # CDR header, float64
    path = _foreign_ros2_bag(tmp_path / 'other.mcap', data, use_statistics=False)
    reader = BagReader(path)
    topic = reader.topics()['x']
    assert (topic.type_name, topic.message_count, topic.offered_qos_profiles) == (
        'std_msgs/msg/Float64', 2, '')
    assert (reader.start_time_ns, reader.end_time_ns, reader.rosbag2_metadata()) == (1, 3, {})
    assert [(t, m.data) for _, t, m in reader.messages()] == [(1, 2.5), (3, 2.5)]


def test_undecodable_message_raises(tmp_path: Path) -> None:
    path = _foreign_ros2_bag(tmp_path / 'short.mcap', bytes.fromhex('0001000000'))
    error = _assert_bag_error(path, "message on 'x' at log time 1 ns does not decode")
    assert str(error).count(str(path)) == 1


def test_missing_file_raises(tmp_path: Path) -> None:
    _assert_bag_error(tmp_path / 'nothing.mcap', 'cannot read')


def test_empty_bag_is_valid(tmp_path: Path) -> None:
    path = tmp_path / 'empty.mcap'
    BagWriter(path).close()
    reader = BagReader(path)
    assert (reader.message_count, reader.topics(), list(reader.messages())) == (0, {}, [])
    assert reader.rosbag2_metadata()['message_count'] == 0


def test_numpy_arrays_and_explicit_topics(tmp_path: Path) -> None:
    path = tmp_path / 'np.mcap'
    with BagWriter(path) as bag:
        bag.add_topic('extra/velocity', 'std_msgs/msg/Float64MultiArray',
                      qos=QosProfile(depth=5, durability='transient_local'))
        bag.write('extra/velocity', 7, {'data': np.linspace(0.0, 1.0, 5)}, publish_time_ns=3)
    (_, t, message), = read_bag(path)
    assert (t, list(message.data)) == (7, [0.0, 0.25, 0.5, 0.75, 1.0])
    qos = yaml.safe_load(BagReader(path).topics()['extra/velocity'].offered_qos_profiles)
    assert (qos[0]['depth'], qos[0]['durability']) == (5, 'transient_local')


@pytest.mark.parametrize(('topic', 'time_ns', 'message', 'phrase'), [
    ('no/such/topic', 0, {'data': 1.0}, 'not in TOPIC_TYPES'),
    ('/motor_power', 0, {'dta': 1.0}, "no field 'dta'"),
    ('/motor_power', 0, {'data': 'fast'}, 'must be a number'),
    ('/horizon/gear', 0, {'data': [1, 2.5]}, 'data[1] = 2.5 must be an integer'),
    ('/horizon/gear', 0, {'data': [2**31]}, 'out of range'),
    ('/engine_on', 0, {'data': 1}, 'must be a bool'),
    ('/battery_state', 0, {'voltage': 1e39}, 'float32'),
    ('/motor_power', -1, {'data': 1.0}, 'log_time_ns = -1'),
    ('/motor_power', 1.5, {'data': 1.0}, 'log_time_ns = 1.5'),
])
def test_malformed_writes_raise(tmp_path: Path, topic: str, time_ns: Any, message: Any,
                                phrase: str) -> None:
    with BagWriter(tmp_path / 'bad.mcap') as bag, pytest.raises(BagError) as caught:
        bag.write(topic, time_ns, message)
    assert phrase in str(caught.value)


def test_writer_argument_errors(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="must end in '.mcap'"):
        BagWriter(tmp_path / 'bag.db3')
    with pytest.raises(BagError, match='rosbag2'):
        BagWriter(tmp_path / 'a.mcap', metadata={'rosbag2': {'k': 'v'}})
    with pytest.raises(BagError, match="metadata\\['x'\\]\\['n'\\] = 1"):
        BagWriter(tmp_path / 'b.mcap', metadata={'x': {'n': 1}})  # type: ignore[dict-item]
    bag = BagWriter(tmp_path / 'c.mcap')
    bag.add_topic('/motor_power', 'std_msgs/msg/Float64')
    with pytest.raises(BagError, match='already registered'):
        bag.add_topic('/motor_power', 'std_msgs/msg/Bool')
    with pytest.raises(BagError, match='no message definition'):
        bag.add_topic('image', 'sensor_msgs/msg/Image')
    bag.close()
    bag.close()
    with pytest.raises(BagError, match='is closed'):
        bag.write('/motor_power', 0, {'data': 1.0})
    assert BagReader(tmp_path / 'c.mcap').topics()['/motor_power'].message_count == 0
