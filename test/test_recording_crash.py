"""recorder_node as a process: SIGINT/SIGTERM finalise the bag; after SIGKILL everything older than the
flush period is readable (after recover_bag) and the strict reader names the damage."""
from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from rclpy.qos import QoSProfile
from rosbags.highlevel import AnyReader

from coman_valve_ros import names
from coman_valve_ros.recording import BagCorruptError, BagReader, recover_bag
from sensor_msgs.msg import JointState

FLUSH_PERIOD = 0.5  # [s]
FLUSH_TIMER = 0.1   # [s] recorder_node.FLUSH_TIMER_PERIOD


def start_recorder(out: Path, run: str, publish_times: bool = True) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, '-m', 'coman_valve_ros.nodes.recorder_node', '--ros-args',
         '-p', 'use_sim_time:=false', '-p', f'output_dir:={out}', '-p', f'run_name:={run}',
         '-p', f'flush_period:={FLUSH_PERIOD}', '-p', 'discovery_period:=0.1',
         '-p', f'publish_times:={str(publish_times).lower()}'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def stop(proc: subprocess.Popen, sig: int, timeout: float = 15.0) -> str:
    """Send ``sig``, wait (bounded) for the exit; always reaps; returns the output."""
    try:
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=timeout)
        return out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


@pytest.fixture
def publisher(ros):
    node = ros.make_node('crash_publisher')
    return node, node.create_publisher(JointState, names.JOINT_STATES, QoSProfile(depth=100))


def wait_subscribed(ros, pub, proc: subprocess.Popen) -> None:
    ros.wait_until(lambda: pub.get_subscription_count() > 0 or proc.poll() is not None, 30.0,
                   'recorder_node subscription')
    assert proc.poll() is None, proc.communicate()[0]
    ros.spin_for(0.3)


@pytest.mark.parametrize(('sig', 'publish_times'), [(signal.SIGINT, True), (signal.SIGTERM, True),
                                                     (signal.SIGINT, False)])
def test_signal_finalises_bag(ros, publisher, tmp_path: Path, sig: int, publish_times: bool) -> None:
    """publish_times false: the EventsExecutor path (publish time = log time, no sequence numbers)."""
    _, pub = publisher
    proc = start_recorder(tmp_path, 'sig', publish_times)
    try:
        wait_subscribed(ros, pub, proc)
        for i in range(150):
            pub.publish(JointState(name=['x'], position=[float(i)]))
            ros.spin_for(0.002)
        ros.spin_for(0.5)
    finally:
        out = stop(proc, sig)
    assert proc.returncode == 0 and 'Traceback' not in out, out     # a requested stop is a normal end
    bag = tmp_path / 'sig'
    assert (bag / 'metadata.yaml').is_file(), out
    with AnyReader([bag]) as ar:
        values = [ar.deserialize(raw, c.msgtype).position[0] for c, _, raw in ar.messages()]
    assert values == [float(i) for i in range(150)]
    raw = list(BagReader(bag).messages())
    if publish_times:       # DDS source timestamps (sent before received) and publication sequence numbers
        assert all(m.publish_time <= m.log_time for m in raw)
        sequences = [m.sequence for m in raw]
        assert sequences == sorted(sequences) and sequences[0] > 0
    else:
        assert all(m.publish_time == m.log_time and m.sequence == 0 for m in raw)


def test_sigkill_keeps_everything_older_than_flush_period(ros, publisher, tmp_path: Path) -> None:
    _, pub = publisher
    proc = start_recorder(tmp_path, 'kill')
    sent: list[float] = []
    try:
        wait_subscribed(ros, pub, proc)
        deadline = time.monotonic() + 2.3
        while time.monotonic() < deadline:  # ~100 Hz, still publishing when the kill comes
            pub.publish(JointState(name=['x'], position=[float(len(sent))]))
            sent.append(time.monotonic())
            ros.spin_for(0.01)
        kill_time = time.monotonic()
    finally:
        stop(proc, signal.SIGKILL)
    bag = tmp_path / 'kill'
    assert not (bag / 'metadata.yaml').exists()
    with pytest.raises(BagCorruptError) as info:
        list(BagReader(bag).messages())
    assert 'kill_0.mcap' in str(info.value)

    report = recover_bag(bag)
    with AnyReader([report.output]) as ar:
        values = [ar.deserialize(raw, c.msgtype).position[0] for c, _, raw in ar.messages()]
    must_have = sum(1 for t in sent if t < kill_time - FLUSH_PERIOD - FLUSH_TIMER - 0.1)
    assert must_have > 100
    assert values == [float(i) for i in range(len(values))]  # a gap-free prefix of what was sent
    assert len(values) >= must_have, (len(values), must_have, len(sent))
    print(f"SIGKILL: sent {len(sent)}, recovered {len(values)}, required {must_have}")


@pytest.mark.parametrize('param', ['flush_period:=2', 'flush_period:=0.0', 'queue_depth:=0'])
def test_a_bad_parameter_value_exits_1_with_a_message_not_a_traceback(tmp_path: Path, param: str) -> None:
    """A parameter of the wrong type (an integer for a double) or out of its range is a user error: one line
    saying why, exit code 1 (it used to escape as a ParameterException traceback)."""
    proc = subprocess.run(
        [sys.executable, '-m', 'coman_valve_ros.nodes.recorder_node', '--ros-args', '-p', 'use_sim_time:=false',
         '-p', f'output_dir:={tmp_path}', '-p', param], capture_output=True, text=True, timeout=60)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 1, out
    assert 'cannot start recording' in out and 'Traceback' not in out, out


# recorder_node with a DDS teardown that never returns (as one Publisher.destroy was seen to block in the DDS
# writer's destructor): the process must still exit, with the bag complete.
_STUCK_TEARDOWN = '''
import sys, time
import rclpy.node
from coman_valve_ros.nodes import recorder_node
recorder_node.TEARDOWN_TIMEOUT = 1.0
rclpy.node.Node.destroy_node = lambda self: time.sleep(3600)
recorder_node.main(sys.argv[1:])
'''


def test_a_stuck_dds_teardown_does_not_keep_the_recorder_alive(ros, publisher, tmp_path: Path) -> None:
    _, pub = publisher
    proc = subprocess.Popen(
        [sys.executable, '-c', _STUCK_TEARDOWN, '--ros-args', '-p', 'use_sim_time:=false',
         '-p', f'output_dir:={tmp_path}', '-p', 'run_name:=stuck', '-p', 'discovery_period:=0.1'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        wait_subscribed(ros, pub, proc)
        for i in range(20):
            pub.publish(JointState(name=['x'], position=[float(i)]))
            ros.spin_for(0.005)
        ros.spin_for(0.3)
        started = time.monotonic()
    finally:
        out = stop(proc, signal.SIGINT)
    assert proc.returncode == 0, out
    assert time.monotonic() - started < 10.0 and 'DDS teardown did not finish within 1 s' in out, out
    with AnyReader([tmp_path / 'stuck']) as ar:
        assert [ar.deserialize(raw, c.msgtype).position[0] for c, _, raw in ar.messages()] == \
            [float(i) for i in range(20)]
