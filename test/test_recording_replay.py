"""bag_replay (the executable, as a subprocess): same sequence on a subscriber, timing, filters, and a
clear error (file + offset) for a damaged bag unless --recover."""
from __future__ import annotations

import contextlib
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from rclpy.qos import QoSProfile
from rosbags.typesys import Stores, get_typestore

from coman_valve_ros import names
from coman_valve_ros.recording import Recorder, RecorderOptions, make_qos
from coman_valve_ros.testing.ros_harness import WaitTimeout
from sensor_msgs.msg import JointState
from std_msgs.msg import String

TS = get_typestore(Stores.ROS2_JAZZY)
JS = 'sensor_msgs/msg/JointState'
N = 200
PERIOD_NS = 10_000_000  # 100 Hz for 2 s of bag time
STATUS = '/coman/test/status'


def joint_state(i: int) -> bytes:
    T, H = TS.types['builtin_interfaces/msg/Time'], TS.types['std_msgs/msg/Header']
    msg = TS.types[JS](header=H(stamp=T(sec=i, nanosec=0), frame_id=''), name=['LElbj'],
                       position=np.array([float(i)]), velocity=np.zeros(0), effort=np.zeros(0))
    return bytes(TS.serialize_cdr(msg, JS))


@pytest.fixture(scope='module')
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp('replay') / 'bag'
    rec = Recorder(path, RecorderOptions(chunk_size=4096))
    rec.add_topic(names.JOINT_STATES, JS, [make_qos(depth=10)])
    rec.add_topic(STATUS, 'std_msgs/msg/String', [make_qos(durability='transient_local', depth=1)])
    t0 = 5_000_000_000
    rec.write(STATUS, bytes(TS.serialize_cdr(TS.types['std_msgs/msg/String'](data='ready'),
                                             'std_msgs/msg/String')), t0)
    for i in range(N):
        rec.write(names.JOINT_STATES, joint_state(i), t0 + i * PERIOD_NS)
    rec.close()
    return path


