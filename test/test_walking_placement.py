"""Placement planner: geometry of valve-relative stances and the search, with a test-double evaluator.

The double (a reach box in the torso frame with a known best point) checks the *search structure*; the real IK
evaluator (core CLIK on the whole arc) is tested in test_walking_ik_evaluator.py.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from coman_valve_ros.walking.placement import (CandidateEvaluation, PlacementConfig, PlacementError,
                                               StanceParams, ValveEstimate, build_placement_problem,
                                               plan_placement, stance_error, stance_pose,
                                               valve_in_stance_torso)
from coman_valve_ros.walking.se2 import Pose2D


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def facing_valve(center, yaw: float) -> ValveEstimate:
    """A vertical valve face whose axis (z) points along -x rotated by ``yaw`` (toward a robot at -x)."""
    # valve z = -x_world rotated by yaw; valve x horizontal, y up.
    z = rot_z(yaw) @ np.array([-1.0, 0, 0])
    y = np.array([0, 0, 1.0])
    x = np.cross(y, z)
    return ValveEstimate(np.asarray(center, float), np.column_stack((x, y, z)), 0.15)


T_BT = np.eye(4)
T_BT[:3, 3] = [0.02, 0.0, 0.17]   # torso ~0.17 m above the base, as the COMAN waist


class BoxEvaluator:
    """Test double: feasible iff the valve centre (torso) lies in a reach box and faces the torso well enough."""

    def __init__(self, best_x: float = 0.33, half: float = 0.08) -> None:
        self.best_x = best_x
        self.half = half
        self.calls = 0

    def evaluate(self, valve: ValveEstimate, rotation_angle: float) -> CandidateEvaluation:
        self.calls += 1
        x, y = valve.center[0], valve.center[1]
        axis = valve.rotation[:, 2]
        yaw_err = math.atan2(-axis[1], -axis[0])  # 0 when the valve axis points straight back at the torso
        if abs(x - self.best_x) > self.half or abs(y) > 0.05 or abs(yaw_err) > 0.15:
            return CandidateEvaluation(False, reason='out of the reach box')
        margin = 0.5 - 2.0 * abs(x - self.best_x) - 0.5 * abs(y) - 0.5 * abs(yaw_err)
        return CandidateEvaluation(True, joint_limit_margin=margin, manipulability=0.02, samples=1)


@pytest.mark.parametrize('search', ('coordinate', 'grid'))
def test_search_finds_the_best_stance_and_the_displacement_is_consistent(search):
    valve_torso = facing_valve([1.4, 0.5, 0.6], yaw=0.3)  # far, off to the left, face turned
    problem = build_placement_problem(valve_torso, T_BT, math.pi / 2)
    evaluator = BoxEvaluator()
    result = plan_placement(problem, evaluator, PlacementConfig(search=search))
    seen = valve_in_stance_torso(problem, result.displacement)
    # best: valve straight ahead of the torso at best_x, facing it
    assert seen.center[0] == pytest.approx(0.33, abs=0.0126)
    assert abs(seen.center[1]) < 1e-6 and abs(result.params.lateral) < 1e-9
    assert abs(result.params.heading) < 1e-9
    # walking the displacement reproduces the planned valve pose (numerically via the SE(3) chain)
    T_valve_base = T_BT @ valve_torso.matrix()
    T_after = np.linalg.inv(result.displacement.as_matrix()) @ T_valve_base
    assert np.allclose(T_after, result.valve_in_stance.matrix(), atol=1e-12)
    # the error w.r.t. the stance from where we are is the whole walk; at the stance it is zero
    err = stance_error(problem, result.params)
    assert err.position == pytest.approx(result.displacement.distance, abs=0.3)  # nonzero: far from it
    there = build_placement_problem(seen, T_BT, math.pi / 2)
    err = stance_error(there, result.params)
    assert err.position < 1e-9 and abs(err.heading) < 1e-9 and err.displacement.distance < 1e-9
    if search == 'coordinate':
        assert result.evaluated < 60          # far fewer than the full grid
    else:
        assert result.evaluated == len(PlacementConfig().grids()[0]) * 7 * 9


def test_stance_pose_parametrisation():
    valve_torso = facing_valve([1.0, 0.0, 0.6], yaw=0.0)
    problem = build_placement_problem(valve_torso, np.eye(4), 0.0)
    assert np.allclose(problem.approach, [-1.0, 0.0])
    s = stance_pose(problem, StanceParams(0.3, 0.05, 0.1))
    # 0.3 m in front of the valve; lateral +: robot displaced to its left (+y); heading +0.1
    assert (s.x, s.y) == pytest.approx((0.7, 0.05)) and s.theta == pytest.approx(0.1)
    seen = valve_in_stance_torso(problem, s)
    # robot turned left by 0.1 rad -> the valve appears to its right
    assert seen.center[1] < 0


def test_vertical_axis_uses_bearing_and_bad_input_raises():
    flat = ValveEstimate(np.array([0.8, 0.3, 0.5]), np.eye(3), 0.15)  # axis straight up
    problem = build_placement_problem(flat, np.eye(4), 1.0)
    assert np.allclose(problem.approach, -np.array([0.8, 0.3]) / math.hypot(0.8, 0.3))
    with pytest.raises(PlacementError):
        build_placement_problem(ValveEstimate(np.array([np.nan, 0, 0]), np.eye(3), 0.15), np.eye(4), 1.0)
    with pytest.raises(PlacementError):
        build_placement_problem(ValveEstimate(np.zeros(3), np.eye(3) * 2, 0.15), np.eye(4), 1.0)
    with pytest.raises(PlacementError):
        build_placement_problem(ValveEstimate(np.ones(3), np.eye(3), -1.0), np.eye(4), 1.0)


def test_no_feasible_stance_raises_with_reasons():
    valve_torso = facing_valve([1.0, 0.0, 0.6], yaw=0.0)
    problem = build_placement_problem(valve_torso, T_BT, 1.0)
    evaluator = BoxEvaluator(best_x=5.0)  # never reachable inside the distance grid
    with pytest.raises(PlacementError) as info:
        plan_placement(problem, evaluator)
    assert info.value.data['reasons'] == {'out of the reach box': info.value.data['evaluated']}
    # the coordinate search fell back to the full grid before giving up
    assert info.value.data['evaluated'] == len(PlacementConfig().grids()[0]) * 7 * 9


def test_stance_error_measures_offsets():
    valve_torso = facing_valve([0.33, 0.0, 0.6], yaw=0.0)
    problem = build_placement_problem(valve_torso, np.eye(4), 1.0)
    params = StanceParams(0.33, 0.0, 0.0)
    assert stance_error(problem, params).position < 1e-9
    # robot 2 cm too far back and turned 3 deg: the errors say so
    moved = problem.valve_base.transformed(np.linalg.inv(Pose2D(-0.02, 0.0, math.radians(3)).as_matrix()))
    err = stance_error(build_placement_problem(moved, np.eye(4), 1.0), params)
    assert err.position == pytest.approx(math.hypot(0.02 + 0.33 * (1 - math.cos(math.radians(3))),
                                                    0.33 * math.sin(math.radians(3))), abs=1e-3)
    assert math.degrees(abs(err.heading)) == pytest.approx(3.0, abs=1e-6)
