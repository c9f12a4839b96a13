"""geometry_msgs/TransformStamped for /tf and /tf_static, built in one place (robot_state_node, sim_node's ground
truth, perception_node's valve estimate)."""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from geometry_msgs.msg import TransformStamped

from coman_valve_ros.core.rotations import matrix_to_quaternion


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
