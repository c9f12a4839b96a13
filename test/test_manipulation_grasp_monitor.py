"""Grasp supervision, the node's input readers, its ArmTargets writer and its parameter rules (pure, no ROS)."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from coman_valve_ros import names
from coman_valve_ros.manipulation.grasp_monitor import CONTACT_TICKS, GraspMonitor
from coman_valve_ros.manipulation.inputs import ArmJointReader, ControlClock, valve_from_data
from coman_valve_ros.manipulation.motion import ARM_JOINT_NAMES, MotionConfig
from coman_valve_ros.interfaces import ArmPhase
from coman_valve_ros.manipulation.parameters import PARAMETERS, clik_gain_problem, parameter_problem
from coman_valve_ros.manipulation.targets import ArmTargetsWriter
from coman_valve_ros.params import by_name
from coman_valve_ros.transport import cdr


def _wrenches(left_y: float = 0.0, right_z: float = 0.0, left_x: float = 0.0) -> np.ndarray:
    w = np.zeros((2, 6))
    w[0, 0], w[0, 1], w[1, 2] = left_x, left_y, right_z
    return w


def test_contact_needs_three_ticks_in_a_row_above_the_force_along_y_or_z() -> None:
    mon = GraspMonitor(MotionConfig(approach_contact_force=6.0), 1.0)
    assert mon.approach_blocked(None) == ''                 # both wrenches not measured yet
    assert mon.approach_blocked(_wrenches(left_y=2.0)) == ''    # the first sample is the reference
    assert mon.approach_blocked(_wrenches(left_y=2.0, left_x=50.0)) == ''    # x (the approach axis) ignored
    for _ in range(CONTACT_TICKS - 1):
        assert mon.approach_blocked(_wrenches(left_y=9.0)) == ''
    assert mon.approach_blocked(_wrenches(left_y=2.0)) == ''    # one tick below: the count restarts
    for _ in range(CONTACT_TICKS - 1):
        assert mon.approach_blocked(_wrenches(right_z=-7.0)) == ''
    assert mon.approach_blocked(_wrenches(right_z=-7.0)) == '7.0 N along right hand z before the rim'
    rg = mon.next_regrasp('7.0 N along right hand z before the rim', felt=True)
    assert rg.attempt == 1 and not rg.refused and rg.contact is not None and rg.contact.arm == 'right'
    np.testing.assert_allclose(rg.contact.delta, [0, 0, -7.0, 0, 0, 0])
    assert mon.approach_blocked(_wrenches(right_z=-7.0)) == ''  # re-grasp: a new reference


def test_regrasps_are_counted_up_to_max_regrasps_then_refused_with_the_reason() -> None:
    mon = GraspMonitor(MotionConfig(max_regrasps=2), 1.0)
    assert [mon.next_regrasp('x', felt=False).refused for _ in range(2)] == ['', '']
    rg = mon.next_regrasp('grip below 1.0 N (left 0.0 N)', felt=False)
    assert rg.refused == 'grasp not holding (grip below 1.0 N (left 0.0 N)) after 2 re-grasps'
    assert rg.contact is None
    mon.start()
    assert mon.regrasps == 0 and not mon.next_regrasp('x', felt=True).refused
    assert mon.next_regrasp('b', felt=True).unplannable('no grasp') == \
        'grasp approach blocked (b); no reachable re-grasp: no grasp'
    assert 'grasp shift +15 deg (obstacle side -1; dF_z 0.0 N' in mon.next_regrasp('b', felt=False).log_line(
        math.radians(15.0), -1.0, [0.5])


def test_grip_check() -> None:
    mon = GraspMonitor(MotionConfig(), 1.0)
    assert mon.not_holding({'left': 40.0, 'right': 1.0}) == ''
    assert mon.not_holding({'left': 0.2, 'right': math.nan}) == \
        'grip below 1.0 N (left 0.2 N, right nan N): the rim is not in the hand'
    mon.min_grip_force = 0.0
    assert mon.not_holding({'left': math.nan, 'right': math.nan}) == ''


def test_joint_reader_maps_names_once_and_keeps_the_last_finite_arm() -> None:
    reader = ArmJointReader(ARM_JOINT_NAMES)
    order = (*reversed(ARM_JOINT_NAMES), *names.HAND_SYNERGY_JOINTS.values())
    pos = np.arange(len(order), dtype=float)
    eff = np.zeros(len(order))
    eff[-2:] = (40.0, 3.0)
    assert reader.read(order, pos, eff) == (True, '')
    np.testing.assert_array_equal(reader.q, pos[:14][::-1])
    assert reader.grip == {'left': 40.0, 'right': 3.0}
    bad = pos.copy()
    bad[0] = math.nan
    read, problem = reader.read(order, bad, np.zeros(0))
    assert read and 'non-finite' in problem and reader.grip['left'] != reader.grip['left']   # NaN: no effort
    np.testing.assert_array_equal(reader.q, pos[:14][::-1])
    assert reader.read(order[1:], pos[1:], eff[1:])[0] is False          # an arm joint missing
    assert reader.read(order, pos[1:], eff)[0] is False                  # names and positions differ


def test_valve_from_data() -> None:
    def msg(frame: str = 'torso', confirmed: bool = True, radius: float = 0.15) -> SimpleNamespace:
        center = SimpleNamespace(position=SimpleNamespace(x=0.3, y=0.0, z=0.0),
                                 orientation=SimpleNamespace(x=0.0, y=0.0, z=0.0, w=1.0))
        return SimpleNamespace(header=SimpleNamespace(frame_id=frame), confirmed=confirmed, center=center,
                               radius=radius, spoke_angles=[0.1])
    valve, why = valve_from_data(msg(), 0.3)
    assert why == '' and valve.radius == 0.15 and valve.spokes == (0.1,)
    assert valve_from_data(msg(frame='camera'), 0.3) == (None, "frame 'camera' is not 'torso'")
    assert valve_from_data(msg(confirmed=False), 0.3) == (None, 'estimate not confirmed yet')
    assert valve_from_data(msg(radius=0.4), 0.3) == (None, 'radius 0.400 m larger than max_valve_radius')
    assert 'radius' in valve_from_data(msg(radius=-1.0), 0.3)[1]


def test_control_clock_ticks_on_the_grid_and_skips_a_pause_of_the_node() -> None:
    clock = ControlClock(0.005, pause=0.1)
    ticks = [clock.advance(10, k * 1_000_000, 0.0, running=False)[0] for k in range(12)]
    assert ticks == [True, False, False, False, False] * 2 + [True, False]      # every 5th 1 ms sample
    tick, skip = clock.advance(11, 0, 0.0, running=True)                        # 0.989 s gap
    assert tick and skip == pytest.approx(1.0 - 0.011 - 0.005)
    assert clock.advance(11, 1_000_000, 0.0, running=True) == (False, 0.0)
    clock.restart()
    assert clock.advance(11, 2_000_000, 0.0, running=True)[0] and clock.stamp == (11, 2_000_000)


def test_parameter_rules() -> None:
    specs = by_name(PARAMETERS)
    assert specs['max_regrasps'].default == 2 and specs['control_rate'].read_only
    assert isinstance(specs['adapt_grasp_to_height'].default, bool)
    assert clik_gain_problem(150.0, 0.005) == ''
    assert 'must be < 1' in clik_gain_problem(200.0, 0.005)
    assert parameter_problem({'default_rotate_angle': 0.0, 'clik_gain': 900.0}, 3.0, 0.005, '') == \
        'default_rotate_angle must be non-zero'
    assert 'must be < 1' in parameter_problem({'clik_gain': 900.0, 'default_rotate_angle': 1.0}, 3.0, 0.005, 'x')
    assert 'while a motion runs (rotating)' in parameter_problem({'default_rotate_angle': 1.0}, 3.0, 0.005,
                                                                 'rotating')
    assert 'exceeds max_rotate_angle 0.5' in parameter_problem({'default_rotate_angle': 1.0}, 0.5, 0.005, '')
    assert parameter_problem({'default_rotate_angle': 1.0, 'max_rotate_angle': 1.5}, 0.5, 0.005, '') == ''
    assert parameter_problem({'reach_speed': 0.2}, 0.5, 0.005, 'reaching') == ''
    assert 'posture_stiffness needs 6' in parameter_problem({'posture_stiffness': [1.0] * 5}, 0.5, 0.005, '')
    assert 'posture_stiffness needs 6' in parameter_problem({'posture_stiffness': [1.0] * 5 + [float('nan')]}, 0.5,
                                                            0.005, '')
    assert parameter_problem({'posture_stiffness': [900.0, 100.0, 100.0, 50.0, 50.0, 50.0]}, 0.5, 0.005, '') == ''


def test_the_hold_is_built_once_per_set_point_and_only_restamped() -> None:
    calls = []

    def hand_poses(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        calls.append(q)
        left, right = np.eye(4), np.eye(4)
        left[:3, 3], right[:3, 3] = (0.3, 0.1, 0.0), (0.3, -0.1, 0.0)
        return left, right

    writer = ArmTargetsWriter(ARM_JOINT_NAMES, hand_poses)
    q = np.linspace(-0.5, 0.5, 14)
    first, second = writer.hold(10, 5_000_000, q), writer.hold(11, 7, q)
    assert len(calls) == 1
    left, right = hand_poses(q)
    assert second == writer.motion(ArmPhase.HOLD, 11, 7, q, np.zeros(14), left, right, False)
    assert first == writer.motion(ArmPhase.HOLD, 10, 5_000_000, q, np.zeros(14), left, right, False)
    msg = cdr.Decoder(cdr.ARM_TARGETS).decode(second)
    assert (msg['sec'], msg['nanosec'], msg['phase']) == (11, 7, 'hold')
    np.testing.assert_array_equal(msg['position'], q)
    writer.hold(12, 0, q.copy())                    # another set-point: built again
    assert len(calls) == 3                          # (one more was the call above)
