"""Control core: grasp planning on the valve rim (paper Fig. 4) and its reachability on the robot."""
from __future__ import annotations

import numpy as np
import pytest

from coman_valve_ros.core.clik import DualArmClik
from coman_valve_ros.core.errors import CoreError
from coman_valve_ros.core.grasp_planner import (GraspVariant, ValveModel, check_reachability,
                                                max_reachable_rotation, plan_grasp_geometry, plan_grasps)
from coman_valve_ros.core.kinematics import ARMS, DualArmKinematics, axis_angle_matrix

Q0 = {'left': np.array([0.0, 0.1, 0.0, -1.57, 0.0, 0.0, 0.0]),
      'right': np.array([0.0, -0.1, 0.0, -1.57, 0.0, 0.0, 0.0])}


@pytest.fixture(scope='module')
def clik() -> DualArmClik:
    return DualArmClik(DualArmKinematics.from_urdf())


@pytest.mark.parametrize('rotation', [np.pi / 2, -np.pi / 2])
def test_grasp_geometry(rotation):
    valve = ValveModel.facing_robot([0.4, 0.0, 0.16], 0.15)
    plan = plan_grasps(valve, rotation, pregrasp_offset=0.08)
    for arm, side in (('left', 1.0), ('right', -1.0)):
        ap = plan.arm(arm)
        p, R = ap.grasp
        np.testing.assert_allclose(p, [0.4, side * 0.15, 0.16], atol=1e-12)   # 9 / 3 o'clock
        np.testing.assert_allclose(R[:, 2], [1.0, 0.0, 0.0], atol=1e-12)      # z into the face
        np.testing.assert_allclose(R[:, 0], [0.0, 0.0, 1.0], atol=1e-12)      # x tangent, pointing up
        np.testing.assert_allclose(R[:, 1], np.cross(R[:, 2], R[:, 0]))
        np.testing.assert_allclose(ap.pregrasp[0], p - 0.08 * R[:, 2])        # backed off along -z
        rot = axis_angle_matrix(valve.axis, rotation)
        np.testing.assert_allclose(ap.release[0], valve.center + rot @ (p - valve.center), atol=1e-12)
        np.testing.assert_allclose(ap.release[1], rot @ R, atol=1e-12)
        np.testing.assert_allclose(ap.disengage[0], ap.release[0] - 0.08 * ap.release[1][:, 2], atol=1e-12)
        # the arc starts at the grasp and ends at the release
        a0, a1 = plan.arc.sample_arm(arm, 0.0), plan.arc.sample_arm(arm, plan.arc.duration)
        np.testing.assert_allclose(a0[0], p, atol=1e-12)
        np.testing.assert_allclose(a0[1], R, atol=1e-12)
        np.testing.assert_allclose(a1[0], ap.release[0], atol=1e-12)
        np.testing.assert_allclose(a1[1], ap.release[1], atol=1e-12)
    np.testing.assert_allclose(plan.left.grasp[1], plan.right.grasp[1])   # same orientation: least roll
    assert plan.make_arc(2.0).duration == 2.0


def test_tilted_valve_and_bad_inputs():
    R = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), 0.3) @ ValveModel.facing_robot([0, 0, 0], 0.1).R
    valve = ValveModel(np.array([0.4, 0.1, 0.1]), R, 0.12)
    plan = plan_grasps(valve, 0.5)
    for arm in ARMS:
        p, Rg = plan.arm(arm).grasp
        assert abs(np.linalg.norm(p - valve.center) - 0.12) < 1e-12
        np.testing.assert_allclose(Rg[:, 2], -valve.axis, atol=1e-12)
        assert Rg[2, 0] > 0.0
    assert plan.left.grasp[0][1] > plan.right.grasp[0][1]
    side_valve = ValveModel(np.zeros(3), axis_angle_matrix(np.array([1.0, 0.0, 0.0]), np.pi / 2), 0.1)
    with pytest.raises(CoreError):
        plan_grasps(side_valve, 0.5)   # axis along torso y: no left/right grasp points
    with pytest.raises(CoreError):
        ValveModel(np.zeros(3), np.diag([1.0, 1.0, -1.0]), 0.1)
    with pytest.raises(CoreError):
        ValveModel(np.zeros(3), np.eye(3), -0.1)


