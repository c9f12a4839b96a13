"""Control core: CLIK (SR inverse, null-space joint-limit gradient) on the robot URDF."""
from __future__ import annotations

import numpy as np
import pytest

from coman_valve_ros import names
from coman_valve_ros.core.clik import ClikGains, DualArmClik, chan_dubey_gradient, pose_error, sr_inverse
from coman_valve_ros.core.errors import NonFiniteInput, UnreachableTarget
from coman_valve_ros.core.kinematics import ARMS, DualArmKinematics
from coman_valve_ros.core.trajectories import dual_quintic


@pytest.fixture(scope='module')
def kin() -> DualArmKinematics:
    return DualArmKinematics.from_urdf()


@pytest.fixture(scope='module')
def clik(kin) -> DualArmClik:
    return DualArmClik(kin)


HOME = {'left': np.array([0.0, 0.2, 0.0, -1.2, 0.0, 0.0, 0.0]),
        'right': np.array([0.0, -0.2, 0.0, -1.2, 0.0, 0.0, 0.0])}


def test_500_random_reachable_targets_converge_within_limits(kin, clik):
    """>= 99 % of 500 random reachable targets (from random joint configurations) within 1 mm / 0.5 deg."""
    rng = np.random.default_rng(42)
    total, ok = 0, 0
    for arm, n in (('left', 250), ('right', 250)):
        lo, hi = kin.joint_limits(arm)
        q_t = rng.uniform(lo, hi, (n, 7))
        p_t, R_t, _ = clik.chains[arm].fk(q_t)
        q, conv, pe, re, _ = clik.solve_batch(arm, HOME[arm], p_t, R_t, tol_pos=1e-3, tol_rot=np.deg2rad(0.5))
        # verify independently of the solver's own bookkeeping
        p, R, _ = clik.chains[arm].fk(q)
        pos = np.linalg.norm(p - p_t, axis=1)
        rot = np.arccos(np.clip((np.trace(R_t @ R.transpose(0, 2, 1), axis1=1, axis2=2) - 1) / 2, -1, 1))
        good = (pos < 1e-3) & (rot < np.deg2rad(0.5))
        np.testing.assert_array_equal(good, conv)
        assert np.all(q >= lo - 1e-12) and np.all(q <= hi + 1e-12)
        total, ok = total + n, ok + int(good.sum())
    assert ok / total >= 0.99, f'{ok}/{total} converged'


def test_solve_dict_and_name_inputs_agree_and_unreachable_raises(kin, clik):
    p, R, _ = clik.chains['left'].fk(np.array([-0.5, 0.3, 0.2, -1.0, 0.3, 0.1, 0.2]))
    res = clik.solve(HOME, {'left': (p, R)})
    assert res.converged['left'] and res.pos_err['left'] < 1e-3
    named = {n: v for arm in ARMS for n, v in zip(names.ARM_JOINTS[arm], HOME[arm])}
    res2 = clik.solve(named, {'left': (p, R)})
    np.testing.assert_allclose(res2.q['left'], res.q['left'])
    assert set(res.q_dict()) == set(names.LEFT_ARM_JOINTS)
    with pytest.raises(UnreachableTarget) as err:
        clik.solve(HOME, {'right': (np.array([2.0, 0.0, 0.0]), np.eye(3))}, restarts=1, raise_on_failure=True)
    assert err.value.arm == 'right' and err.value.residual[0] > 1.0
    with pytest.raises(NonFiniteInput):
        clik.velocity(HOME, {'left': (np.array([np.nan, 0, 0]), np.eye(3))})


def test_sr_inverse_gain_bounded_as_sigma_vanishes():
    """Chiaverini damping: gain s/(s^2 + lambda^2) stays bounded while the pseudo-inverse's 1/s explodes;
    exact pseudo-inverse above the threshold."""
    rng = np.random.default_rng(0)
    U, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    V, _ = np.linalg.qr(rng.normal(size=(7, 7)))
    eps, lam = 0.04, 0.04
    gains = []
    for s_min in (1e-1, 1e-2, 1e-3, 1e-5, 0.0):
        S = np.diag([1.0, 0.8, 0.5, 0.3, 0.2, s_min])
        J = U @ np.hstack((S, np.zeros((6, 1)))) @ V.T
        Jp, smin, N = sr_inverse(J, eps, lam)
        assert smin == pytest.approx(s_min, abs=1e-12)
        gains.append(np.linalg.norm(Jp @ U[:, 5]))
        np.testing.assert_allclose(J @ N, 0.0, atol=1e-9)
        if s_min > eps:
            np.testing.assert_allclose(Jp, np.linalg.pinv(J), atol=1e-9)
    assert max(gains) <= 1.0 / lam + 1e-9  # with eps = lambda_max: s / (s^2 + lambda(s)^2) <= 1 / lambda_max
    assert gains[-1] == pytest.approx(0.0, abs=1e-9)  # exactly singular direction: no motion


