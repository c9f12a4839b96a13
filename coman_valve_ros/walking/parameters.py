"""walking_node's parameters: one spec each, defaults from the pure dataclasses they configure.

Pure (no rclpy). ``walking_node`` declares :data:`PARAMETERS` (rclpy enforces type, range and read-only) and
builds the executor's and the approach's configuration from the values with :func:`executor_config` and
:func:`approach_config`; :func:`parameter_problems` holds what rclpy cannot check (choices, cross-parameter
rules).
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from coman_valve_ros.params import ParamSpec, build, by_name, choice_problem, from_field
from coman_valve_ros.walking.approach import ApproachConfig
from coman_valve_ros.walking.dead_reckoning import DeadReckoningConfig
from coman_valve_ros.walking.executor import ExecutorConfig
from coman_valve_ros.walking.ik_evaluator import TASK_TARGETS, IkEvaluatorConfig
from coman_valve_ros.walking.placement import PlacementConfig
from coman_valve_ros.walking.step_planner import AUTO, STRATEGIES, StepLimits

#: frame_id of the odometry by default
ODOM_FRAME = 'odom'


def _step(field: str, description: str, unit: str, low: float, high: float, name: str = '') -> ParamSpec:
    return from_field(StepLimits, field, description, unit, name=f'step.{name or field}', range=(low, high))


def _goal(field: str, description: str, unit: str, low: float, high: float, name: str = '') -> ParamSpec:
    return from_field(ExecutorConfig, field, description, unit, name=name or f'goal.{field}', range=(low, high))


def _approach(field: str, description: str, unit: str, low: float, high: float) -> ParamSpec:
    return from_field(ApproachConfig, field, description, unit, name=f'approach.{field}', range=(low, high))


def _placement(field: str, description: str, unit: str, low: float, high: float) -> ParamSpec:
    return from_field(PlacementConfig, field, f'stance search: {description}', unit, name=f'placement.{field}',
                      range=(low, high))


PARAMETERS: tuple[ParamSpec, ...] = (
    _step('max_forward', 'largest |forward| of one step', 'm', 0.005, 0.5),
    _step('max_lateral', 'largest |lateral| of one step', 'm', 0.005, 0.3),
    _step('max_rotate', 'largest |rotate| of one step', 'rad', 0.01, 0.8),
    _step('max_forward_velocity', 'mean forward speed over a step', 'm/s', 0.005, 1.0),
    _step('max_lateral_velocity', 'mean lateral speed over a step', 'm/s', 0.005, 1.0),
    _step('max_yaw_rate', 'mean yaw rate over a step', 'rad/s', 0.01, 2.0),
    _step('min_step_duration', 'shortest step', 's', 0.1, 10.0, name='min_duration'),
    from_field(ExecutorConfig, 'strategy', 'step planner strategy', name='step.strategy',
               choices=(AUTO, *STRATEGIES)),
    _goal('position_tolerance', 'walk goal reached when the odometry is this close', 'm', 0.0005, 0.1),
    _goal('heading_tolerance', 'walk goal heading tolerance', 'rad', 0.0005, 0.2),
    _goal('replan_position', 'executed-step deviation that triggers a re-plan', 'm', 0.0005, 0.2),
    _goal('replan_heading', 'executed-step heading deviation that triggers a re-plan', 'rad', 0.0005, 0.5),
    _goal('max_corrections', 'correction re-plans after the plan ran out', '', 0, 20),
    _goal('max_distance', 'walk commands farther than this are rejected', 'm', 0.01, 50.0, name='max_distance'),
    _goal('max_rotation', 'walk commands turning more than this are rejected', 'rad', 0.01, 4 * math.pi,
          name='max_rotation'),
    _goal('status_timeout', 'stop when the base stays silent this long (+3 step durations)', 's', 0.1, 60.0,
          name='status_timeout'),
    ParamSpec('control_rate', 20.0, 'tick rate: timeouts, approach, odometry (sim time)', 'Hz', (1.0, 200.0),
              read_only=True),
    _approach('position_tolerance', 'approach succeeds within this valve position error', 'm', 0.001, 0.2),
    _approach('heading_tolerance', 'approach heading tolerance', 'rad', 0.001, 0.5),
    _approach('max_iterations', 'valve observations used at most per approach', '', 1, 100),
    _approach('observe_timeout', 'wait for a fresh confirmed ValveData at most', 's', 0.1, 120.0),
    _approach('settle_time', 'estimates must be captured this long after the walk stopped', 's', 0.0, 10.0),
    _approach('max_leg_distance', 'walk at most this far between observations', 'm', 0.05, 5.0),
    _approach('replan_distance', 're-plan the stance once when closer than this', 'm', 0.0, 5.0),
    _approach('default_rotation', 'rotation the stance must allow when the goal gives 0', 'rad',
              -2 * math.pi, 2 * math.pi),
    _approach('default_timeout', 'approach timeout when the goal gives 0 (sim time)', 's', 1.0, 3600.0),
    _approach('blind_distance', 'no fresh estimate: walk at most this far on odometry (once)', 'm', 0.0, 3.0),
    from_field(DeadReckoningConfig, 'rate', 'after an approach finished on odometry: rate of the dead-reckoned '
               'ValveData', 'Hz', name='dead_reckoning.rate', range=(0.1, 50.0)),
    from_field(DeadReckoningConfig, 'confidence_factor', 'confidence of a dead-reckoned ValveData relative to '
               'its source', name='dead_reckoning.confidence_factor', range=(0.0, 1.0)),
    _placement('distance_min', 'nearest base-to-valve distance', 'm', 0.0, 2.0),
    _placement('distance_max', 'farthest base-to-valve distance', 'm', 0.05, 3.0),
    _placement('distance_step', 'distance grid step', 'm', 0.001, 0.5),
    _placement('lateral_max', 'largest lateral offset', 'm', 0.0, 1.0),
    _placement('lateral_step', 'lateral grid step', 'm', 0.001, 0.5),
    _placement('heading_max', 'largest heading offset', 'rad', 0.0, 1.5),
    _placement('heading_step', 'heading grid step', 'rad', 0.001, 1.0),
    _placement('nominal_distance', 'where the coordinate search starts (valve 0.30 m ahead of the torso)', 'm',
               0.0, 3.0),
    from_field(PlacementConfig, 'search', 'stance search: coordinate | grid', name='placement.search',
               choices=('coordinate', 'grid')),
    from_field(IkEvaluatorConfig, 'arc_samples', 'arc poses checked by IK per candidate stance', name='ik.arc_samples',
               range=(1, 60), read_only=True),
    ParamSpec('ik.grasp_model', 'manipulation', 'whose hand poses the IK check uses: manipulation | core',
              choices=tuple(TASK_TARGETS), read_only=True),
    ParamSpec('odom_frame', ODOM_FRAME, 'frame_id of the odometry'),
    ParamSpec('urdf_path', '', 'robot URDF; empty = the simulation package model', read_only=True),
)
SPECS = by_name(PARAMETERS)


def executor_config(values: Mapping[str, Any]) -> ExecutorConfig:
    """The walk executor's configuration from the parameter values (``{name: value}``)."""
    return build(ExecutorConfig, values, PARAMETERS, limits=build(StepLimits, values, PARAMETERS))


def approach_config(values: Mapping[str, Any]) -> ApproachConfig:
    """The approach controller's configuration (with its placement search) from the parameter values."""
    return build(ApproachConfig, values, PARAMETERS, placement=build(PlacementConfig, values, PARAMETERS))


def parameter_problems(current: Mapping[str, Any], changes: Mapping[str, Any]) -> list[str]:
    """Why the parameter ``changes`` (``{name: value}``) cannot apply on top of ``current`` ([] = they can):
    a string outside its choices, or ``placement.distance_max < placement.distance_min``."""
    bad = [problem for name, value in changes.items() if (problem := choice_problem(SPECS, name, value))]
    merged = {**current, **changes}
    if merged['placement.distance_max'] < merged['placement.distance_min']:
        bad.append('placement.distance_max < placement.distance_min')
    return bad
