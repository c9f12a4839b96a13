"""robot_state_node over ROS: the URDF latched on /robot_description, the fixed joints latched on /tf_static, the
moving joints on /tf from joint_states (its stamp, only new samples, unmeasured joints left out), bad URDF refused;
and sim_node's world -> base ground truth on /tf."""
from __future__ import annotations

import numpy as np
import pytest
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from coman_valve_ros import names
from coman_valve_ros.core.kinematics import DualArmKinematics
from coman_valve_ros.nodes.qos import LATCHED, TF_LATCHED, TF_STREAM
from coman_valve_ros.nodes.robot_state_node import RobotStateNode
from coman_valve_ros.robot_state.tf_buffer import TfBuffer, transform_matrix


def _node(ros, **params):
    return ros.add(RobotStateNode(context=ros.context, parameter_overrides=[
        Parameter('use_sim_time', value=False), *(Parameter(k, value=v) for k, v in params.items())]))


def test_description_static_and_moving_frames(ros) -> None:
    node = _node(ros, publish_rate=100.0)
    h = ros.make_node('robot_state_bench')
    desc = ros.collect(String, names.ROBOT_DESCRIPTION, LATCHED)
    static = ros.collect(TFMessage, names.TF_STATIC, TF_LATCHED)
    tf = ros.collect(TFMessage, names.TF, TF_STREAM)
    pub = h.create_publisher(JointState, names.JOINT_STATES, 10)
    ros.wait_until(lambda: desc and static and pub.get_subscription_count() > 0, 10.0, 'latched URDF and statics')
    assert desc[-1].data.lstrip().startswith('<') and '<robot' in desc[-1].data
    fixed = {t.child_frame_id: t for t in static[-1].transforms}
    assert {'left_hand', 'right_hand', 'camera', 'left_ft_sensor'} <= set(fixed)
    ros.spin_for(0.3)
    assert not tf                                             # no joint_states yet: nothing on /tf
    q = {j: 0.1 * (k % 5) for k, j in enumerate(node.tree.movable)}
    q.pop('NeckYawj')                                         # not measured: not published
    js = JointState(name=list(q), position=list(q.values()))
    js.header.stamp.sec, js.header.stamp.nanosec = 12, 345_000_000
    pub.publish(js)
    ros.wait_until(lambda: tf, 5.0, '/tf from joint_states')
    ros.spin_for(0.2)
    assert len(tf) == 1                                       # one joint_states: one /tf, not one per tick
    msg = tf[-1]
    assert all((t.header.stamp.sec, t.header.stamp.nanosec) == (12, 345_000_000) for t in msg.transforms)
    children = {t.child_frame_id for t in msg.transforms}
    assert 'neck_yaw_link' not in children and len(children) == len(node.tree.movable) - 1
    # Composed like tf2 would: torso -> left hand equals the control core's forward kinematics.
    buf = TfBuffer()
    for t in static[-1].transforms:
        buf.add(t.header.frame_id, t.child_frame_id, 0.0, transform_matrix(t.transform), static=True)
    for t in msg.transforms:
        buf.add(t.header.frame_id, t.child_frame_id, 12.345, transform_matrix(t.transform))
    kin = DualArmKinematics.from_urdf()
    kin.update(q)
    p, R = kin.hand_pose('left')
    T = buf.lookup(names.FRAME_TORSO, names.FRAME_LEFT_HAND, 12.345)
    np.testing.assert_allclose(T[:3, 3], p, atol=1e-6)
    np.testing.assert_allclose(T[:3, :3], R, atol=1e-6)


def test_a_urdf_that_cannot_be_used_is_refused_by_path(ros, tmp_path) -> None:
    with pytest.raises(ValueError, match='cannot use the URDF .*missing.urdf'):
        _node(ros, urdf_path=str(tmp_path / 'missing.urdf'))
    bad = tmp_path / 'bad.urdf'
    bad.write_text('<robot><joint name="j" type="floating"><parent link="a"/><child link="b"/></joint></robot>')
    with pytest.raises(ValueError, match="type 'floating' is not supported"):
        _node(ros, urdf_path=str(bad))


def test_the_venv_tf2_msgs_is_wire_identical_to_ros2_geometry2() -> None:
    """msg_defs/tf2_msgs stands in for ROS 2's tf2_msgs where the PyPI wheels have none: its TFMessage must have
    upstream's type hash (Jazzy, ros2/geometry2), or /tf would not match RViz', Foxglove's or tf2's readers."""
    import json
    from pathlib import Path

    from coman_valve_ros.recording.msgdefs import ament_prefixes
    path = next(p / 'share' / 'tf2_msgs' / 'msg' / 'TFMessage.json' for p in ament_prefixes()
                if (p / 'share' / 'tf2_msgs' / 'msg' / 'TFMessage.json').is_file())
    description = json.loads(Path(path).read_text())
    hashes = {d['type_name']: d['hash_string'] for d in description['type_hashes']}
    assert hashes['tf2_msgs/msg/TFMessage'] == \
        'RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087'
