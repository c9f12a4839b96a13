"""A test rig in one process: sim_node (lockstep) + impedance_planner_node + manipulation_node in front of the valve.

The robot is placed in front of the valve with ResetWorld. The VALVE DATA IS PUBLISHED BY THE TEST from the
simulator's ground truth, transformed into the torso frame (perception is tested elsewhere; here it would only
cost time). The acceptance measure is the ground-truth valve angle, which no robot node reads. Used by
test_manipulation_integration (commands on the topics) and test_console_browser (commands from the web page).
"""
from __future__ import annotations

import numpy as np
from coman_valve_msgs.msg import ManipulationCommand, ManipulationState, ValveData, ValveGroundTruth
from coman_valve_msgs.srv import ResetWorld
from rclpy.parameter import Parameter
from std_msgs.msg import String

from coman_valve_ros import names
from coman_valve_ros.core.rotations import matrix_to_quaternion, quaternion_to_matrix
from coman_valve_ros.nodes.impedance_planner_node import ImpedancePlannerNode
from coman_valve_ros.nodes.manipulation_node import LATCHED, ManipulationNode
from coman_valve_ros.nodes.sim_node import SimNode

VALVE_X, VALVE_Z = 1.0, 0.69           # valve hub in world [m] (torso height ~0.683 m)
ROBOT_X = VALVE_X - 0.30 - 0.0203      # base x so that the hub is 0.30 m in front of the torso
FRICTION = 1.0                         # [Nm]
SIM_TIME_BUDGET = 120.0                # [s wall] per phase


def _pose_matrix(p) -> tuple[np.ndarray, np.ndarray]:
    return (np.array([p.position.x, p.position.y, p.position.z]),
            quaternion_to_matrix(p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w))


class Rig:
    """The three nodes + a test helper that publishes ground-truth valve data and commands."""

    def __init__(self, ros, friction: float = FRICTION) -> None:
        self.ros = ros
        self.sim = ros.add(SimNode(context=ros.context, parameter_overrides=[
            Parameter('clock_mode', value='lockstep'), Parameter('camera_enabled', value=False),
            Parameter('ground_truth_rate', value=20.0)]))
        helper = ros.make_node('rig_helper')
        cli = helper.create_client(ResetWorld, names.SIM_RESET)
        req = ResetWorld.Request()
        req.valve_pose.position.x, req.valve_pose.position.z = VALVE_X, VALVE_Z
        req.valve_pose.orientation.w = 1.0          # identity: the valve faces the robot start
        req.friction_torque = float(friction)
        req.spring_stiffness = req.viscous_damping = -1.0
        req.robot_start.x = ROBOT_X
        res = ros.call_service(cli, req, 20.0)
        assert res.success, res.message
        self.planner = ros.add(ImpedancePlannerNode(context=ros.context))
        # Default parameters: the first Grasp (arc centred on 3/9 o'clock) puts the right hand 15 deg from the
        # default wheel's 330 deg spoke; the approach feels it and re-grasps 15 deg further along the rim.
        self.manip = ros.add(ManipulationNode(context=ros.context))
        self.states: list[ManipulationState] = []
        helper.create_subscription(ManipulationState, names.MANIPULATION_STATE, self.states.append, LATCHED)
        self.gt: list[ValveGroundTruth] = ros.collect(ValveGroundTruth, names.GROUND_TRUTH_VALVE)
        self.pub_switch = helper.create_publisher(String, names.MANIPULATION_SWITCH, LATCHED)
        self.pub_cmd = helper.create_publisher(ManipulationCommand, names.MANIPULATION_COMMAND, 10)
        self.pub_valve = helper.create_publisher(ValveData, names.VALVE_DATA, 10)
        ros.wait_until(lambda: self.gt and self.states, 30.0, 'ground truth and manipulation state')
        # Let the freshly reset robot settle (the simulator's own hold) before the module takes over.
        t0 = self.sim.world.time
        ros.wait_until(lambda: self.sim.world.time > t0 + 0.5, 30.0, 'robot settled')

    @property
    def state(self) -> ManipulationState:
        return self.states[-1]

    def angle(self) -> float:
        return self.gt[-1].angle

    def publish_valve_from_ground_truth(self, msg: ValveData | None = None) -> None:
        """Publish TEST-SIDE valve data: ``msg`` (from :meth:`valve_from_ground_truth`) or a new one."""
        self.pub_valve.publish(msg if msg is not None else self.valve_from_ground_truth())

    def valve_from_ground_truth(self) -> ValveData:
        """TEST-SIDE valve data: ground-truth hub pose expressed in torso (torso pose from the sim). Reads the
        simulator: call it only while no other thread spins the sim."""
        g = self.gt[-1]
        pv, Rv = _pose_matrix(g.pose)
        pt, Rt = self.sim.world.link_pose(names.FRAME_TORSO)
        c, R = Rt.T @ (pv - pt), Rt.T @ Rv
        msg = ValveData()
        msg.header.frame_id = names.FRAME_TORSO
        msg.header.stamp = g.header.stamp
        msg.center.position.x, msg.center.position.y, msg.center.position.z = (float(v) for v in c)
        o = msg.center.orientation
        o.x, o.y, o.z, o.w = matrix_to_quaternion(R)
        msg.radius, msg.confidence, msg.confirmed, msg.detections = g.radius, 1.0, True, 10
        return msg

    def switch(self, word: str) -> None:
        self.pub_switch.publish(String(data=word))
        self.ros.wait_until(lambda: self.state.last_command == word, 10.0, f'switch {word}')

    def command(self, cmd: str, angle: float = 0.0) -> ManipulationState:
        n = len(self.states)
        self.pub_cmd.publish(ManipulationCommand(command=cmd, angle=angle))
        self.ros.wait_until(lambda: len(self.states) > n and self.states[-1].last_command == cmd, 20.0,
                            f'answer to {cmd}')
        return self.state

    def run(self, cmd: str, done: str, angle: float = 0.0) -> None:
        st = self.command(cmd, angle)
        assert st.last_command_accepted, st.reason
        self.ros.wait_until(lambda: self.state.state in (done, 'fault'), SIM_TIME_BUDGET, f'{cmd} -> {done}')
        assert self.state.state == done, self.state.reason
