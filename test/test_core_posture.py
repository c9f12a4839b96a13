"""The arm posture chosen for a realizable stiffness (core/posture.py) and the CLIK's pull towards it, and the
realized fit's direction weights (core/impedance.py, issue 20)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from coman_valve_ros import names
from coman_valve_ros.core import cycle_kernel
from coman_valve_ros.core.clik import ClikGains
from coman_valve_ros.core.errors import InfeasibleStiffness
from coman_valve_ros.core.impedance import (FIT_WEIGHTS_DEFAULT, K_JOINT_MAX_DEFAULT, K_JOINT_MIN_DEFAULT,
                                            ImpedanceConfig, ImpedancePlanner, joint_stiffness_realized,
                                            realized_stiffness, rotate_jacobian)
from coman_valve_ros.core.kinematics import ARMS, DualArmKinematics
from coman_valve_ros.core.posture import realizable_posture
from coman_valve_ros.manipulation.motion import (CompiledClikStep, MotionConfig, MotionPlanner,
                                                 clamped_clik_velocity_both)

#: the right arm during a Rotate of the default demo (issue 20's measurement, elbow bent 1.59 rad): its
#: weighted fit error 0.70, hand z realized at 1.4 x the desired 100 N/m with k_x at 1000 N/m
Q_RIGHT_ROTATE = np.array([-0.27, -0.28, 0.33, -1.59, -0.46, 0.3, -0.39])
#: joint signs that mirror a right-arm configuration onto the left arm (the sagittal plane)
MIRROR = np.array([1.0, -1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
K_ROTATE_ADAPTED = np.diag([1000.0, 100.0, 100.0, 50.0, 50.0, 50.0])   # k_x where Eq. (6) takes it


@pytest.fixture(scope='module')
def kin() -> DualArmKinematics:
    return DualArmKinematics.from_urdf()


def _weighted_error(kin: DualArmKinematics, q: np.ndarray) -> tuple[float, np.ndarray]:
    _, R, J = kin.chains['right'].fk(q[None])
    eJ = rotate_jacobian(R, J)[0]
    w = np.asarray(FIT_WEIGHTS_DEFAULT)
    k = joint_stiffness_realized(eJ, K_ROTATE_ADAPTED, K_JOINT_MIN_DEFAULT, K_JOINT_MAX_DEFAULT, weights=w)
    K_c = realized_stiffness(eJ, k)
    W2 = np.outer(w, w)
    return float(np.linalg.norm((K_c - K_ROTATE_ADAPTED) * W2) / np.linalg.norm(K_ROTATE_ADAPTED * W2)), K_c


def test_the_chosen_posture_keeps_the_hand_and_realizes_the_stiffness_better(kin) -> None:
    chain, limits = kin.chains['right'], kin.joint_limits('right')
    choice = realizable_posture(chain, Q_RIGHT_ROTATE, K_ROTATE_ADAPTED, limits)
    p0, R0, _ = chain.fk(Q_RIGHT_ROTATE[None])
    p1, R1, _ = chain.fk(choice.q[None])
    assert np.linalg.norm(p1 - p0) < 2e-4 and np.linalg.norm(R1 - R0) < 2e-4       # a self-motion
    assert np.all(choice.q >= limits[0]) and np.all(choice.q <= limits[1])
    assert np.max(np.abs(choice.q - Q_RIGHT_ROTATE)) > 0.1                           # it did move the elbow
    err0, _ = _weighted_error(kin, Q_RIGHT_ROTATE)
    err1, K_c = _weighted_error(kin, choice.q)
    # (the sweep's fits stop after 10 Gauss-Newton steps, these after 15)
    assert choice.error_start == pytest.approx(err0, rel=1e-3) and choice.error == pytest.approx(err1, rel=1e-3)
    assert err1 < 0.9 * err0
    ratio = np.diag(K_c)[:3] / np.diag(K_ROTATE_ADAPTED)[:3]
    assert np.all((ratio > 0.75) & (ratio < 1.33)), ratio                            # hand x, y, z


def _posture_targets(kin, q2):
    kin.set_arm_q('left', q2[0])
    kin.set_arm_q('right', q2[1])
    P, Rs, Js = kin.hands()
    return P, Rs, Js


@pytest.mark.skipif(cycle_kernel.load_clik_step() is None, reason=str(cycle_kernel.UNAVAILABLE_REASON))
def test_posture_pull_agrees_between_backends_and_moves_only_the_null_space(kin) -> None:
    """Holding both hands where they are, the CLIK with a preferred posture swings the elbows towards it (the
    distance shrinks) while the hands stay put; the compiled step and the numpy reference agree to 1e-9."""
    planner = MotionPlanner(MotionConfig(backend='numpy'), kin=kin)
    clik = planner.clik
    clik.gains = dataclasses.replace(clik.gains, k_posture=2.0)
    lo = np.stack([clik.limits[a][0] for a in ARMS])
    hi = np.stack([clik.limits[a][1] for a in ARMS])
    qd_max = np.stack([clik.qdot_max[a] for a in ARMS])
    q = np.stack((Q_RIGHT_ROTATE * MIRROR, Q_RIGHT_ROTATE))
    posture = np.stack([realizable_posture(kin.chains[a], q[k], K_ROTATE_ADAPTED, kin.joint_limits(a)).q
                        for k, a in enumerate(ARMS)])
    P0, R0, _ = _posture_targets(kin, q)
    P0, R0 = P0.copy(), R0.copy()
    k = CompiledClikStep(clik)
    k.set_posture(posture)
    zero = np.zeros((2, 6))
    d0 = np.linalg.norm(posture - q)
    for _ in range(400):                      # 2 s at 200 Hz
        P, Rs, Js = _posture_targets(kin, q)
        ref = clamped_clik_velocity_both(clik.gains, q, (P, Rs, Js), P0, R0, zero, 0.005, lo, hi, qd_max, posture)
        k.q[:] = q.reshape(14)
        for a in range(2):
            k.set_target(a, (P0[a], R0[a], np.zeros(3), np.zeros(3)))
        assert k.run(0.005)
        np.testing.assert_allclose(k.out[14:28].reshape(2, 7), ref, rtol=1e-9, atol=1e-10)
        q = np.clip(q + 0.005 * ref, lo, hi)
    P, _, _ = _posture_targets(kin, q)
    assert np.max(np.linalg.norm(P - P0, axis=1)) < 2e-3
    assert np.linalg.norm(posture - q) < 0.7 * d0
    k.set_posture(None)                       # no posture: the plain null-space motion again
    k.q[:] = q.reshape(14)
    assert k.run(0.005)
    plain = clamped_clik_velocity_both(dataclasses.replace(clik.gains, k_posture=0.0), q, _posture_targets(kin, q),
                                       P0, R0, zero, 0.005, lo, hi, qd_max)
    np.testing.assert_allclose(k.out[14:28].reshape(2, 7), plain, rtol=1e-9, atol=1e-10)


def test_weighted_fit_is_the_plain_fit_of_scaled_data_and_reports_the_unscaled_stiffness(kin) -> None:
    """The planner's realized mapping with fit_weights converges to joint_stiffness_realized with the same
    weights; the reported K_realized is the arm's (unweighted) (J K^-1 J^T)^-1 on both backends; and the
    weights change the answer (hand y and z closer to the desired 100 N/m than the unweighted fit)."""
    kin.update({n: 0.0 for n in kin.joint_names})
    kin.update(dict(zip(names.ARM_JOINTS['right'], Q_RIGHT_ROTATE)))
    kin.update(dict(zip(names.ARM_JOINTS['left'], Q_RIGHT_ROTATE * MIRROR)))
    p, R, _ = kin.hands()
    desired = {a: (p[n], R[n]) for n, a in enumerate(ARMS)}
    cycles = {}
    for backend in ('numpy', 'auto'):
        planner = ImpedancePlanner(kin, ImpedanceConfig(c_x_per_s=0.0, backend=backend))
        for _ in range(40):                    # the real-time iteration converges at a fixed configuration
            out = planner.cycle(None, 'rotate', desired)
        cycles[backend] = out
        for n, arm in enumerate(ARMS):
            eJ = rotate_jacobian(R[n], kin.hand_jacobian(arm))
            np.testing.assert_allclose(out.K_realized[n], realized_stiffness(eJ, out.K_joint[n]), rtol=1e-7)
            conv = joint_stiffness_realized(eJ, out.K_desired[n], K_JOINT_MIN_DEFAULT, K_JOINT_MAX_DEFAULT,
                                            weights=FIT_WEIGHTS_DEFAULT, iterations=40)
            np.testing.assert_allclose(realized_stiffness(eJ, out.K_joint[n]), realized_stiffness(eJ, conv),
                                       rtol=0.02, atol=1.0)
    np.testing.assert_allclose(cycles['auto'].K_joint, cycles['numpy'].K_joint, rtol=1e-6)
    plain = ImpedancePlanner(kin, ImpedanceConfig(c_x_per_s=0.0, fit_weights=(1.0,) * 6, backend='numpy'))
    for _ in range(40):
        flat = plain.cycle(None, 'rotate', desired)
    dev_w = np.abs(np.log(np.diagonal(cycles['numpy'].K_realized, axis1=1, axis2=2)[:, 1:3] / 100.0)).max()
    dev_1 = np.abs(np.log(np.diagonal(flat.K_realized, axis1=1, axis2=2)[:, 1:3] / 100.0)).max()
    assert dev_w < dev_1
    with pytest.raises(InfeasibleStiffness):
        ImpedancePlanner(kin, ImpedanceConfig(fit_weights=(1.0, 0.0, 1.0, 1.0, 1.0, 1.0)))


def test_clik_gains_posture_default_is_off() -> None:
    assert ClikGains().k_posture == 0.0 and MotionConfig().posture_gain > 0.0


def test_the_fit_under_load_realizes_the_stiffness_with_the_contact_wrench(kin) -> None:
    """With a contact load (7 N along the rim tangent, 3 N into the valve) the unloaded fit's joints realize
    another stiffness under that load; refine_under_load's answer is closer to K_d there (weighted error), stays
    in the bounds and stable under the load, and the planner reports that loaded realized stiffness."""
    from coman_valve_ros.core.impedance import geometric_stiffness, refine_under_load

    kin.update({n: 0.0 for n in kin.joint_names})
    kin.update(dict(zip(names.ARM_JOINTS['right'], Q_RIGHT_ROTATE)))
    kin.update(dict(zip(names.ARM_JOINTS['left'], Q_RIGHT_ROTATE * MIRROR)))
    p, R, _ = kin.hands()
    eJ = np.stack([rotate_jacobian(R[n], kin.hand_jacobian(a)) for n, a in enumerate(ARMS)])
    F_hand = np.array([[7.0, 0.5, 3.0, 0.0, 0.0, 0.0], [-7.0, -0.5, 3.0, 0.0, 0.0, 0.0]])   # in the hand frames
    K_g = geometric_stiffness(eJ, F_hand)
    K_d = np.broadcast_to(K_ROTATE_ADAPTED, (2, 6, 6))
    lo, hi = np.array(K_JOINT_MIN_DEFAULT), np.array(K_JOINT_MAX_DEFAULT)
    w = np.asarray(FIT_WEIGHTS_DEFAULT)
    k_free = np.stack([joint_stiffness_realized(eJ[n], K_ROTATE_ADAPTED, lo, hi, weights=w) for n in range(2)])
    k_load = refine_under_load(eJ, K_d, K_g, k_free, lo, hi, w, iterations=6)
    W2 = np.outer(w, w)
    for n in range(2):
        err = [np.linalg.norm((realized_stiffness(eJ[n], k, F_hand[n]) - K_ROTATE_ADAPTED) * W2)
               for k in (k_free[n], k_load[n])]
        assert err[1] < err[0], err
        # the grasp's constrained directions (hand y, z) closer to the desired 100 N/m under the load
        dev = [np.abs(np.log(np.diag(realized_stiffness(eJ[n], k, F_hand[n]))[1:3] / 100.0)).max()
               for k in (k_free[n], k_load[n])]
        assert dev[1] <= dev[0] + 1e-9, dev
        assert np.all(k_load[n] >= lo - 1e-12) and np.all(k_load[n] <= hi + 1e-12)
        A = np.diag(k_load[n]) - K_g[n]
        assert np.all(np.linalg.eigvalsh(0.5 * (A + A.T)) > 0.0)
    # the planner: the same refinement inside the cycle, and K_realized is the loaded realized stiffness
    planner = ImpedancePlanner(kin, ImpedanceConfig(c_x_per_s=0.0, k_rotate=(1000.0, 100.0, 100.0, 50.0, 50.0, 50.0),
                                                    k_x_max=3000.0, fit_under_load=True, backend='numpy'))
    desired = {a: (p[n], R[n]) for n, a in enumerate(ARMS)}
    torso = {a: np.concatenate((R[n] @ F_hand[n, :3], R[n] @ F_hand[n, 3:])) for n, a in enumerate(ARMS)}
    for _ in range(10):
        out = planner.cycle(None, 'rotate', desired, torso)
    for n in range(2):
        np.testing.assert_allclose(out.K_realized[n], realized_stiffness(eJ[n], out.K_joint[n], F_hand[n]),
                                   rtol=1e-6, atol=1e-6)
        err_planner = np.linalg.norm((out.K_realized[n] - K_ROTATE_ADAPTED) * W2)
        err_free = np.linalg.norm((realized_stiffness(eJ[n], k_free[n], F_hand[n]) - K_ROTATE_ADAPTED) * W2)
        assert err_planner < err_free