def run_replay(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, '-m', 'coman_valve_ros.tools.bag_replay', *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(proc: subprocess.Popen, timeout: float = 30.0) -> tuple[int, str]:
    try:
        _, err = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc.returncode, err


def test_replay_recreates_sequence_with_timing(ros, bag: Path) -> None:
    node = ros.make_node('replay_listener')
    got: list[tuple[float, JointState]] = []
    node.create_subscription(JointState, names.JOINT_STATES,
                             lambda m: got.append((time.monotonic(), m)), QoSProfile(depth=1000))
    status = ros.collect(String, STATUS, QoSProfile(depth=10))
    proc = run_replay(str(bag), '--rate', '4', '--delay', '0.5', '--wait-for-subscribers', '20')
    try:
        ros.wait_until(lambda: len(got) >= N or proc.poll() is not None, 30.0, 'replayed messages')
        with contextlib.suppress(WaitTimeout):  # the last samples may still be in flight
            ros.wait_until(lambda: len(got) >= N, 3.0)
    finally:
        code, err = finish(proc)
    assert code == 0 and len(got) == N, (len(got), err)
    assert [m.position[0] for _, m in got] == [float(i) for i in range(N)]  # count, order, content
    assert [m.header.stamp.sec for _, m in got] == list(range(N))
    span = got[-1][0] - got[0][0]
    assert 0.35 < span < 0.9, span  # 1.99 s of bag time at rate 4 = 0.5 s
    assert [s.data for s in status] == ['ready']


def test_replay_topic_filter_and_start_offset(ros, bag: Path) -> None:
    got = ros.collect(JointState, names.JOINT_STATES, QoSProfile(depth=1000))
    status = ros.collect(String, STATUS, QoSProfile(depth=10))
    proc = run_replay(str(bag / 'bag_0.mcap'), '--rate', '10', '--delay', '0.5', '--start-offset', '1.0',
                      '--topics', names.JOINT_STATES, '--wait-for-subscribers', '20')
    try:
        ros.wait_until(lambda: proc.poll() is not None, 30.0, 'replay to finish')
        ros.spin_for(0.3)
    finally:
        code, err = finish(proc)
    assert code == 0, err
    assert [m.position[0] for m in got] == [float(i) for i in range(100, N)]
    assert status == []


def test_damaged_bag_error_and_recover(tmp_path: Path, bag: Path) -> None:
    data = (bag / 'bag_0.mcap').read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[: len(data) // 3])
    code, err = finish(run_replay(str(cut), '--delay', '0'))
    assert code == 2, err
    assert str(cut) in err and 'byte offset' in err and '--recover' in err
    code, err = finish(run_replay(str(cut), '--delay', '0', '--rate', '50', '--recover'))
    assert code == 0, err
    assert 'published' in err and 'damaged bag' in err


@pytest.mark.parametrize('args,expect', [
    (('--rate', 'nan'), '--rate must be in'), (('--rate', '1e300'), '--rate must be in'),
    (('--start-offset', 'inf'), '--start-offset must be finite'), (('--delay', 'inf'), '--delay must be finite'),
    (('--clock', '0'), '--clock rate must be finite and > 0'),
    (('--topics', '/not/recorded'), 'nothing to replay'),
    (('--start-offset', '1000', '--loop'), 'beyond the bag')])
def test_bad_replay_requests_exit_2_with_the_reason(bag: Path, args: tuple, expect: str) -> None:
    """NaN or infinite arguments used to raise tracebacks (or --delay inf an OverflowError); a filter matching
    nothing, or an offset past the end, ended 'successfully' having published nothing (with --loop: a tight
    loop no signal ended)."""
    code, err = finish(run_replay(str(bag), '--delay', '0', *args))
    assert code == 2 and expect in err and 'Traceback' not in err, (code, err)


def test_python_api_loop_and_clock(ros, bag: Path) -> None:
    """replay_bag from a node of this process: --loop repeats, --clock publishes bag time."""
    from rosgraph_msgs.msg import Clock

    from coman_valve_ros.tools.bag_replay import replay_bag

    got = ros.collect(JointState, names.JOINT_STATES, QoSProfile(depth=1000))
    clocks = ros.collect(Clock, names.CLOCK, QoSProfile(depth=1000))
    node = ros.make_node('replayer')
    stop = threading.Event()
    result: dict = {}
    worker = threading.Thread(target=lambda: result.update(stats=replay_bag(
        bag, node, rate=8.0, loop=True, clock=True, clock_rate=50.0, delay=0.3, wait_for_subscribers=10.0,
        topics=[names.JOINT_STATES],
        stop=stop)))
    worker.start()
    try:
        ros.wait_until(lambda: len(got) >= 2 * N, 20.0, 'two passes of the bag')
    finally:
        stop.set()
        worker.join(timeout=10.0)
    assert not worker.is_alive()
    assert result['stats'].loops >= 2
    values = [m.position[0] for m in got]
    assert values[: 2 * N] == [float(i) for i in range(N)] * 2
    bag_times = [c.clock.sec + c.clock.nanosec * 1e-9 for c in clocks]
    assert len(bag_times) > 10
    assert all(5.0 <= t <= 7.1 for t in bag_times)  # the bag spans 5.00 .. 6.99 s


def test_foreign_channels_are_skipped_by_name(tmp_path: Path) -> None:
    """A foreign MCAP: a JSON-encoded channel is not replayed as if it were CDR, a schema name that is no
    ROS type is refused with the reason, and unreadable QoS metadata is no traceback. Nothing left to
    replay: exit 2, naming each."""
    from mcap.writer import Writer
    path = tmp_path / 'foreign.mcap'
    with open(path, 'wb') as f:
        w = Writer(f)
        w.start()
        js = w.register_schema(name='pkg/msg/Thing', encoding='jsonschema', data=b'{}')
        odd = w.register_schema(name='/x/y', encoding='ros2msg', data=b'int32 a')
        c1 = w.register_channel(topic='/json_topic', message_encoding='json', schema_id=js,
                                metadata={'offered_qos_profiles': ': not [yaml'})
        c2 = w.register_channel(topic='/odd_topic', message_encoding='cdr', schema_id=odd)
        for i in range(3):
            w.add_message(c1, log_time=i * 1000, data=b'{"a": 1}', publish_time=i * 1000)
            w.add_message(c2, log_time=i * 1000 + 1, data=b'\x00\x01\x00\x00\x01\x00\x00\x00', publish_time=0)
        w.finish()
    code, err = finish(run_replay(str(path), '--delay', '0'))
    assert code == 2 and 'Traceback' not in err, err
    assert "/json_topic not replayed: messages encoded as 'json'" in err
    assert '/odd_topic not replayed: cannot load message type' in err and 'nothing to replay' in err
