"""Pure tests of the bag format: schemas, QoS consistency, round trip through two readers, damage."""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from coman_valve_ros import names
from coman_valve_ros.recording import (BagCorruptError, BagError, BagReader, MessageDefinitionSource, Recorder,
                                       RecorderError, RecorderOptions, make_qos, recover_bag)
from coman_valve_ros.recording.msgdefs import DELIMITER
from coman_valve_ros.recording.qos import adapt_subscription, parse_qos_yaml, qos_yaml
from coman_valve_ros.recording.topics import PatternError, RateLimiter, TopicFilter, parse_rate_limits

TS = get_typestore(Stores.ROS2_JAZZY)
JS = 'sensor_msgs/msg/JointState'
WR = 'geometry_msgs/msg/WrenchStamped'


def joint_state(i: int) -> bytes:
    T, H = TS.types['builtin_interfaces/msg/Time'], TS.types['std_msgs/msg/Header']
    msg = TS.types[JS](header=H(stamp=T(sec=i, nanosec=7), frame_id='base'), name=['LShSag', 'RShSag'],
                       position=np.array([0.1 * i, -0.1 * i]), velocity=np.zeros(2), effort=np.zeros(2))
    return bytes(TS.serialize_cdr(msg, JS))


def wrench(i: int) -> bytes:
    T, H = TS.types['builtin_interfaces/msg/Time'], TS.types['std_msgs/msg/Header']
    V = TS.types['geometry_msgs/msg/Vector3']
    msg = TS.types[WR](header=H(stamp=T(sec=i, nanosec=0), frame_id='left_ft_sensor'),
                       wrench=TS.types['geometry_msgs/msg/Wrench'](force=V(x=float(i), y=0.0, z=-1.0),
                                                                    torque=V(x=0.0, y=0.0, z=0.0)))
    return bytes(TS.serialize_cdr(msg, WR))


def top_level_records(data: bytes) -> list[tuple[int, int, int]]:
    """(offset, opcode, length) of the data-section records, up to and including DataEnd."""
    out, pos = [], 8
    while pos < len(data):
        opcode, length = struct.unpack_from('<BQ', data, pos)
        out.append((pos, opcode, length))
        if opcode == 0x0F:
            break
        pos += 9 + length
    return out


def make_bag(root: Path, compression: str = 'zstd', chunk_size: int = 2048) -> Path:
    """60 JointStates + 20 wrenches (latched-QoS topic) with known log times [ns]."""
    rec = Recorder(root / 'bag', RecorderOptions(compression=compression, chunk_size=chunk_size))
    rec.add_topic(names.JOINT_STATES, JS, [make_qos(depth=10)])
    rec.add_topic(names.WRIST_WRENCH['left'], WR,
                  [make_qos(reliability='best_effort', durability='transient_local', depth=1)])
    for i in range(60):
        rec.write(names.JOINT_STATES, joint_state(i), 1_000_000_000 + i * 2_000_000)
        if i % 3 == 0:
            rec.write(names.WRIST_WRENCH['left'], wrench(i), 1_000_000_000 + i * 2_000_000 + 1)
    summary = rec.close()
    assert summary.counts == {names.JOINT_STATES: 60, names.WRIST_WRENCH['left']: 20}
    return root / 'bag'


def test_full_text_is_rosbag2_style() -> None:
    text = MessageDefinitionSource().full_text('coman_valve_msgs/msg/ImpedanceState')
    blocks = text.split('\n' + DELIMITER)
    heads = [b.splitlines()[0] for b in blocks[1:]]
    # Depth-first in sorted order, each dependency once; bare names get the package prefix.
    assert heads == ['MSG: coman_valve_msgs/ArmImpedance', 'MSG: std_msgs/Header',
                     'MSG: builtin_interfaces/Time']
    assert 'float64 k_x_d' in blocks[0] and 'float64[36] realized_stiffness' in blocks[1]


def test_qos_yaml_round_trip_and_adaptation() -> None:
    profiles = [make_qos(depth=3), make_qos(reliability='best_effort', durability='transient_local')]
    assert parse_qos_yaml(qos_yaml(profiles)) == profiles
    assert adapt_subscription(profiles) == ('best_effort', 'volatile')
    assert adapt_subscription(profiles[:1]) == ('reliable', 'volatile')
    with pytest.raises(ValueError):
        make_qos(reliability='sometimes')


