"""manipulation_node over ROS without the simulator: a fake robot publishes /clock and joint_states.

Checks the three ports (switch, valve data, command), rejections with reasons on the latched state, ArmTargets
streaming at the control rate, SoftHand commands, stop = compliant hold at the measured pose, the impedance
fault topic, and that the node declares its parameter spec (config/manipulation.yaml = spec = MotionConfig is
test_foundation_parameters.py's check).
"""
from __future__ import annotations

import math
import time
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from coman_valve_msgs.msg import ArmTargets, ManipulationCommand, ManipulationState, SoftHandCommand, ValveData
from coman_valve_ros import names
from coman_valve_ros.core.rotations import matrix_to_quaternion
from coman_valve_ros.nodes.manipulation_node import PARAMETERS, ManipulationNode
from coman_valve_ros.nodes.qos import LATCHED
from coman_valve_ros.simulation.world import DEFAULT_POSTURE

ARM = (*names.ARM_JOINTS['left'], *names.ARM_JOINTS['right'])
# A valve 0.30 m in front of the torso, facing the robot (z = torso -x, x = torso -y, y = torso +z).
VALVE_R = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


class FakeRobot:
    """Clock + arm joint_states + the SoftHand synergies: their effort (the grip) is 40 N while a hand's commanded
    closure is >= 0.6 and ``grips`` (the rim is in the hand), else 0."""

    def __init__(self, ros, grips: bool = True, **params) -> None:
        self.ros = ros
        self.grips = grips
        self.node = ros.add(ManipulationNode(context=ros.context, parameter_overrides=[
            Parameter(k, value=v) for k, v in params.items()]))
        h = ros.make_node('fake_robot')
        self.pub_clock = h.create_publisher(Clock, names.CLOCK, 10)
        self.pub_js = h.create_publisher(JointState, names.JOINT_STATES, 10)
        self.pub_switch = h.create_publisher(String, names.MANIPULATION_SWITCH, 10)
        self.pub_cmd = h.create_publisher(ManipulationCommand, names.MANIPULATION_COMMAND, 10)
        self.pub_valve = h.create_publisher(ValveData, names.VALVE_DATA, 10)
        self.pub_fault = h.create_publisher(String, names.IMPEDANCE_FAULT, LATCHED)
        self.states: list[ManipulationState] = []
        h.create_subscription(ManipulationState, names.MANIPULATION_STATE, self.states.append, LATCHED)
        self.targets = ros.collect(ArmTargets, names.ARM_TARGETS)
        self.hands = ros.collect(SoftHandCommand, names.HANDS_COMMAND)
        self.t = 10.0
        self.q = np.array([DEFAULT_POSTURE[j] for j in ARM])
        ros.wait_until(lambda: self.states and self.pub_js.get_subscription_count() > 0, 10.0, 'node up')

    def advance(self, seconds: float, dt: float = 0.005, clock: bool = True) -> None:
        for _ in range(int(round(seconds / dt))):
            self.t += dt
            c = Clock()
            c.clock.sec, c.clock.nanosec = int(self.t), int(round((self.t % 1) * 1e9))
            if clock:
                self.pub_clock.publish(c)
            closure = (self.hands[-1].left_closure, self.hands[-1].right_closure) if self.hands else (0.0, 0.0)
            grip = [40.0 if self.grips and c >= 0.6 else 0.0 for c in closure]
            js = JointState(name=[*ARM, *names.HAND_SYNERGY_JOINTS.values()],
                            position=[float(v) for v in self.q] + [float(c) for c in closure],
                            effort=[0.0] * len(ARM) + grip)
            js.header.stamp = c.clock
            self.pub_js.publish(js)
            for _ in range(6):
                self.ros.executor.spin_once(timeout_sec=0.001)

    @property
    def state(self) -> ManipulationState:
        return self.states[-1]

    def say(self, topic: str, value, cmd: str | None = None) -> ManipulationState:
        n = len(self.states)
        if topic == 'switch':
            self.pub_switch.publish(String(data=value))
        else:
            self.pub_cmd.publish(ManipulationCommand(command=value, angle=cmd or 0.0))
        self.ros.wait_until(lambda: len(self.states) > n, 5.0, f'answer to {value}')
        return self.state

    def valve(self, confirmed: bool = True, frame: str = names.FRAME_TORSO) -> None:
        msg = ValveData(radius=0.15, confidence=1.0, confirmed=confirmed)
        msg.header.frame_id = frame
        msg.center.position.x, msg.center.position.z = 0.30, 0.0
        o = msg.center.orientation
        o.x, o.y, o.z, o.w = matrix_to_quaternion(VALVE_R)
        self.pub_valve.publish(msg)
        self.advance(0.05)


