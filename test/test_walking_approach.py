"""Approach controller (pure): plan, walk, re-observe, refine, with odometry that drifts from the truth.

A small kinematic world: the true base pose moves by the executed steps scaled by a slip the odometry does not
see, the "perception" reports the true valve in the torso frame (this is a unit test of the control logic; the
ROS-level test uses the simulator and the perception node).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from coman_valve_ros.interfaces import ApproachOutcome, BaseStepStatusCode
from coman_valve_ros.walking.approach import ApproachConfig, ApproachController, ValveObservation
from coman_valve_ros.walking.executor import StepRequest, WalkExecutor
from coman_valve_ros.walking.placement import CandidateEvaluation, PlacementConfig, ValveEstimate, plan_placement
from coman_valve_ros.walking.se2 import Pose2D
from test_walking_placement import T_BT, BoxEvaluator, facing_valve


def run_approach(start: Pose2D, slip: float, yaw_slip: float, config: ApproachConfig,
                 observe: bool = True, evaluator=None):
    valve_world = facing_valve([2.0, 0.3, 0.85], yaw=0.2)
    evaluator = evaluator or BoxEvaluator()
    controller = ApproachController(lambda problem: plan_placement(problem, evaluator, config.placement), config)
    executor = WalkExecutor()
    truth = start
    now = 0.0
    controller.start(now, 0.0, 0.0)
    pending: list = []
    while controller.active and now < 1000.0:
        now += 0.1
        # base: execute the step in flight (done = commanded: the odometry is blind to the slip)
        for action in pending:
            if isinstance(action, StepRequest):
                step = Pose2D(action.forward, action.lateral, action.rotate)
                truth = truth @ Pose2D(step.x * slip, step.y * slip, step.theta * yaw_slip)
                now += action.duration
                pending = executor.on_status(action.step_id, BaseStepStatusCode.DONE, step, '', now)
                break
        else:
            pending = []
        obs = None
        if observe:
            T_base_valve = np.linalg.inv(truth.as_matrix()) @ valve_world.matrix()
            valve_torso = valve_world.transformed(np.linalg.inv(T_BT) @ T_base_valve @ np.linalg.inv(
                valve_world.matrix()))
            obs = ValveObservation(now, valve_torso, T_BT)
        out = controller.update(now, obs, executor.state, executor.reason, executor.steps_taken, executor.odom)
        if out.stop:
            pending += executor.stop('approach', now)
        if out.walk_goal is not None:
            pending += executor.command(out.walk_goal.x, out.walk_goal.y, out.walk_goal.theta, now)
    return controller, truth, valve_world


def test_approach_converges_despite_slip():
    config = ApproachConfig(placement=PlacementConfig())
    start = Pose2D(0.5, -0.2, math.radians(20))
    controller, truth, valve_world = run_approach(start, slip=0.93, yaw_slip=1.05, config=config)
    assert controller.success, controller.message
    assert controller.outcome == ApproachOutcome.SUCCEEDED
    assert controller.iterations >= 3            # the slip forced refinements
    # measured against the truth: the valve is where the stance wants it
    T_base_valve = np.linalg.inv(truth.as_matrix()) @ valve_world.matrix()
    planned = controller.plan.valve_in_stance
    T_planned = np.linalg.inv(T_BT) @ planned.matrix()
    seen = np.linalg.inv(T_BT) @ T_base_valve
    assert np.linalg.norm(seen[:2, 3] - T_planned[:2, 3]) < config.position_tolerance + 1e-6
    yaw = math.atan2(seen[1, 2], seen[0, 2]) - math.atan2(T_planned[1, 2], T_planned[0, 2])
    assert abs(math.remainder(yaw, 2 * math.pi)) < config.heading_tolerance + 1e-6
    assert controller.steps_taken > 15


def test_approach_fails_cleanly_without_valve_and_on_iteration_limit():
    config = ApproachConfig(observe_timeout=2.0)
    controller, _, _ = run_approach(Pose2D(), 1.0, 1.0, config, observe=False)
    assert not controller.success and 'no fresh confirmed valve' in controller.message
    assert controller.outcome == ApproachOutcome.NO_VALVE
    config = ApproachConfig(max_iterations=2)
    controller, _, _ = run_approach(Pose2D(0.5, -0.2, 0.3), 0.8, 1.0, config)
    assert not controller.success and 'after 2 iterations' in controller.message
    assert controller.outcome == ApproachOutcome.WALK_FAILED


def test_approach_bad_goal_and_timeout():
    controller = ApproachController(lambda p: None, ApproachConfig())
    with pytest.raises(ValueError):
        controller.start(0.0, math.nan, 0.0)
    assert not controller.active and not controller.success
    assert controller.outcome == ApproachOutcome.INVALID_GOAL and 'bad approach goal' in controller.message
    controller.start(0.0, 0.0, 5.0)
    assert controller.outcome is None and controller.active
    assert controller.rotation == pytest.approx(math.pi / 2)
    out = controller.update(6.0, None, 'idle', '', 0, Pose2D())
    assert out.finished and out.stop and 'timeout' in controller.message
    assert controller.outcome == ApproachOutcome.TIMEOUT


def test_approach_cancel_and_walk_failure_outcomes():
    controller = ApproachController(lambda p: None, ApproachConfig())
    controller.start(0.0)
    out = controller.cancel()
    assert out.finished and out.stop and controller.message == 'canceled'
    assert not controller.success and controller.outcome == ApproachOutcome.CANCELED
    controller.start(0.0)
    controller.phase = 'walking'                 # a walk goal is out (as after a first observation)
    out = controller.update(1.0, None, 'stopped', 'base aborted step 3: fell', 4, Pose2D())
    assert out.finished and controller.message == 'walk ended stopped: base aborted step 3: fell'
    assert controller.outcome == ApproachOutcome.WALK_FAILED and controller.steps_taken == 4


class PartialEvaluator(BoxEvaluator):
    """Test double: inside the reach box only half of the rotation is possible (a partial stance), never all."""

    def evaluate(self, valve, rotation_angle):
        full = super().evaluate(valve, rotation_angle)
        return CandidateEvaluation(False, reason='arc cut (test)', arc_fraction=0.5 if full.feasible else 0.0)


def test_approach_outcome_infeasible():
    """No stance at all: the search raises, nothing is walked. Only a partial stance: the approach walks there,
    and within tolerance of it ends INFEASIBLE (not a success), saying why."""
    config = ApproachConfig(placement=PlacementConfig(allow_partial=False))
    controller, _, _ = run_approach(Pose2D(), 1.0, 1.0, config, evaluator=BoxEvaluator(best_x=5.0))
    assert not controller.success and controller.outcome == ApproachOutcome.INFEASIBLE
    assert controller.message.startswith('placement failed: no feasible stance') and controller.steps_taken == 0
    config = ApproachConfig()
    controller, _, _ = run_approach(Pose2D(0.5, -0.2, 0.3), 1.0, 1.0, config, evaluator=PartialEvaluator())
    assert not controller.success and controller.outcome == ApproachOutcome.INFEASIBLE
    assert controller.message.startswith('within tolerance: ') and controller.steps_taken > 0
    assert ('; but the task is not fully IK-feasible from this stance (arc 50 % of 90 deg: arc cut (test))'
            in controller.message)


def test_approach_outcome_no_valve_on_an_unusable_estimate():
    """A valve lying flat right above the base gives the search no approach direction: NO_VALVE, not
    INFEASIBLE (a smaller rotation would not help)."""
    controller = ApproachController(lambda p: None, ApproachConfig())
    controller.start(0.0)
    flat = ValveEstimate(-T_BT[:3, 3], np.eye(3), 0.15)     # centre at the base origin, axis vertical
    out = controller.update(0.1, ValveObservation(0.1, flat, T_BT), 'idle', '', 0, Pose2D())
    assert out.finished and controller.outcome == ApproachOutcome.NO_VALVE
    assert controller.message.startswith('placement failed: valve axis is vertical')


def test_approach_finishes_on_odometry_when_the_valve_leaves_the_view():
    """Perception sees the valve only from farther than 0.5 m (camera looks forward and down)."""
    config = ApproachConfig(observe_timeout=2.0)
    valve_world = facing_valve([2.0, 0.3, 0.85], yaw=0.2)
    evaluator = BoxEvaluator()
    controller = ApproachController(lambda problem: plan_placement(problem, evaluator, config.placement), config)
    executor = WalkExecutor()
    truth, now, pending = Pose2D(0.5, -0.2, 0.3), 0.0, []
    controller.start(now)
    while controller.active and now < 1000.0:
        now += 0.1
        for action in pending:
            if isinstance(action, StepRequest):
                step = Pose2D(action.forward, action.lateral, action.rotate)
                truth = truth @ step
                now += action.duration
                pending = executor.on_status(action.step_id, BaseStepStatusCode.DONE, step, '', now)
                break
        else:
            pending = []
        T_base_valve = np.linalg.inv(truth.as_matrix()) @ valve_world.matrix()
        obs = None
        if np.linalg.norm(T_base_valve[:2, 3]) > 0.5:
            valve_torso = valve_world.transformed(np.linalg.inv(T_BT) @ T_base_valve
                                                  @ np.linalg.inv(valve_world.matrix()))
            obs = ValveObservation(now, valve_torso, T_BT)
        out = controller.update(now, obs, executor.state, executor.reason, executor.steps_taken, executor.odom)
        if out.walk_goal is not None:
            pending += executor.command(out.walk_goal.x, out.walk_goal.y, out.walk_goal.theta, now)
    assert controller.success, controller.message
    assert 'on odometry' in controller.message
    assert controller.outcome == ApproachOutcome.SUCCEEDED_ON_ODOMETRY
    seen = np.linalg.inv(truth.as_matrix()) @ valve_world.matrix()
    assert np.linalg.norm(seen[:2, 3] - controller.plan.valve_in_stance.center[:2]) < 0.01