@pytest.mark.parametrize('compression', ['zstd', 'lz4', 'none'])
def test_round_trip_mcap_and_rosbags(tmp_path: Path, compression: str) -> None:
    bag = make_bag(tmp_path, compression)
    mcap_file = bag / 'bag_0.mcap'
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    assert meta['relative_file_paths'] == ['bag_0.mcap'] and meta['message_count'] == 80
    assert meta['starting_time']['nanoseconds_since_epoch'] == 1_000_000_000
    assert meta['duration']['nanoseconds'] == 59 * 2_000_000

    # 1) mcap reader: profile, schemas (complete definitions), counts, times, content.
    with open(mcap_file, 'rb') as f:
        reader = make_reader(f)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {JS, WR}
        assert all(s.encoding == 'ros2msg' for s in schemas.values())
        assert schemas[JS].data.decode() == MessageDefinitionSource().full_text(JS)
        assert {c.message_encoding for c in summary.channels.values()} == {'cdr'}
    decoded = list(read_ros2_messages(str(mcap_file)))
    js = [d for d in decoded if d.channel.topic == names.JOINT_STATES]
    assert [d.log_time_ns for d in js] == [1_000_000_000 + i * 2_000_000 for i in range(60)]
    assert [d.ros_msg.header.stamp.sec for d in js] == list(range(60))
    assert js[5].ros_msg.name == ['LShSag', 'RShSag']

    # 2) rosbags directory reader: finds every message (the QoS in metadata.yaml and channels agree).
    with AnyReader([bag], default_typestore=TS) as ar:
        counts = {c.topic: c.msgcount for c in ar.connections}
        assert counts == {names.JOINT_STATES: 60, names.WRIST_WRENCH['left']: 20}
        got = [(c.topic, t, ar.deserialize(raw, c.msgtype)) for c, t, raw in ar.messages()]
        durability = {c.ext.offered_qos_profiles[0].durability.name for c in ar.connections
                      if c.topic == names.WRIST_WRENCH['left']}
    assert len(got) == 80
    wr = [m for topic, _, m in got if topic == names.WRIST_WRENCH['left']]
    assert [m.wrench.force.x for m in wr] == [float(i) for i in range(0, 60, 3)]
    assert durability == {'TRANSIENT_LOCAL'}


def test_recorder_refuses_misuse(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / 'b')
    with pytest.raises(RecorderError):
        rec.write('/nope', b'', 0)
    rec.add_topic('/a', JS)
    with pytest.raises(RecorderError):
        rec.add_topic('/a', WR)
    rec.close()
    with pytest.raises(RecorderError):
        rec.write('/a', joint_state(0), 0)
    with pytest.raises(RecorderError):
        Recorder(tmp_path / 'b')  # exists and is not empty
    with pytest.raises(RecorderError):
        RecorderOptions(compression='gzip')