def test_velocity_bounded_when_driven_into_the_stretched_arm_singularity(kin):
    """Target 10 cm beyond reach straight below the shoulder: integrate CLIK; the arm stretches into the
    boundary singularity (sigma_min -> 0) while the joint-velocity gain |qdot| / |xdot| stays within the SR
    bound 1 / lambda_max (no output scaling to hide it); the pseudo-inverse gain 1 / sigma_min explodes."""
    g = ClikGains(velocity_scale=1e9, k_null=0.0)
    clik = DualArmClik(kin, g)
    q = np.array([0.0, 0.1, 0.0, -0.6, 0.0, 0.0, 0.0])
    p_sh = clik.chains['left'].pos0[:2].sum(axis=0)
    p, R, _ = clik.chains['left'].fk(q)
    target = (p_sh + np.array([0.0, 0.0, -0.55]), R)
    gain_max, smin = 0.0, np.inf
    for _ in range(800):
        p, Rm, _ = clik.chains['left'].fk(q)
        xdot = g.k_pos * pose_error(p, Rm, target[0], target[1])
        qd = clik.velocity({'left': q}, {'left': target})['left']
        assert np.all(np.isfinite(qd))
        gain_max = max(gain_max, float(np.linalg.norm(qd) / np.linalg.norm(xdot)))
        smin = min(smin, clik.last_sigma_min['left'])
        q = np.clip(q + 4e-3 * qd, *kin.joint_limits('left'))
    assert smin < 1e-3                                   # deep in the singular region
    assert gain_max <= 1.0 / g.lambda_max + 1e-6         # bounded (sigma_eps = lambda_max here)
    assert 1.0 / smin > 100.0 * gain_max                 # what the plain pseudo-inverse would do
    assert np.linalg.norm(clik.chains['left'].fk(q)[0] - target[0]) > 0.05  # still unreachable, no blow-up


def test_null_space_motion_does_not_move_the_hand_and_pushes_from_limits(kin, clik):
    lo, hi = kin.joint_limits('left')
    q = np.array([-0.3, 0.3, 0.2, -1.0, 0.3, hi[5] - 0.02, 0.0])   # wrist pitch near its upper limit
    g = chan_dubey_gradient(q, lo, hi)
    assert g[5] > 0.0 and abs(g[3]) < abs(g[5])
    p, R, J = clik.chains['left'].fk(q)
    qd = clik.velocity({'left': q}, {'left': (p, R)})['left']       # zero task error: pure self-motion
    np.testing.assert_allclose(J @ qd, 0.0, atol=1e-9)
    assert qd[5] < 0.0                                               # away from the limit


def test_track_quintic_then_arrive(kin, clik):
    start = {a: clik.chains[a].fk(HOME[a])[:2] for a in ARMS}
    goal = {a: (start[a][0] + np.array([0.1, 0.0, 0.08]), start[a][1]) for a in ARMS}
    traj = dual_quintic(start, goal, 1.0)
    jt = clik.track(HOME, traj, dt=0.01, settle=0.3)
    assert jt.pos_err.max() < 5e-3 and jt.pos_err[-1] < 1e-4 and jt.rot_err[-1] < 1e-3
    for a in ARMS:
        lo, hi = kin.joint_limits(a)
        assert np.all(jt.q[a] >= lo - 1e-12) and np.all(jt.q[a] <= hi + 1e-12)
        assert np.all(np.abs(jt.qd[a]) <= kin.velocity_limits(a) + 1e-9)
    q_mid, qd_mid = jt.at(0.5)
    assert q_mid['left'].shape == (7,)
