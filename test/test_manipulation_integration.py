"""End to end in one process: sim_node (lockstep) + impedance_planner_node + manipulation_node turn the valve.

The robot is placed in front of the valve with ResetWorld. The VALVE DATA IS PUBLISHED BY THIS TEST from the
simulator's ground truth, transformed into the torso frame (perception is tested elsewhere; here it would only
cost time). The acceptance measure is the ground-truth valve angle, which no robot node reads.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import String

from coman_valve_msgs.msg import ManipulationCommand, ManipulationState, ValveData, ValveGroundTruth
from coman_valve_msgs.srv import ResetWorld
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

    def __init__(self, ros) -> None:
        self.ros = ros
        self.sim = ros.add(SimNode(context=ros.context, parameter_overrides=[
            Parameter('clock_mode', value='lockstep'), Parameter('camera_enabled', value=False),
            Parameter('ground_truth_rate', value=20.0)]))
        helper = ros.make_node('rig_helper')
        cli = helper.create_client(ResetWorld, names.SIM_RESET)
        req = ResetWorld.Request()
        req.valve_pose.position.x, req.valve_pose.position.z = VALVE_X, VALVE_Z
        req.valve_pose.orientation.w = 1.0          # identity: the valve faces the robot start
        req.friction_torque = FRICTION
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

    def publish_valve_from_ground_truth(self) -> None:
        """TEST-SIDE valve data: ground-truth hub pose expressed in torso (torso pose from the sim)."""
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
        self.pub_valve.publish(msg)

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


def test_turns_valve_90_deg_rejects_wrong_commands_and_stop_halts_rotate(ros):
    rig = Rig(ros)
    assert rig.state.state == 'disabled' and not rig.state.enabled
    st = rig.command('reach')
    assert not st.last_command_accepted and 'start' in st.reason
    rig.switch('start')
    assert rig.state.state == 'idle'
    st = rig.command('reach')
    assert not st.last_command_accepted and 'valve data' in st.reason
    rig.publish_valve_from_ground_truth()
    ros.wait_until(lambda: rig.state.valve_data_valid, 10.0, 'valve data accepted')
    st = rig.command('rotate')
    assert not st.last_command_accepted and "not allowed in state 'idle'" in st.reason

    a0 = rig.angle()
    assert rig.state.grasp_poses == []                       # none planned yet
    rig.run('reach', 'reached', angle=math.pi / 2)
    # The planned grasp points (markers_node draws them) lie on the rim: left, then right.
    v = rig.state.valve
    c = np.array([v.center.position.x, v.center.position.y, v.center.position.z])
    pts = [np.array([p.position.x, p.position.y, p.position.z]) for p in rig.state.grasp_poses]
    assert len(pts) == 2 and pts[0][1] > pts[1][1]
    assert all(abs(np.linalg.norm(p - c) - v.radius) < 0.01 for p in pts)
    st = rig.command('release')
    assert not st.last_command_accepted and 'release' in st.reason
    rig.run('grasp', 'grasped')
    # In contact: valve data is ignored (the state keeps the estimate the grasp started with).
    rig.publish_valve_from_ground_truth()
    rig.run('rotate', 'rotated', angle=math.pi / 2)
    rig.run('release', 'released')
    rig.run('disengage', 'disengaged')
    turned = math.degrees(rig.angle() - a0)
    print(f'valve turned {turned:.1f} deg (commanded 90)')
    assert abs(turned - 90.0) <= 5.0, turned
    assert rig.state.cycles == 1
    assert rig.state.angle_turned == pytest.approx(math.pi / 2)

    # Fig. 6: the next cycle starts with a new reach; stop during its rotate halts the valve. This one turns
    # back (-90 deg): with the spokes now at 180/300/60 deg, grasp points 30 deg past 3/9 o'clock stay clear
    # of them, and the arc is the first one's mirror image (reachable).
    rig.manip.set_parameters([Parameter('arc_centering', value=1.0 / 3.0)])
    rig.publish_valve_from_ground_truth()
    ros.wait_until(lambda: rig.state.valve_data_valid, 5.0, 'valve data')
    rig.run('reach', 'reached', angle=-math.pi / 2)
    rig.run('grasp', 'grasped')
    st = rig.command('rotate', -math.pi / 2)
    assert st.last_command_accepted, st.reason
    ros.wait_until(lambda: rig.state.rotate_progress < -math.radians(20.0), SIM_TIME_BUDGET, 'rotate under way')
    rig.switch('stop')
    assert rig.state.state == 'disabled' and rig.state.last_command_accepted
    a_stop = rig.angle()

    def sim_t() -> float:
        stamp = rig.gt[-1].header.stamp
        return stamp.sec + stamp.nanosec * 1e-9

    t_stop = sim_t()
    # "Halts": the compliant hold brakes the wheel within a second and then it stays at rest.
    # (The braking overshoot varies with the tick at which the stop lands: 2.6-3.4 deg measured.)
    ros.wait_until(lambda: sim_t() >= t_stop + 1.0, 60.0, '1 s of sim after stop')
    a_braked = rig.angle()
    ros.wait_until(lambda: sim_t() >= t_stop + 2.0, 60.0, '2 s of sim after stop')
    print(f'after stop the valve moved {math.degrees(rig.angle() - a_stop):.2f} deg '
          f'({math.degrees(rig.angle() - a_braked):.3f} deg after the first 1 s); it had turned '
          f'{math.degrees(a_stop - a0) - 90.0:.1f} deg of the -90')
    assert abs(math.degrees(rig.angle() - a_braked)) < 0.3, 'valve kept turning after stop'
    assert abs(math.degrees(rig.angle() - a_stop)) < 5.0, 'stop did not brake the valve'
    turned_back = 90.0 - math.degrees(rig.angle() - a0)         # of the -90 deg Rotate the stop cut short [deg]
    assert turned_back < 80.0, f'the stop did not cut the -90 deg Rotate short ({turned_back:.1f} deg turned back)'
    st = rig.command('rotate')
    assert not st.last_command_accepted and 'disabled' in st.reason