def test_centered_grasp_offsets_the_arc_symmetrically():
    valve = ValveModel.facing_robot([0.4, 0.0, 0.16], 0.15)
    plan = plan_grasps(valve, np.pi / 2, grasp_angle_offset='centered')
    p0 = plan.left.grasp[0] - valve.center
    p1 = plan.left.release[0] - valve.center
    assert p0[2] > 0.0 > p1[2]                                    # upper-left -> lower-left for +90 deg
    np.testing.assert_allclose(p0[1], p1[1], atol=1e-12)
    np.testing.assert_allclose(plan.left.grasp[1][:, 2], [1.0, 0.0, 0.0], atol=1e-12)
    assert plan.left.grasp[1][2, 0] > 0.0 and plan.right.grasp[1][2, 0] > 0.0


def test_default_case_reachability_on_the_robot(clik):
    """Valve 0.40 m in front of the torso at shoulder height, radius 0.15 m (sim/coman.urdf):
    both hands track a 45 deg turn from 9/3 o'clock continuously, and the grasp plus the whole +-90 deg arc
    with the centered grasp. (See the report of check_reachability for pre-grasp/disengage.)"""
    valve = ValveModel.facing_robot([0.40, 0.0, 0.16], 0.15)
    reached, _ = max_reachable_rotation(clik, valve, +1.0, limit=np.pi / 4, q0=Q0)
    assert reached == pytest.approx(np.pi / 4)
    for rotation in (np.pi / 2, -np.pi / 2):
        rep = check_reachability(clik, plan_grasps(valve, rotation, grasp_angle_offset='centered'), Q0, n_arc=7)
        bad = [f for f in rep.failures if 'arc' in f or 'grasp' == f.split()[-1] or 'release' in f]
        assert not bad, rep.failures
        assert rep.q_arc['left'].shape == (7, 7)


def test_the_commanded_grasp_model_starts_from_the_paper_plan():
    """plan_grasp_geometry (what manipulation_node commands) with no centring, pitch, shift or variant is
    plan_grasps' grasp; centring turns both grasp points back by arc_centering x rotation about the valve axis;
    a failing core plan is named."""
    valve = ValveModel.facing_robot([0.4, 0.0, 0.16], 0.15)
    rotation = np.pi / 2
    paper = plan_grasps(valve, rotation, pregrasp_offset=0.08)
    geo = plan_grasp_geometry(valve, rotation, 0.08, arc_centering=0.0, grasp_pitch=0.0, variant=GraspVariant())
    for arm in ARMS:
        for got, want in ((geo.grasp[arm], paper.arm(arm).grasp), (geo.pregrasp[arm], paper.arm(arm).pregrasp)):
            np.testing.assert_allclose(got[0], want[0], atol=1e-12)
            np.testing.assert_allclose(got[1], want[1], atol=1e-12)
        assert geo.angles[arm] == pytest.approx(paper.arm(arm).rim_angle)
    centred = plan_grasp_geometry(valve, rotation, 0.08, arc_centering=0.5)
    back = axis_angle_matrix(valve.axis, -0.25 * np.pi)
    for arm in ARMS:
        np.testing.assert_allclose(centred.grasp[arm][0] - valve.center,
                                   back @ (paper.arm(arm).grasp[0] - valve.center), atol=1e-12)
    along_y = ValveModel(np.array([0.4, 0.0, 0.16]), np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]), 0.15)
    with pytest.raises(CoreError, match='^grasp planning failed: valve axis'):
        plan_grasp_geometry(along_y, rotation, 0.08)
