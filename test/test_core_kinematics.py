"""Control core: kinematics (Pinocchio model of sim/coman.urdf and of the small test URDF)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from coman_valve_ros import names
from coman_valve_ros.core.errors import ModelError, NonFiniteInput
from coman_valve_ros.core.kinematics import ARMS, DualArmKinematics

TEST_URDF = Path(__file__).parent / 'data' / 'coman_like.urdf'


@pytest.fixture(scope='module', params=['sim', 'test'])
def kin(request) -> DualArmKinematics:
    return DualArmKinematics.from_urdf(None if request.param == 'sim' else TEST_URDF)


def _fd_jacobian(kin: DualArmKinematics, arm: str, q: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    kin.set_arm_q(arm, q)
    p0, R0 = kin.hand_pose(arm)
    J = np.zeros((6, 7))
    for i in range(7):
        dq = q.copy()
        dq[i] += eps
        kin.set_arm_q(arm, dq)
        p, R = kin.hand_pose(arm)
        J[:3, i] = (p - p0) / eps
        W = (R @ R0.T - np.eye(3)) / eps
        J[3:, i] = (W[2, 1], W[0, 2], W[1, 0])
    kin.set_arm_q(arm, q)
    return J


def test_model_has_robot_joints_only(kin):
    assert set(kin.joint_names) <= set(names.ROBOT_JOINTS)
    for arm in ARMS:
        assert all(n in kin.joint_names for n in names.ARM_JOINTS[arm])
    assert 'LSoftHandSynergy' not in kin.joint_names


def test_hand_frame_convention_at_zero(kin):
    kin.update({n: 0.0 for n in kin.joint_names})
    for arm in ARMS:
        p, R = kin.hand_pose(arm)
        np.testing.assert_allclose(R, np.diag([1.0, -1.0, -1.0]), atol=1e-6)
        assert p[2] < -0.1                                  # hanging below the torso origin
        assert (p[1] > 0.0) == (arm == 'left')


def test_jacobian_matches_finite_differences_and_batched_chain(kin):
    rng = np.random.default_rng(1)
    kin.update({'WaistYaw': 0.3, 'WaistSag': 0.2, 'LHipSag': -0.4})
    for arm in ARMS:
        lo, hi = kin.joint_limits(arm)
        for _ in range(3):
            q = rng.uniform(lo, hi)
            J_fd = _fd_jacobian(kin, arm, q)
            J = kin.hand_jacobian(arm)
            np.testing.assert_allclose(J, J_fd, atol=1e-5)
            p, R = kin.hand_pose(arm)
            pc, Rc, Jc = kin.chains[arm].fk(q)
            np.testing.assert_allclose(pc, p, atol=1e-12)
            np.testing.assert_allclose(Rc, R, atol=1e-12)
            np.testing.assert_allclose(Jc, J, atol=1e-12)
        P, Rs, Js = kin.hands()
        i = ARMS.index(arm)
        np.testing.assert_allclose(Js[i], kin.hand_jacobian(arm), atol=1e-12)
        np.testing.assert_allclose(P[i], kin.hand_pose(arm)[0], atol=1e-12)
    qs = rng.uniform(*kin.joint_limits('left'), size=(5, 7))
    pb, Rb, Jb = kin.chains['left'].fk(qs)
    for n in range(5):
        p, R, J = kin.chains['left'].fk(qs[n])
        np.testing.assert_allclose(pb[n], p)
        np.testing.assert_allclose(Jb[n], J)


def test_update_subset_unknown_names_and_nan(kin):
    kin.update({'LElbj': -1.0, 'LSoftHandSynergy': 0.7, 'not_a_joint': 3.0})
    kin.update({'RElbj': -0.5})
    assert kin.arm_q('left')[3] == pytest.approx(-1.0)
    assert kin.arm_q('right')[3] == pytest.approx(-0.5)
    with pytest.raises(NonFiniteInput):
        kin.update({'LShSag': float('nan')})
    with pytest.raises(NonFiniteInput):
        kin.update_positions(['LShSag', 'RShSag'], [0.0, np.inf])
    kin.update_positions(['RShSag', 'LSoftHandSynergy', 'LShSag'], np.array([0.1, 0.5, -0.2]))
    assert kin.arm_q('left')[0] == pytest.approx(-0.2) and kin.arm_q('right')[0] == pytest.approx(0.1)


def test_waist_is_an_input_that_moves_the_torso_not_the_hands_in_torso(kin):
    kin.update({n: 0.0 for n in kin.joint_names})
    kin.update({'LElbj': -1.0})
    p0, R0 = kin.hand_pose('left')
    t0 = kin.torso_pose_in_base()
    kin.update({'WaistYaw': 0.4, 'WaistSag': 0.3})
    p1, R1 = kin.hand_pose('left')
    t1 = kin.torso_pose_in_base()
    np.testing.assert_allclose(p1, p0, atol=1e-12)
    np.testing.assert_allclose(R1, R0, atol=1e-12)
    assert np.abs(t1[1] - t0[1]).max() > 0.1
    kin.update({'WaistYaw': 0.0, 'WaistSag': 0.0})


def test_camera_optical_frame_and_ft_sensor(kin):
    p, R = kin.camera_pose()
    assert R[0, 2] > 0.5 and R[2, 2] < 0.0           # optical z forward and down
    assert R[2, 1] < -0.5                             # optical y down
    assert R[1, 0] < -0.9                             # optical x to the right (torso -y)
    assert p[2] > 0.2
    for arm in ARMS:
        kin.update({n: 0.0 for n in kin.joint_names})
        ps, Rs = kin.ft_sensor_pose(arm)
        ph, _ = kin.hand_pose(arm)
        assert ps[2] > ph[2]                           # sensor on the forearm above the hand
        f = np.array([1.0, 2.0, 3.0])
        w = kin.sensor_wrench_to_hand(arm, np.concatenate((Rs.T @ f, np.zeros(3))))
        np.testing.assert_allclose(w[:3], f, atol=1e-12)
        np.testing.assert_allclose(w[3:], np.cross(ps - ph, f), atol=1e-12)


def test_sensor_wrench_fast_path_matches_full_model(kin):
    """sensor_wrench_to_hand takes both frames from the arms-only model; the reference is the full model's
    ft_sensor_pose / hand_pose, at random configurations with the waist and legs moved too."""
    assert kin._am_ft_fid is not None                 # the fast path is the one under test
    rng = np.random.default_rng(3)
    for _ in range(20):
        kin.update({n: float(rng.uniform(-0.5, 0.5)) for n in kin.joint_names})
        for arm in ARMS:
            w_sensor = rng.normal(size=6)
            ps, Rs = kin.ft_sensor_pose(arm)
            ph, _ = kin.hand_pose(arm)
            f = Rs @ w_sensor[:3]
            expected = np.concatenate((f, Rs @ w_sensor[3:] + np.cross(ps - ph, f)))
            kin.update({})                            # invalidate: the fast path computes on its own
            np.testing.assert_allclose(kin.sensor_wrench_to_hand(arm, w_sensor), expected, atol=1e-12)
        # both arms in one call (the planner's path), from a fresh update as well
        w = rng.normal(size=(2, 6))
        kin.update({})
        both = kin.sensor_wrenches_to_hands(w[0], w[1])
        for k, arm in enumerate(ARMS):
            np.testing.assert_allclose(both[arm], kin.sensor_wrench_to_hand(arm, w[k]), atol=1e-12)
    with pytest.raises(NonFiniteInput, match='right wrench'):
        kin.sensor_wrenches_to_hands(np.zeros(6), np.array([0.0, np.nan, 0, 0, 0, 0]))


def test_limits_and_mass_matrix(kin):
    for arm in ARMS:
        lo, hi = kin.joint_limits(arm)
        assert lo.shape == (7,) and np.all(lo < hi)
        assert np.all(kin.velocity_limits(arm) > 0.0) and np.all(kin.effort_limits(arm) > 0.0)
        M = kin.arm_mass_matrix(arm)
        np.testing.assert_allclose(M, M.T, atol=1e-12)
        assert np.linalg.eigvalsh(M)[0] > 0.0
        np.testing.assert_allclose(kin.arm_mass_matrices()[ARMS.index(arm)], M, atol=1e-12)


def test_missing_file_raises():
    with pytest.raises(ModelError):
        DualArmKinematics.from_urdf('/nonexistent/robot.urdf')


def test_fast_path_hands_and_inverse_inertias_match_the_full_model(kin):
    """hands() and arm_inverse_inertias() run on the torso-rooted arms-only model: same poses, Jacobians (torso
    and hand frame) and inverse arm inertias as the full model, whatever the waist/legs/neck do."""
    rng = np.random.default_rng(3)
    for _ in range(5):
        kin.update({n: rng.uniform(-0.4, 0.4) for n in kin.joint_names})
        P, Rs, Js = kin.hands()
        _, _, Je = kin.hands(local=True)
        Minv = kin.arm_inverse_inertias()
        for i, arm in enumerate(ARMS):
            p, R = kin.hand_pose(arm)
            J = kin.hand_jacobian(arm)
            np.testing.assert_allclose(P[i], p, atol=1e-12)
            np.testing.assert_allclose(Rs[i], R, atol=1e-12)
            np.testing.assert_allclose(Js[i], J, atol=1e-12)
            np.testing.assert_allclose(Je[i], np.vstack((R.T @ J[:3], R.T @ J[3:])), atol=1e-12)
            np.testing.assert_allclose(Minv[i] @ kin.arm_mass_matrix(arm), np.eye(7), atol=1e-9)
    kin.update({n: 0.0 for n in kin.joint_names})
