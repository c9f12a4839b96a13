"""geometry_msgs/TransformStamped for /tf and /tf_static, built in one place (robot_state_node, sim_node's ground
truth, the valve estimate of perception_node and walking_node); geometry_msgs/Pose <-> 4x4 matrices."""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from geometry_msgs.msg import Pose, TransformStamped
from tf2_msgs.msg import TFMessage

from coman_valve_ros import names
from coman_valve_ros.core.rotations import matrix_to_quaternion, quaternion_to_matrix


def pose_transform(parent: str, child: str, position: Sequence[float], quaternion: Sequence[float],
                   stamp: Any) -> TransformStamped:
    """``parent -> child``: the child frame at ``position`` [m] with orientation ``quaternion`` (x, y, z, w) in the
    parent frame, stamped ``stamp`` (builtin_interfaces/Time)."""
    msg = TransformStamped()
    msg.header.stamp, msg.header.frame_id, msg.child_frame_id = stamp, parent, child
    tr, rot = msg.transform.translation, msg.transform.rotation
    tr.x, tr.y, tr.z = (float(v) for v in position)
    rot.x, rot.y, rot.z, rot.w = (float(v) for v in quaternion)
    return msg


def matrix_transform(parent: str, child: str, T: np.ndarray, stamp: Any) -> TransformStamped:
    """``parent -> child`` = ``T`` [4, 4] ([m]), stamped ``stamp``."""
    return pose_transform(parent, child, T[:3, 3], matrix_to_quaternion(T[:3, :3]), stamp)


def valve_estimate_tf(data: Any) -> TFMessage:
    """``torso -> valve_estimate`` of a coman_valve_msgs/ValveData (its ``center``, stamped with its stamp)."""
    p, o = data.center.position, data.center.orientation
    return TFMessage(transforms=[pose_transform(names.FRAME_TORSO, names.FRAME_VALVE_ESTIMATE, (p.x, p.y, p.z),
                                                (o.x, o.y, o.z, o.w), data.header.stamp)])


def pose_matrix(pose: Any) -> np.ndarray:
    """A geometry_msgs/Pose as ``[4, 4]`` ([m])."""
    T = np.eye(4)
    o, p = pose.orientation, pose.position
    T[:3, :3] = quaternion_to_matrix(o.x, o.y, o.z, o.w)
    T[:3, 3] = (p.x, p.y, p.z)
    return T


def pose_msg(T: np.ndarray) -> Pose:
    """A ``[4, 4]`` ([m]) as geometry_msgs/Pose."""
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in T[:3, 3])
    q = pose.orientation
    q.x, q.y, q.z, q.w = matrix_to_quaternion(T[:3, :3])
    return pose
