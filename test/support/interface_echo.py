"""Child process of test_interfaces_roundtrip: echoes every coman_valve_msgs interface back.

Messages on /roundtrip/<Type>/in are republished on /roundtrip/<Type>/out; services answer with the request
rendered into `message`; the ApproachValve action returns a result derived from the goal. It exits when its
parent closes stdin (so it cannot outlive the test).
"""
from __future__ import annotations

import sys
import threading

import rclpy
from rclpy.action import ActionServer
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

import coman_valve_msgs.action as actions
import coman_valve_msgs.msg as msgs
import coman_valve_msgs.srv as srvs

QOS_DEPTH = 50


def message_types() -> list[type]:
    return [getattr(msgs, n) for n in sorted(dir(msgs)) if not n.startswith('_')
            and hasattr(getattr(msgs, n), 'get_fields_and_field_types')]


class InterfaceEcho(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__('interface_echo', **kwargs)
        self._pubs = []
        for msg_type in message_types():
            name = msg_type.__name__
            pub = self.create_publisher(msg_type, f'/roundtrip/{name}/out', QOS_DEPTH)
            self.create_subscription(msg_type, f'/roundtrip/{name}/in', pub.publish, QOS_DEPTH)
            self._pubs.append(pub)
        self.create_service(srvs.ResetWorld, '/roundtrip/reset', self._reset)
        self.create_service(srvs.SetValveDynamics, '/roundtrip/set_valve_dynamics', self._dynamics)
        self._action = ActionServer(self, actions.ApproachValve, '/roundtrip/approach', self._approach)
        print('READY', flush=True)

    def _reset(self, request, response):
        response.success = True
        response.message = repr(request)
        return response

    def _dynamics(self, request, response):
        response.success = request.friction_torque > 0.0
        response.message = repr(request)
        return response

    def _approach(self, goal_handle):
        feedback = actions.ApproachValve.Feedback(phase='planning', distance_to_stance=goal_handle.request.timeout)
        goal_handle.publish_feedback(feedback)
        goal_handle.succeed()
        return actions.ApproachValve.Result(success=True, message=repr(goal_handle.request),
                                            stance_error_heading=goal_handle.request.rotation_angle,
                                            iterations=7)


def main(args=None) -> None:
    rclpy.init(args=args)
    node = InterfaceEcho()
    # Parent closed our stdin: the test is over.
    threading.Thread(target=lambda: (sys.stdin.read(), rclpy.try_shutdown()), daemon=True).start()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
