"""recorder_node in-process: discovery (also of late topics), include/exclude, rate limits, QoS, and a
round trip of a known session read back with the mcap reader and with rosbags."""
from __future__ import annotations

import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader

from coman_valve_msgs.msg import ImpedanceState, ManipulationState, ValveGroundTruth
from coman_valve_ros import names
from coman_valve_ros.nodes.recorder_node import RecorderNode
from coman_valve_ros.recording import MessageDefinitionSource
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import String

LATE = '/coman/late/topic'


def recorder(ros, tmp_path: Path, **params) -> RecorderNode:
    values = dict(use_sim_time=False, output_dir=str(tmp_path), run_name='run', discovery_period=0.1,
                  flush_period=0.5, exclude=['/coman/sim/**'], rate_limits=['/coman/camera/**=5.0'])
    values.update(params)
    return ros.add(RecorderNode(context=ros.context, parameter_overrides=[
        Parameter(k, value=v) for k, v in values.items()]))


def test_round_trip_of_a_known_session(ros, tmp_path: Path) -> None:
    pub_node = ros.make_node('publishers')
    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    state_pub = pub_node.create_publisher(ManipulationState, names.MANIPULATION_STATE, latched)
    state_pub.publish(ManipulationState(state='idle', cycles=3))  # before the recorder exists
    js_pub = pub_node.create_publisher(JointState, names.JOINT_STATES, 10)
    wr_pub = pub_node.create_publisher(WrenchStamped, names.WRIST_WRENCH['left'],
                                       QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    imp_pub = pub_node.create_publisher(ImpedanceState, names.IMPEDANCE_STATE, 10)
    img_pub = pub_node.create_publisher(Image, names.CAMERA_COLOR, 10)
    gt_pub = pub_node.create_publisher(ValveGroundTruth, names.GROUND_TRUTH_VALVE, 10)  # excluded
    hidden_pub = pub_node.create_publisher(String, '/coman/walk/_action/status_x', 10)  # hidden: skipped

    rec = recorder(ros, tmp_path)
    expected = {names.MANIPULATION_STATE, names.JOINT_STATES, names.WRIST_WRENCH['left'],
                names.IMPEDANCE_STATE, names.CAMERA_COLOR}
    ros.wait_until(lambda: expected <= set(rec.topics), 10.0, 'recorder subscribed to all topics')
    late_pub = pub_node.create_publisher(String, LATE, 10)  # appears after recording started
    ros.wait_until(lambda: LATE in rec.topics, 10.0, 'late topic picked up')
    ros.spin_for(0.3)  # let the new subscriptions match their publishers

    t_start = time.time_ns()
    for i in range(40):
        js_pub.publish(JointState(name=['LShSag'], position=[0.01 * i]))
        if i % 2 == 0:
            wr_pub.publish(WrenchStamped())
            imp_pub.publish(ImpedanceState(phase='rotate', e_x=0.001 * i, k_x_d=200.0 + i))
        if i % 4 == 0:
            gt_pub.publish(ValveGroundTruth(angle=0.1 * i))
        late_pub.publish(String(data=f'late {i}'))
        hidden_pub.publish(String(data='hidden'))
        ros.spin_for(0.02)
    for _ in range(10):  # 10 Hz camera for 1 s, rate-limited to 5 Hz
        img_pub.publish(Image(height=2, width=2, encoding='rgb8', step=6, data=bytes(range(12))))
        ros.spin_for(0.1)
    want = {names.JOINT_STATES: 40, names.IMPEDANCE_STATE: 20, LATE: 40, names.MANIPULATION_STATE: 1}
    ros.wait_until(lambda: all(rec.recorder.counts.get(t, 0) >= n for t, n in want.items()), 10.0,
                   f'recorded counts {want}')
    t_end = time.time_ns()
    # A best-effort publisher joining the reliable /coman/joint_states cannot be matched: warned.
    pub_node.create_publisher(JointState, names.JOINT_STATES,
                              QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    ros.wait_until(lambda: names.JOINT_STATES in rec.qos_mismatches, 5.0, 'QoS mismatch warning')
    assert names.IMPEDANCE_STATE not in rec.qos_mismatches
    rec.close()
    counts = rec.recorder.counts
    assert {t: counts[t] for t in want} == want
    assert 18 <= counts[names.WRIST_WRENCH['left']] <= 20  # best effort: localhost rarely drops
    assert 4 <= counts[names.CAMERA_COLOR] <= 6, counts  # 10 Hz -> 5 Hz
    assert names.GROUND_TRUTH_VALVE not in counts and '/rosout' not in counts
    assert not any('_action' in t for t in counts)

    bag = tmp_path / 'run'
    mcap_file = bag / 'run_0.mcap'
    with open(mcap_file, 'rb') as f:
        summary = make_reader(f).get_summary()
    defs = MessageDefinitionSource()
    for schema in summary.schemas.values():
        assert schema.encoding == 'ros2msg' and schema.data.decode() == defs.full_text(schema.name)
    decoded = list(read_ros2_messages(str(mcap_file)))
    js = [d for d in decoded if d.channel.topic == names.JOINT_STATES]
    assert [round(d.ros_msg.position[0], 6) for d in js] == [round(0.01 * i, 6) for i in range(40)]
    assert all(t_start - 1e9 < d.log_time_ns < t_end for d in js)
    assert all(a.log_time_ns <= b.log_time_ns for a, b in zip(js, js[1:]))
    late = [d.ros_msg.data for d in decoded if d.channel.topic == LATE]
    assert late == [f'late {i}' for i in range(40)]

    with AnyReader([bag]) as ar:
        assert {c.topic: c.msgcount for c in ar.connections} == counts
        msgs = [(c.topic, ar.deserialize(raw, c.msgtype)) for c, _, raw in ar.messages()]
        qos = {c.topic: c.ext.offered_qos_profiles[0] for c in ar.connections}
    assert len(msgs) == sum(counts.values())
    state = [m for t, m in msgs if t == names.MANIPULATION_STATE]
    assert state[0].state == 'idle' and state[0].cycles == 3
    imp = [m for t, m in msgs if t == names.IMPEDANCE_STATE]
    assert [m.k_x_d for m in imp] == [200.0 + i for i in range(0, 40, 2)]
    assert qos[names.MANIPULATION_STATE].durability.name == 'TRANSIENT_LOCAL'
    assert qos[names.WRIST_WRENCH['left']].reliability.name == 'BEST_EFFORT'


def test_bad_parameters_are_refused(ros, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match='compression'):
        recorder(ros, tmp_path, compression='gzip')
    rec = recorder(ros, tmp_path / 'ok')
    result = rec.set_parameters([Parameter('include', value=['no_slash/**'])])[0]
    assert not result.successful and 'absolute' in result.reason
    assert rec.set_parameters([Parameter('rate_limits', value=['/coman/imu:50'])])[0].successful
    pub = ros.make_node('p').create_publisher(JointState, names.JOINT_STATES, 10)
    ros.wait_until(lambda: names.JOINT_STATES in rec.topics, 10.0, 'subscription')
    rec._fail('simulated disk error')  # what an OSError in write/flush triggers
    assert rec.failure and rec.topics == [] and pub.get_subscription_count() == 0
    rec.discover()
    assert rec.topics == []  # no resubscription after a failure
    assert rec.close().counts == {names.JOINT_STATES: 0}
    assert (tmp_path / 'ok' / 'run' / 'metadata.yaml').is_file()


def test_config_yaml_matches_declared_defaults(ros, tmp_path: Path) -> None:
    import yaml

    config = yaml.safe_load((Path(__file__).parents[1] / 'config' / 'recorder.yaml').read_text())
    params = config['recorder_node']['ros__parameters']
    rec = ros.add(RecorderNode(context=ros.context, parameter_overrides=[
        Parameter('output_dir', value=str(tmp_path))]))
    for name, value in params.items():
        if name != 'output_dir':
            assert rec.get_parameter(name).value == value, name
    assert rec.recorder.path.parent == tmp_path and rec.recorder.path.name.startswith('run_')
    rec.close()
