"""robot_state_node: the robot's frames for ROS tools, as robot_state_publisher gives them (RViz, Foxglove, tf2).

From the URDF and /coman/joint_states:

* ``/robot_description`` (std_msgs/String, latched): the URDF text, what RViz' and Foxglove's robot model read;
* ``/tf_static`` (tf2_msgs/TFMessage, latched): every fixed joint (hands, F/T sensors, camera, soles, IMU);
* ``/tf``: every moving joint's ``parent -> child`` transform from the newest joint_states, stamped with its
  stamp, ``publish_rate`` times per second (sim time). A joint missing from joint_states is not published
  (tf2 then reports the gap). Nothing new since the last tick: nothing sent (tf2 refuses repeated stamps).

The frames above ``base`` are the walking layer's (odometry) and the simulator's (``world``, ground truth).
Joint_states are read with a ``LatestMessage`` (no callback per 500 Hz message); the transforms come from the pure
:mod:`coman_valve_ros.robot_state.urdf_tree`.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from coman_valve_ros import names
from coman_valve_ros.model import coman_urdf_path
from coman_valve_ros.nodes.common import LatestMessage, declare_specs, prefer_sim_time, run_node
from coman_valve_ros.nodes.frames import matrix_transform
from coman_valve_ros.nodes.qos import LATCHED, LATEST, TF_LATCHED, TF_STREAM
from coman_valve_ros.params import ParamSpec
from coman_valve_ros.robot_state.urdf_tree import RobotTree, UrdfTreeError

PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec('urdf_path', '', "the robot's URDF; '' = the package's sim/coman.urdf", read_only=True),
    ParamSpec('publish_rate', 50.0, '/tf rate (sim time; at most one per joint_states)', 'Hz', (1.0, 1000.0),
              read_only=True),
)


class RobotStateNode(Node):
    """URDF + joint_states -> /robot_description, /tf_static, /tf (see module doc)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('robot_state_node', **kwargs)
        prefer_sim_time(self)
        values = declare_specs(self, PARAMETERS)
        path = str(values['urdf_path']) or coman_urdf_path()
        try:
            urdf = Path(path).read_text()
            self.tree = RobotTree(urdf)
        except (OSError, UnicodeDecodeError, UrdfTreeError) as exc:
            raise ValueError(f'robot_state_node: cannot use the URDF {path}: {exc}') from exc
        self.create_publisher(String, names.ROBOT_DESCRIPTION, LATCHED).publish(String(data=urdf))
        now = self.get_clock().now().to_msg()
        self._pub_static = self.create_publisher(TFMessage, names.TF_STATIC, TF_LATCHED)
        static = [matrix_transform(p, c, T, now) for p, c, T in self.tree.fixed()]
        self._pub_static.publish(TFMessage(transforms=static))
        self._pub_tf = self.create_publisher(TFMessage, names.TF, TF_STREAM)
        self._joint_states = LatestMessage(self, JointState, names.JOINT_STATES, LATEST)
        self.create_timer(1.0 / float(values['publish_rate']), self._publish_tf)
        self.get_logger().info(f'robot_state_node up: {path}, {len(self.tree.fixed())} fixed and '
                               f'{len(self.tree.movable)} moving joints, root {self.tree.root}')

    def _publish_tf(self) -> None:
        msg = self._joint_states.take()
        if msg is None:
            return
        if len(msg.name) != len(msg.position):
            self.get_logger().error(f'joint_states with {len(msg.name)} names and {len(msg.position)} positions: '
                                    'no /tf from it', throttle_duration_sec=5.0)
            return
        moving = self.tree.moving(dict(zip(msg.name, msg.position)))
        self._pub_tf.publish(TFMessage(transforms=[matrix_transform(p, c, T, msg.header.stamp) for p, c, T in moving]))

    def destroy_node(self) -> None:
        self._joint_states.destroy()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    run_node(RobotStateNode, args)


if __name__ == '__main__':
    main()
