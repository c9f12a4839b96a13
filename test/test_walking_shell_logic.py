"""The pure pieces behind walking_node's shell: parameters, the step hand-over, the torso pose, ValveData checks
and the messages it fills (plain stand-ins for the messages: these modules import no message class)."""
from __future__ import annotations

import math
from types import SimpleNamespace as NS

import numpy as np
import pytest

from coman_valve_ros import names
from coman_valve_ros.interfaces import ApproachOutcome
from coman_valve_ros.walking.approach import ApproachConfig, ApproachController
from coman_valve_ros.walking.executor import StepRequest, StopRequest, WalkExecutor
from coman_valve_ros.walking.handover import Handover, StepHandover
from coman_valve_ros.walking.messages import fill_approach_result, fill_base_step, fill_odometry
from coman_valve_ros.walking.parameters import PARAMETERS, approach_config, executor_config, parameter_problems
from coman_valve_ros.walking.se2 import Pose2D
from coman_valve_ros.walking.valve_data import fill_dead_reckoned, valve_data_problem, valve_observation


def defaults() -> dict:
    return {s.name: s.default for s in PARAMETERS}


def test_parameters_build_the_configs_and_check_what_rclpy_cannot():
    values = defaults()
    values.update({'step.min_duration': 1.5, 'goal.max_corrections': 7, 'placement.nominal_distance': 0.4,
                   'approach.max_iterations': 4})
    ex, ap = executor_config(values), approach_config(values)
    assert ex.limits.min_step_duration == 1.5 and ex.max_corrections == 7 and ex.max_rotation == 2 * math.pi
    assert ap.placement.nominal_distance == 0.4 and ap.max_iterations == 4 and ap.placement.search == 'coordinate'
    assert ap.placement.w_margin == 1.0              # fields without a parameter keep their defaults
    assert parameter_problems(defaults(), {'step.max_forward': 0.05}) == []
    assert parameter_problems(defaults(), {'step.strategy': 'moonwalk'}) != []
    assert parameter_problems(defaults(), {'placement.distance_max': 0.1}) == [
        'placement.distance_max < placement.distance_min']
    assert parameter_problems(defaults(), {'placement.distance_min': 0.3, 'placement.distance_max': 0.3}) == []
    read_only = {s.name for s in PARAMETERS if s.read_only}
    assert read_only == {'urdf_path', 'ik.arc_samples', 'ik.grasp_model', 'control_rate'}


def test_steps_are_held_until_matched_and_dropped_after_the_bound():
    handover = StepHandover()
    assert handover.flush(False, 0.0, 10.0) == (Handover.NOTHING, [])
    handover.add('step 1')
    assert handover.flush(False, 1.0, 10.0) == (Handover.HELD, [])
    handover.add('step 2')
    assert handover.flush(False, 11.0, 10.0) == (Handover.HELD, [])         # 10 s since it was first held
    assert handover.flush(True, 11.5, 10.0) == (Handover.SENT, ['step 1', 'step 2'])
    handover.add('step 3')
    assert handover.flush(False, 20.0, 10.0) == (Handover.HELD, [])
    assert handover.flush(False, 30.5, 10.0) == (Handover.DROPPED, []) and handover.unsent == []
    # the first status of a sent step is waited for at most the bound, counted from the first ask
    assert handover.awaiting_first_status(4, 40.0, 10.0) and handover.awaiting_first_status(4, 50.0, 10.0)
    assert not handover.awaiting_first_status(4, 50.5, 10.0)
    assert handover.awaiting_first_status(5, 50.5, 10.0)                    # another step: counted anew
    assert not handover.awaiting_first_status(None, 51.0, 10.0)