def test_the_node_declares_its_parameter_spec(ros) -> None:
    """Every spec is declared with its default and type; rclpy refuses a float for the integer max_regrasps,
    a value out of range and a change of the read-only control_rate."""
    node = ros.add(ManipulationNode(context=ros.context))
    for spec in PARAMETERS:
        value = node.get_parameter(spec.name).value
        if isinstance(spec.default, tuple):      # an array parameter comes back as a list
            value = tuple(value)
        assert value == spec.default and type(value) is type(spec.default), spec.name
    assert node._planner.config.max_regrasps == 2 and node._planner.config.adapt_grasp_to_height is True
    for name, value in (('max_regrasps', 2.5), ('max_regrasps', 11), ('clik_gain', float('nan')),
                        ('control_rate', 100.0)):
        assert not node.set_parameters([Parameter(name, value=value)])[0].successful, (name, value)
    assert node.set_parameters([Parameter('max_regrasps', value=3)])[0].successful
    assert node._monitor.config.max_regrasps == 3          # grasp supervision follows at once


def test_ports_rejections_streaming_and_stop(ros) -> None:
    r = FakeRobot(ros)
    assert r.state.state == 'disabled'
    st = r.say('cmd', 'reach')
    assert not st.last_command_accepted and 'start' in st.reason
    assert r.say('switch', 'start').state == 'idle'
    assert 'unknown switch word' in r.say('switch', 'go').reason
    assert 'unknown command' in r.say('cmd', 'dance').reason
    st = r.say('cmd', 'reach')
    assert not st.last_command_accepted and 'valve data' in st.reason
    r.valve(confirmed=False)
    r.valve(frame='camera')
    assert not r.state.valve_data_valid
    r.valve()
    ros.wait_until(lambda: r.state.valve_data_valid, 5.0, 'valve accepted')
    st = r.say('cmd', 'grasp')
    assert not st.last_command_accepted and "not allowed in state 'idle'" in st.reason

    st = r.say('cmd', 'reach', math.pi / 2)
    assert st.last_command_accepted and st.state == 'reaching'
    n0 = len(r.targets)
    r.advance(0.5)
    got = r.targets[n0:]
    assert 60 <= len(got) <= 101                       # <= 200 Hz of sim time over 0.5 s
    assert all(m.phase == 'reach' and m.header.frame_id == 'torso' and len(m.position) == 14 for m in got)
    assert r.hands and 0.0 < r.hands[-1].left_closure < 0.6    # pre-shaped, below the grasp threshold
    st = r.say('cmd', 'grasp')
    assert not st.last_command_accepted and 'busy' in st.reason

    # stop: halts at once, holds the measured pose compliantly
    r.q = r.q + 0.01
    r.advance(0.02)
    assert r.say('switch', 'stop').state == 'disabled'
    n1 = len(r.targets)
    r.advance(0.1)
    held = r.targets[n1:]
    assert held and all(m.phase == 'hold' for m in held)
    np.testing.assert_allclose(held[-1].position, r.q, atol=1e-9)
    np.testing.assert_allclose(held[-1].velocity, 0.0)
    assert not r.say('cmd', 'reach').last_command_accepted
    assert r.say('switch', 'start').state == 'idle'    # the abandoned reach resumes where it was commanded


def test_control_ticks_follow_joint_states_stamps_without_clock(ros) -> None:
    """The control loop is ticked by joint_states, not by a /clock timer: with joint_states at 1 kHz and no
    /clock at all, a 250 Hz control rate gives one ArmTargets every 4th joint_states, stamped with it."""
    r = FakeRobot(ros, control_rate=250.0)
    r.say('switch', 'start')
    r.valve()
    ros.wait_until(lambda: r.state.valve_data_valid, 5.0, 'valve accepted')
    assert r.say('cmd', 'reach', math.pi / 2).state == 'reaching'
    r.advance(0.01, dt=0.001, clock=False)
    n0 = len(r.targets)
    r.advance(0.2, dt=0.001, clock=False)
    ros.spin_for(0.1)
    stamps = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in r.targets[n0:]])
    assert 45 <= stamps.size <= 51, stamps.size
    np.testing.assert_allclose(np.diff(stamps), 0.004, atol=1e-6)   # every 4th tick, none skipped or doubled
    assert np.all(np.abs(stamps * 1000.0 - np.round(stamps * 1000.0)) < 1e-6)  # = joint_states stamps (1 ms grid)


