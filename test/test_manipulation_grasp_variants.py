"""Grasp variants for valve heights (core.grasp_planner.height_grasp_variant / plan_grasp_geometry): pure, no ROS.

COMAN reaches a valve with the hands at 9/3 o'clock only when its centre is within ~0.1 m above the torso origin;
higher valves are grasped lower on the rim, lower valves higher, each hand turned about the rim tangent.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from coman_valve_ros.core.errors import CoreError
from coman_valve_ros.core.grasp_planner import (GraspVariant, grasp_variants, height_grasp_variant,
                                                plan_grasp_geometry)
from coman_valve_ros.core.kinematics import DualArmKinematics
from coman_valve_ros.manipulation import motion
from coman_valve_ros.manipulation.motion import MotionPlanner, MotionPlanningError, ValveEstimate
from coman_valve_ros.walking.ik_evaluator import IkStanceEvaluator
from coman_valve_ros.walking import placement

# Valve facing the robot: valve z toward the robot (-x torso), valve x = -y torso, y = +z torso.
R_FACING = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def _valve(z: float, radius: float = 0.15, x: float = 0.30) -> ValveEstimate:
    return ValveEstimate(np.array([x, 0.0, z]), R_FACING, radius)


def test_nominal_height_keeps_the_paper_grasp() -> None:
    v = height_grasp_variant(0.02)
    assert v == GraspVariant(0.0, 0.0)
    a = plan_grasp_geometry(_valve(0.02), math.radians(60), 0.08, 0.5, 0.17)
    b = plan_grasp_geometry(_valve(0.02), math.radians(60), 0.08, 0.5, 0.17, variant=v)
    for arm in ('left', 'right'):
        np.testing.assert_allclose(a.grasp[arm][0], b.grasp[arm][0])
        np.testing.assert_allclose(a.grasp[arm][1], b.grasp[arm][1])


def test_higher_valves_grasp_lower_on_the_rim_and_lower_valves_higher() -> None:
    droops = [height_grasp_variant(z).droop for z in (-0.15, -0.08, 0.0, 0.05, 0.12, 0.2, 0.3, 0.4)]
    assert all(b >= a for a, b in zip(droops, droops[1:]))
    assert droops[0] < 0.0 < droops[-1]
    with pytest.raises(CoreError, match='not finite'):
        height_grasp_variant(float('nan'))


def test_the_planner_reports_a_core_grasp_failure_as_a_reach_planning_error(evaluator) -> None:
    """The core raises CoreError; the planner turns it into the MotionPlanningError of the Reach, same text."""
    planner = MotionPlanner(kin=evaluator.kin)
    bad = ValveEstimate(np.array([0.3, 0.0, float('nan')]), R_FACING, 0.15)
    with pytest.raises(MotionPlanningError, match=r'^reaching: valve centre height .*nan.* is not finite$'):
        planner.default_variant(bad)
    along_y = ValveEstimate(np.array([0.3, 0.0, 0.0]), np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]), 0.15)
    with pytest.raises(MotionPlanningError, match='^reaching: grasp planning failed: valve axis'):
        planner.grasp_geometry(along_y, 1.0, variant=GraspVariant())
    assert motion.plan_grasp_geometry is plan_grasp_geometry     # one function, re-exported for old imports


@pytest.mark.parametrize('droop_deg,tilt_deg', [(40.0, -20.0), (-30.0, 25.0)])
def test_variant_geometry_is_mirrored_on_the_rim_with_x_along_the_tube(droop_deg: float, tilt_deg: float) -> None:
    valve = _valve(0.2, radius=0.12)
    rotate = math.radians(60.0)
    var = GraspVariant(math.radians(droop_deg), math.radians(tilt_deg))
    nominal = plan_grasp_geometry(valve, rotate, 0.08, 0.0, 0.0)   # arc_centering 0: nominal at 9/3 o'clock
    geo = plan_grasp_geometry(valve, rotate, 0.08, 0.0, 0.0, variant=var)
    pl, pr = geo.grasp['left'][0], geo.grasp['right'][0]
    for arm, p in (('left', pl), ('right', pr)):
        # Still on the rim circle, in the valve plane.
        d = p - valve.center
        assert abs(np.linalg.norm(d) - valve.radius) < 1e-9
        assert abs(d @ valve.R[:, 2]) < 1e-9
        # Moved by the droop along the rim: the angle to the nominal point is |droop|.
        dn = nominal.grasp[arm][0] - valve.center
        cosang = float(d @ dn) / valve.radius ** 2
        assert math.isclose(math.acos(np.clip(cosang, -1, 1)), abs(var.droop), abs_tol=1e-9)
        # Hand x stays along the rim tube (tilt turns the hand about it); pre-grasp straight back along hand z.
        R = geo.grasp[arm][1]
        tangent = np.cross(valve.R[:, 2], d / valve.radius)
        assert abs(abs(R[:, 0] @ tangent) - 1.0) < 1e-9
        np.testing.assert_allclose(geo.pregrasp[arm][0], p - 0.08 * R[:, 2], atol=1e-12)
        # The approach leaves the valve's normal by the tilt.
        assert math.isclose(math.acos(np.clip(-R[:, 2] @ valve.R[:, 2], -1, 1)), abs(var.approach_tilt),
                            abs_tol=1e-9)
    # Mirrored: both points move down together (positive droop) by r sin(droop), the same height.
    assert math.isclose(pl[2], pr[2], abs_tol=1e-9)
    assert math.isclose(pl[2] - valve.center[2], -valve.radius * math.sin(var.droop), abs_tol=1e-9)
    assert math.isclose(pl[1] + pr[1], 2 * valve.center[1], abs_tol=1e-9)


def test_fallbacks_start_with_the_height_variant_and_are_distinct() -> None:
    vs = grasp_variants(0.25)
    assert vs[0] == height_grasp_variant(0.25)
    assert len(set(vs)) == len(vs)


@pytest.fixture(scope='module')
def evaluator() -> IkStanceEvaluator:
    return IkStanceEvaluator(DualArmKinematics.from_urdf())


@pytest.mark.parametrize('center_z', [-0.08, 0.22])
def test_the_variant_makes_low_and_high_valves_turnable(evaluator: IkStanceEvaluator, center_z: float) -> None:
    """From stances 0.25-0.325 m away, a 60 deg turn of a valve 0.08 m below / 0.22 m above the torso origin:
    impossible with the 9/3 o'clock grasp, possible with the variant (what the walking placement checks)."""
    rotate = math.radians(60.0)
    valves = [placement.ValveEstimate(np.array([d, 0.0, center_z]), R_FACING, 0.15)
              for d in (0.25, 0.275, 0.3, 0.325)]

    def nominal_targets(valve, rotation, arc_samples):
        geo = plan_grasp_geometry(ValveEstimate(valve.center, valve.rotation, valve.radius), rotation, 0.08,
                                  grasp_pitch=motion.MotionConfig().grasp_pitch)
        out = {}
        for arm in ('left', 'right'):
            p0, R0 = geo.grasp[arm]
            targets = [geo.pregrasp[arm], (p0, R0)]
            for s in np.linspace(0.0, 1.0, arc_samples + 1)[1:]:
                rot = motion.axis_angle_matrix(valve.rotation[:, 2], float(s) * rotation)
                targets.append((valve.center + rot @ (p0 - valve.center), rot @ R0))
            out[arm] = targets
        return out

    nominal = IkStanceEvaluator(evaluator.kin, task_targets=nominal_targets)
    assert not any(e.feasible for e in nominal.evaluate_batch(valves, rotate))
    assert any(e.feasible for e in evaluator.evaluate_batch(valves, rotate))