def test_torso_pose_is_computed_from_the_last_finite_waist_positions():
    from coman_valve_ros.core.kinematics import DualArmKinematics
    from coman_valve_ros.walking.torso import TorsoInBase

    kin, reference = DualArmKinematics.from_urdf(), DualArmKinematics.from_urdf()
    torso = TorsoInBase(kin)
    joint_names = ('LHipSag', *names.WAIST_JOINTS)
    assert torso.update(joint_names, np.array([0.3, 0.1, 0.05, -0.2])) == []
    assert torso.update(joint_names, np.array([0.3, math.nan, 0.05, 0.2])) == ['WaistLat']
    reference.update({'WaistLat': 0.1, 'WaistSag': 0.05, 'WaistYaw': 0.2})
    p, R = reference.torso_pose_in_base()
    T = torso.matrix()
    assert T[:3, 3] == pytest.approx(p, abs=1e-12) and T[:3, :3] == pytest.approx(R, abs=1e-12)
    assert torso.matrix() is T                                  # unchanged positions: not computed again


def valve_msg(**fields) -> NS:
    msg = NS(header=NS(frame_id=names.FRAME_TORSO, stamp=NS(sec=10, nanosec=500_000_000)),
             center=NS(position=NS(x=0.5, y=0.0, z=0.1), orientation=NS(x=0.0, y=0.0, z=0.0, w=1.0)),
             radius=0.15, confidence=0.9, fit_residual=0.001, spoke_angles=[0.0, 2.0], inlier_count=40,
             confirmed=True, detections=3)
    for key, value in fields.items():
        setattr(msg, key, value)
    return msg


def test_valve_data_checks_and_the_dead_reckoned_copy():
    assert valve_data_problem(valve_msg(), 10.5) == ''
    assert 'ahead' in valve_data_problem(valve_msg(), 10.0)              # 0.5 s ahead of the clock
    assert valve_data_problem(valve_msg(), 10.26) == ''                  # within the tolerance
    assert 'is not' in valve_data_problem(valve_msg(header=NS(frame_id='base', stamp=NS(sec=0, nanosec=0))), 99)
    assert 'radius' in valve_data_problem(valve_msg(radius=0.0), 99.0)
    assert 'spoke_angles' in valve_data_problem(valve_msg(spoke_angles=[math.inf]), 99.0)
    T_bt = np.eye(4)
    T_bt[2, 3] = 0.17
    obs = valve_observation(valve_msg(), T_bt)
    assert obs.stamp == 10.5 and obs.valve_torso.center == pytest.approx([0.5, 0.0, 0.1])
    assert obs.T_base_torso is not T_bt and np.array_equal(obs.T_base_torso, T_bt)
    out = fill_dead_reckoned(valve_msg(detections=5, confidence=0.0), obs.valve_torso.matrix(), valve_msg(), 0.8)
    assert out.detections == 0 and out.confirmed and out.confidence == pytest.approx(0.72)
    assert (out.center.position.x, out.center.orientation.w) == pytest.approx((0.5, 1.0))
    assert out.spoke_angles == [0.0, 2.0] and out.inlier_count == 40 and out.header.frame_id == names.FRAME_TORSO


def test_outgoing_messages():
    def base_step() -> NS:
        return NS(header=NS(), step_id=0, stop=False, forward=0.0, lateral=0.0, rotate=0.0, duration=0.0)
    step = fill_base_step(base_step(), StepRequest(3, 0.05, 0.01, 0.1, 0.8), 'stamp')
    assert (step.step_id, step.forward, step.duration, step.stop, step.header.stamp) == (3, 0.05, 0.8, False, 'stamp')
    stop = fill_base_step(base_step(), StopRequest('stop', 4), 'stamp')
    assert stop.step_id == 4 and stop.stop and stop.header.frame_id == names.FRAME_BASE
    odom = fill_odometry(NS(header=NS(), pose=NS(pose=NS(position=NS(), orientation=NS()))),
                         Pose2D(1.0, 2.0, math.pi / 2), 'odom')
    assert odom.pose.pose.orientation.z == pytest.approx(math.sqrt(0.5)) and odom.child_frame_id == 'base'
    controller = ApproachController(lambda p: None, ApproachConfig())
    controller.start(0.0)
    controller.cancel()
    result = fill_approach_result(NS(), controller)
    assert (result.success, result.outcome, result.message) == (False, int(ApproachOutcome.CANCELED), 'canceled')
    assert not hasattr(result, 'stance_error_position')       # no stance error without an estimate
    assert WalkExecutor().state == 'idle'