def test_rotate_angle_parameters_at_run_time(ros) -> None:
    r = FakeRobot(ros)
    node = r.node
    assert node.set_parameters([Parameter('default_rotate_angle', value=1.0)])[0].successful
    assert node._sm.rotate_angle == 1.0                # it re-defines the angle of a 'rotate' with angle 0
    assert node.set_parameters([Parameter('max_rotate_angle', value=0.5)])[0].successful
    res = node.set_parameters([Parameter('default_rotate_angle', value=0.9)])[0]
    assert not res.successful and 'max_rotate_angle' in res.reason and node._sm.rotate_angle == 1.0
    r.say('switch', 'start')
    r.valve()
    ros.wait_until(lambda: r.state.valve_data_valid, 5.0, 'valve accepted')
    st = r.say('cmd', 'reach')                          # angle 0 = 1.0 rad, above the lowered bound
    assert not st.last_command_accepted and 'exceeds the limit' in st.reason, st.reason
    # valid alone, not together: a CLIK gain whose correction per tick overshoots at this control rate
    res = node.set_parameters([Parameter('clik_gain', value=250.0)])[0]          # x 5 ms = 1.25
    assert not res.successful and 'must be < 1' in res.reason
    assert node.set_parameters([Parameter('clik_gain', value=150.0)])[0].successful
    # the default angle cannot change under a running motion (it would re-define what that motion turns)
    assert node.set_parameters([Parameter('max_rotate_angle', value=3.0)])[0].successful
    assert r.say('cmd', 'reach', 0.8).state == 'reaching'
    res = node.set_parameters([Parameter('default_rotate_angle', value=1.2)])[0]
    assert not res.successful and 'while a motion runs' in res.reason and node._sm.rotate_angle == 0.8


@pytest.mark.parametrize('jump', [-2.0, 1.7e9])
def test_time_going_back_or_far_ahead_mid_motion_stops_it_and_holds(ros, jump: float) -> None:
    """A sim reset or a bag loop sends time back while a Reach runs: its clock is on the old timeline (it would
    replay from its start), so it stops with the reason and the arms hold where they are measured. Far ahead
    (wall-clock stamps) it jumped to its end, whose set-point became the hold."""
    r = FakeRobot(ros)
    r.say('switch', 'start')
    r.valve()
    ros.wait_until(lambda: r.state.valve_data_valid, 5.0, 'valve accepted')
    assert r.say('cmd', 'reach', math.pi / 2).state == 'reaching'
    r.advance(0.3)
    n = len(r.states)
    r.t += jump
    r.advance(0.1)
    ros.wait_until(lambda: len(r.states) > n, 5.0, 'state after the jump')
    expect = 'time went back' if jump < 0 else 'ahead'
    assert r.state.state != 'reaching' and expect in r.state.reason, r.state
    n1 = len(r.targets)
    r.advance(0.05)
    held = r.targets[n1:]
    assert held and all(m.phase == 'hold' for m in held)
    np.testing.assert_allclose(held[-1].position, r.q, atol=1e-9)


def test_impedance_fault_enters_fault_and_start_acknowledges(ros) -> None:
    r = FakeRobot(ros)
    r.say('switch', 'start')
    r.valve()
    r.say('cmd', 'reach')
    r.advance(0.2)
    r.pub_fault.publish(String(data='wrist force 41.0 N along left hand y exceeds 30.0 N'))
    ros.wait_until(lambda: r.state.state == 'fault', 5.0, 'fault state')
    assert 'wrist force' in r.state.reason
    n = len(r.targets)
    r.advance(0.05)
    assert all(m.phase == 'hold' for m in r.targets[n:])
    st = r.say('cmd', 'reach')
    assert not st.last_command_accepted and 'fault' in st.reason
    assert r.say('switch', 'start').state == 'idle'