def test_truncated_bag_names_file_and_offset_and_recovers(tmp_path: Path) -> None:
    bag = make_bag(tmp_path)
    data = (bag / 'bag_0.mcap').read_bytes()
    data_end = top_level_records(data)[-1][0]  # offset of the DataEnd record
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[: data_end * 6 // 10])
    with pytest.raises(BagCorruptError) as info:
        list(BagReader(cut).messages())
    assert info.value.file == cut and 0 < info.value.offset < data_end * 6 // 10
    assert str(cut) in str(info.value) and str(info.value.offset) in str(info.value)

    reader = BagReader(cut, recover=True)
    partial = list(reader.messages())
    assert 0 < len(partial) < 80 and reader.result.problems
    # The readable part is a prefix of the recording.
    full = list(BagReader(bag).messages())
    assert [m.data for m in partial] == [m.data for m in full[: len(partial)]]

    report = recover_bag(cut, tmp_path / 'fixed')
    assert sum(report.counts.values()) == len(partial)
    with AnyReader([tmp_path / 'fixed'], default_typestore=TS) as ar:
        assert sum(1 for _ in ar.messages()) == len(partial)


@pytest.mark.parametrize('compression,where', [('none', 'middle'), ('zstd', 'middle'), ('zstd', 'frame header'),
                                               ('lz4', 'middle'), ('lz4', 'frame header')])
def test_corrupt_chunk_is_reported_and_skipped_with_recover(tmp_path: Path, compression: str, where: str) -> None:
    """A damaged chunk: a CRC mismatch (uncompressed), or a decompression error (zstandard.ZstdError, lz4's
    RuntimeError) that used to escape as a traceback from replay, plot and recovery."""
    if compression == 'lz4':
        pytest.importorskip('lz4')
    bag = make_bag(tmp_path, compression=compression)
    data = bytearray((bag / 'bag_0.mcap').read_bytes())
    chunks = [(pos, length) for pos, opcode, length in top_level_records(data) if opcode == 0x06]
    first_chunk, length = max(chunks[:3], key=lambda c: c[1])  # an early chunk with messages
    # chunk body: start, end, uncompressed size (3 x u64), CRC (u32), compression (u32 length + name),
    # records length (u64), then the (compressed) records
    records = first_chunk + 9 + 8 * 3 + 4 + 4 + len(compression if compression != 'none' else '') + 8
    data[records + 1 if where == 'frame header' else first_chunk + 9 + length // 2] ^= 0xFF
    bad = tmp_path / 'bad.mcap'
    bad.write_bytes(bytes(data))
    with pytest.raises(BagCorruptError) as info:
        list(BagReader(bad).messages())
    assert info.value.offset == first_chunk
    reader = BagReader(bad, recover=True)
    kept = list(reader.messages())
    assert len(reader.result.problems) == 1 and 0 < len(kept) < 80


def test_topic_filter_and_rate_limits() -> None:
    flt = TopicFilter(['/coman/**', '/clock'], ['/coman/sim/**'])
    assert flt.matches('/coman/joint_states') and flt.matches('/coman/camera/color/image_raw')
    assert flt.matches('/clock') and not flt.matches('/coman/sim/ground_truth/valve')
    assert not flt.matches('/rosout') and not flt.matches('/comanx/a')
    assert TopicFilter(['/coman/camera/*/image_raw']).matches('/coman/camera/depth/image_raw')
    assert not TopicFilter(['/coman/*']).matches('/coman/camera/depth/image_raw')
    with pytest.raises(PatternError):
        parse_rate_limits(['/coman/camera/**'])
    with pytest.raises(PatternError):
        TopicFilter(['coman/**'])
    limiter = RateLimiter(parse_rate_limits(['/coman/camera/**=2.0']))
    # 10 Hz camera with +-5 ms jitter over 10 s -> 2 Hz kept; other topics untouched.
    rng = np.random.default_rng(0)
    kept = sum(limiter.accept('/coman/camera/color/image_raw', int((k * 0.1 + rng.uniform(-5e-3, 5e-3)) * 1e9))
               for k in range(100))
    assert kept == 20
    assert all(limiter.accept(names.JOINT_STATES, k) for k in range(100))


def test_default_run_names_do_not_collide(tmp_path: Path) -> None:
    first, second = Recorder.create(tmp_path), Recorder.create(tmp_path)
    assert first.path != second.path and first.path.name.startswith('run_')
    assert first.mcap_path.name == f'{first.path.name}_0.mcap'
    first.close()
    second.close()
    with pytest.raises(RecorderError):
        Recorder.create(tmp_path, first.path.name)  # an explicit name is never overwritten


def test_two_recorders_racing_for_one_default_name_get_two_bags(tmp_path: Path, monkeypatch) -> None:
    """Two recorders started in the same second both saw the name free and opened the same file ('wb'): the
    file is now created exclusively, and the loser takes the next name."""
    from coman_valve_ros.recording import writer
    monkeypatch.setattr(writer, 'default_run_name', lambda: 'run_same_second')
    first = Recorder.create(tmp_path)
    real_exists = Path.exists
    monkeypatch.setattr(Path, 'exists', lambda self: False if self.name == 'run_same_second' else real_exists(self))
    second = Recorder.create(tmp_path)            # its existence check passes: the race
    assert first.path.name == 'run_same_second' and second.path.name == 'run_same_second_1'
    first.close()
    second.close()


def test_malformed_or_split_metadata(tmp_path: Path) -> None:
    """metadata.yaml that is not a mapping (AttributeError before) falls back to the .mcap in the folder; a bag
    split over several files is refused by name instead of silently reading the first."""
    bag = make_bag(tmp_path)
    meta = bag / 'metadata.yaml'
    good = meta.read_text()
    meta.write_text('rosbag2_bagfile_information: [1, 2]\n')
    assert len(list(BagReader(bag).messages())) == 80
    meta.write_bytes(b'\xff\xfe not utf-8')
    assert len(list(BagReader(bag).messages())) == 80
    split = yaml.safe_load(good)
    split['rosbag2_bagfile_information']['relative_file_paths'] = ['bag_0.mcap', 'bag_1.mcap']
    meta.write_text(yaml.safe_dump(split))
    with pytest.raises(BagError, match='split into 2 files'):
        BagReader(bag)


def test_a_type_without_its_definition_keeps_its_name_and_a_failed_close_still_leaves_a_bag(tmp_path: Path,
                                                                                             monkeypatch) -> None:
    """No .msg installed for a type: recorded with an empty definition that still names the type (schema id 0
    lost it: replay said "cannot load message type ''"). A finish() that fails (disk full) still closes the
    file and writes metadata.yaml, and the error reaches the caller."""
    rec = Recorder(tmp_path / 'b')
    rec.add_topic('/custom', 'nowhere_pkg/msg/Thing')
    assert any('without its message definition' in w for w in rec.warnings)
    rec.write('/custom', b'\x00\x01\x00\x00', 1_000)
    rec.close()
    reader = BagReader(tmp_path / 'b')
    assert reader.summary().topics['/custom'].type_name == 'nowhere_pkg/msg/Thing'
    assert [m.data for m in reader.messages()] == [b'\x00\x01\x00\x00']

    rec = Recorder(tmp_path / 'c')
    rec.add_topic(names.JOINT_STATES, JS)
    rec.write(names.JOINT_STATES, joint_state(1), 1_000)

    def disk_full() -> None:
        raise OSError(28, 'No space left on device')
    monkeypatch.setattr(rec._writer, 'finish', disk_full)
    with pytest.raises(OSError):
        rec.close()
    assert rec.closed and rec._file.closed and (tmp_path / 'c' / 'metadata.yaml').is_file()
    assert rec.close().counts == {names.JOINT_STATES: 1}        # idempotent after the failure
    # what was flushed before stays readable (here nothing: the one message was in the chunk finish() writes)
    assert [m.data for m in BagReader(tmp_path / 'c', recover=True).messages()] in ([], [joint_state(1)])