def test_valve_data_ignored_in_contact_and_angle_bounds(ros) -> None:
    r = FakeRobot(ros, reach_min_duration=0.2, reach_speed=1.0, reach_standoff=0.0, approach_duration=0.2,
                  close_duration=0.1, grasp_settle=0.0)
    r.say('switch', 'start')
    r.valve()
    st = r.say('cmd', 'reach', 10.0)
    assert not st.last_command_accepted and 'exceeds' in st.reason
    r.say('cmd', 'reach')
    ros.wait_until(lambda: (r.advance(0.1) or True) and r.state.state == 'reached', 20.0, 'reached')
    r.say('cmd', 'grasp')
    ros.wait_until(lambda: (r.advance(0.1) or True) and r.state.state == 'grasped', 20.0, 'grasped')
    assert r.hands[-1].left_closure == 1.0 and r.hands[-1].right_closure == 1.0
    before = r.state.valve.center.position.x
    msg = ValveData(radius=0.15, confidence=1.0, confirmed=True)
    msg.header.frame_id = 'torso'
    msg.center.position.x = 0.5
    msg.center.orientation.w = 1.0
    r.pub_valve.publish(msg)
    r.advance(0.05)
    assert r.state.valve.center.position.x == before     # in contact: the estimate in use is kept


def test_a_grasp_whose_hands_hold_nothing_is_retried_then_refused(ros) -> None:
    """Both SoftHands closed on air (no grip): the Grasp is not 'grasped'; it re-grasps along the rim
    max_regrasps times, then ends back in 'reached' with the reason."""
    r = FakeRobot(ros, grips=False, reach_min_duration=0.2, reach_speed=1.0, reach_standoff=0.0,
                  approach_duration=0.2, close_duration=0.1, grasp_settle=0.0, max_regrasps=1)
    r.say('switch', 'start')
    r.valve()
    r.say('cmd', 'reach')
    r.ros.wait_until(lambda: (r.advance(0.1) or True) and r.state.state == 'reached', 20.0, 'reached')
    r.say('cmd', 'grasp')
    seen = set()
    r.ros.wait_until(lambda: (r.advance(0.1) or True) and (seen.add(r.state.state) or True)
                     and r.state.state == 'reached', 30.0, 'grasp refused')
    assert 'grasped' not in seen
    assert 'grip below' in r.state.reason and 'after 1 re-grasps' in r.state.reason, r.state.reason


def test_a_long_planning_pause_is_not_a_time_jump_and_the_motion_starts_from_its_beginning(ros) -> None:
    """Planning a Reach holds the node's executor (spoke-clear grasp search: seconds on a loaded machine) while
    the sim goes on: the next joint_states is seconds ahead of the one the plan started from. That is a pause of
    this node (the wall time explains it), not another timeline: the Reach is accepted and starts from its
    beginning at the next tick, instead of being refused as a time jump (or leaping to its end)."""
    r = FakeRobot(ros)
    r.say('switch', 'start')
    r.valve()
    ros.wait_until(lambda: r.state.valve_data_valid, 5.0, 'valve accepted')
    node = r.node
    plan = node._planner.plan

    def slow_plan(*args, **kwargs):
        out = plan(*args, **kwargs)
        time.sleep(0.15)                   # the planning's wall time, while the robot ran on
        r.t += 1.5
        js = JointState(name=[*ARM, *names.HAND_SYNERGY_JOINTS.values()],
                        position=[float(v) for v in r.q] + [0.0, 0.0], effort=[0.0] * (len(ARM) + 2))
        js.header.stamp.sec, js.header.stamp.nanosec = int(r.t), int(round((r.t % 1) * 1e9))
        r.pub_js.publish(js)
        return out

    node._planner.plan = slow_plan
    n0 = len(r.targets)
    st = r.say('cmd', 'reach', math.pi / 2)
    assert st.last_command_accepted and st.state == 'reaching', st
    r.advance(0.3)
    assert r.state.state == 'reaching' and r.state.last_command_accepted, r.state
    got = r.targets[n0:]
    assert got and all(m.phase == 'reach' for m in got)
    # from its beginning: the first set-points are where the arms are (a quintic starts at rest)
    np.testing.assert_allclose(got[0].position, r.q, atol=2e-3)
