"""Control core: impedance planning, paper Eqs. (1)-(8), realized stiffness, the realized-fit mapping."""
from __future__ import annotations

import numpy as np
import pytest

from coman_valve_ros.core.errors import InfeasibleStiffness, NonFiniteInput
from coman_valve_ros.core.impedance import (K_FIXED_DEFAULT, K_JOINT_MAX_DEFAULT, K_JOINT_MIN_DEFAULT, ImpedanceConfig,
                                            ImpedancePlanner,
                                            RealizedStiffnessQP, StiffnessUpdateLaw, box_qp_active_set,
                                            cartesian_damping, cartesian_damping_from_mobility, cartesian_inertia,
                                            double_diagonalization, end_effector_stiffness, gauss_newton_step_qp,
                                            geometric_stiffness, joint_damping, joint_stiffness_paper,
                                            joint_stiffness_realized, plan_joint_impedance, realized_stiffness,
                                            rotate_jacobian, rotate_stiffness, stiffness_fit_error, x_error)
from coman_valve_ros.core.kinematics import ARMS, DualArmKinematics, axis_angle_matrix

KD = np.diag(K_FIXED_DEFAULT)


@pytest.fixture(scope='module')
def kin() -> DualArmKinematics:
    return DualArmKinematics.from_urdf()


def _random_J(kin, rng, arm='left'):
    lo, hi = kin.joint_limits(arm)
    q = rng.uniform(lo + 0.1, hi - 0.1)
    return q, kin.chains[arm].fk(q)[2]


# ----------------------------------------------------------------------------------------- Eq. (1), (5)
def test_eq1_closed_form_is_the_bounded_frobenius_minimiser(kin):
    rng = np.random.default_rng(0)
    for _ in range(5):
        _, J = _random_J(kin, rng)
        k = joint_stiffness_paper(J, KD, 10.0, 1000.0)
        assert np.all(k >= 10.0) and np.all(k <= 1000.0)
        A = J.T @ KD @ J
        f0 = np.linalg.norm(np.diag(k) - A)
        for _ in range(50):  # no feasible diagonal does better
            k2 = np.clip(k + rng.normal(scale=5.0, size=7), 10.0, 1000.0)
            assert np.linalg.norm(np.diag(k2) - A) >= f0 - 1e-9
        np.testing.assert_allclose(k, np.clip(np.diag(A), 10, 1000))
    with pytest.raises(InfeasibleStiffness):
        joint_stiffness_paper(J, KD, 100.0, 10.0)


def test_eqs2_5_hand_frame_fit_equals_the_rotated_torso_fit(kin):
    rng = np.random.default_rng(1)
    _, J = _random_J(kin, rng)
    R = axis_angle_matrix(np.array([0.3, 0.4, 0.5]) / np.linalg.norm([0.3, 0.4, 0.5]), 0.9)
    K_e = end_effector_stiffness(np.array([200.0, 100.0, 100.0, 50.0, 50.0, 50.0]))
    eJ = rotate_jacobian(R, J)
    np.testing.assert_allclose(eJ[:3], R.T @ J[:3])
    np.testing.assert_allclose(eJ.T @ K_e @ eJ, J.T @ rotate_stiffness(R, K_e) @ J, atol=1e-9)
    np.testing.assert_allclose(joint_stiffness_paper(eJ, K_e), joint_stiffness_paper(J, rotate_stiffness(R, K_e)))
    with pytest.raises(InfeasibleStiffness):
        end_effector_stiffness(np.array([1.0, -1.0, 1.0, 1.0, 1.0, 1.0]))


# -------------------------------------------------------------------------------------------- Eq. (6)
def test_eq6_update_law():
    law = StiffnessUpdateLaw(k_init=200.0, eps_x=0.01, c_x=500.0, k_max=400.0)
    assert law.update(0.005, -0.009) == 200.0 and not law.adapting           # below eps: nothing
    assert law.update(0.0, 0.01) == 200.0                                    # at eps: nothing (strict)
    k = law.update(-0.02, 0.015)                                             # max(|.|) = 0.02
    assert law.e_x == pytest.approx(0.02) and k == pytest.approx(210.0) and law.adapting
    assert law.update(0.04, 0.0) == pytest.approx(230.0)                     # grows with e_x
    for _ in range(100):
        assert law.update(0.05, 0.05) <= 400.0
    assert law.k_x == 400.0 and not law.adapting                             # saturated, never exceeds
    law.reset()
    assert law.k_x == 200.0
    with pytest.raises(NonFiniteInput):
        law.update(float('nan'), 0.0)
    with pytest.raises(InfeasibleStiffness):
        StiffnessUpdateLaw(k_init=500.0, k_max=400.0)
    assert x_error(np.array([1.0, 2.0, 0.0]), np.eye(3), np.array([0.5, 0.0, 0.0])) == pytest.approx(0.5)


# --------------------------------------------------------------------------------------- Eqs. (7)-(8)
def test_eqs7_8_damping_is_2xi_sqrtK_in_decoupled_coordinates(kin):
    rng = np.random.default_rng(2)
    kin.update({n: v for n, v in zip(kin.joint_names, rng.uniform(-0.3, 0.3, len(kin.joint_names)))})
    kin.update({'LElbj': -1.2})
    J = kin.hand_jacobian('left')
    M = kin.arm_mass_matrix('left')
    Lam = cartesian_inertia(J, M)
    K = rotate_stiffness(axis_angle_matrix(np.array([0.0, 0.0, 1.0]), 0.4), end_effector_stiffness(
        np.array([300.0, 100.0, 150.0, 50.0, 40.0, 30.0])))                # non-diagonal in torso
    Q, B = double_diagonalization(K, Lam)
    np.testing.assert_allclose(Q @ Q.T, Lam, rtol=1e-9, atol=1e-9)         # Lambda = Q Q^T
    np.testing.assert_allclose(Q @ np.diag(B) @ Q.T, K, rtol=1e-9, atol=1e-7)  # K = Q B Q^T, Eq. (7)
    D = cartesian_damping(K, Lam, xi=0.7)
    Qi = np.linalg.inv(Q)
    np.testing.assert_allclose(Qi @ D @ Qi.T, np.diag(2 * 0.7 * np.sqrt(B)), atol=1e-6)  # Eq. (8)
    # the singularity-tolerant form used by the planner gives the same matrix
    D2 = cartesian_damping_from_mobility(K, J @ np.linalg.solve(M, J.T), xi=0.7, max_modal_mass=1e9)
    np.testing.assert_allclose(D2, D, rtol=1e-6, atol=1e-6)
    d = joint_damping(J, D)
    np.testing.assert_allclose(d, np.diag(J.T @ D @ J))
    assert np.all(d > 0.0)


# ------------------------------------------------------------------------------ realized stiffness [22]
def test_realized_stiffness_planar_2r_analytic():
    """2R planar arm, l1 = l2 = 1, q = (0, 90 deg): K_c = [[k2, k2], [k2, k1 + k2]] exactly."""
    k1, k2 = 300.0, 120.0
    J = np.array([[-1.0, -1.0], [1.0, 0.0]])
    np.testing.assert_allclose(realized_stiffness(J, np.array([k1, k2])), [[k2, k2], [k2, k1 + k2]], atol=1e-12)


def test_geometric_stiffness_planar_2r_with_load():
    """K_g from J alone against the hand-derived d(J^T F)/dq of the 2R arm (embedded in 3D)."""
    l1, l2, q1, q2 = 0.4, 0.3, 0.3, 0.8
    fx, fy = 5.0, -7.0
    s1, c1, s12, c12 = np.sin(q1), np.cos(q1), np.sin(q1 + q2), np.cos(q1 + q2)
    J6 = np.zeros((6, 2))
    J6[0] = [-l1 * s1 - l2 * s12, -l2 * s12]
    J6[1] = [l1 * c1 + l2 * c12, l2 * c12]
    J6[5] = [1.0, 1.0]
    a = -fx * l2 * c12 - fy * l2 * s12
    K_g_true = np.array([[fx * (-l1 * c1 - l2 * c12) + fy * (-l1 * s1 - l2 * s12), a], [a, a]])
    K_g = geometric_stiffness(J6, np.array([fx, fy, 0.0, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(K_g, K_g_true, atol=1e-12)
    KJ = np.array([200.0, 80.0])
    J2 = J6[:2]
    np.testing.assert_allclose(realized_stiffness(J2, KJ, K_g=K_g),
                               np.linalg.inv(J2).T @ (np.diag(KJ) - K_g_true) @ np.linalg.inv(J2), atol=1e-9)


def test_geometric_stiffness_matches_finite_differences_on_the_robot_arm(kin):
    rng = np.random.default_rng(3)
    q, J = _random_J(kin, rng)
    F = np.array([10.0, -5.0, 20.0, 1.0, 2.0, -0.5])
    K_g = geometric_stiffness(J, F)
    eps = 1e-6
    K_fd = np.zeros((7, 7))
    for j in range(7):
        dq = q.copy()
        dq[j] += eps
        K_fd[:, j] = (kin.chains['left'].fk(dq)[2].T @ F - J.T @ F) / eps
    np.testing.assert_allclose(K_g, K_fd, atol=1e-4)


def test_realized_stiffness_inverts_the_congruence_for_a_square_jacobian(kin):
    rng = np.random.default_rng(4)
    _, J7 = _random_J(kin, rng)
    J = J7[:, :6]                                  # 6-DOF sub-chain
    A = rng.normal(size=(6, 6))
    K_c = A @ A.T + 50 * np.eye(6)
    F = rng.normal(size=6) * 5
    K_g = geometric_stiffness(J, F)
    K_J = J.T @ K_c @ J + K_g                      # Chen & Kao forward map
    np.testing.assert_allclose(realized_stiffness(J, K_J, F), K_c, rtol=1e-7, atol=1e-6)


# ------------------------------------------------------------------------ beyond the paper: realized fit
def test_realized_mapping_beats_the_paper_and_both_solvers_agree(kin):
    rng = np.random.default_rng(5)
    qp = RealizedStiffnessQP(n_arms=1, iterations=15)
    wins = 0
    for _ in range(10):
        _, J = _random_J(kin, rng)
        k_p = plan_joint_impedance(J, KD, 'paper')
        k_r = plan_joint_impedance(J, KD, 'realized')
        assert np.all(k_r >= np.array(K_JOINT_MIN_DEFAULT) - 1e-9)
        assert np.all(k_r <= np.array(K_JOINT_MAX_DEFAULT) + 1e-9)
        e_p = stiffness_fit_error(realized_stiffness(J, k_p), KD)
        e_r = stiffness_fit_error(realized_stiffness(J, k_r), KD)
        assert e_r <= e_p + 1e-12
        wins += e_r < e_p
        qp.reset()
        k_q = qp.solve(J[None], KD)[0]
        e_q = stiffness_fit_error(realized_stiffness(J, k_q), KD)
        assert e_q == pytest.approx(e_r, rel=0.05, abs=1e-3)
    assert wins >= 9
    with pytest.raises(ValueError):
        plan_joint_impedance(J, KD, 'nonsense')


def test_realized_fit_recovers_an_achievable_stiffness(kin):
    """If K_d is exactly realizable by some bounded diagonal K_J, the realized fit finds it (error ~ 0)."""
    rng = np.random.default_rng(6)
    _, J = _random_J(kin, rng)
    k_true = rng.uniform(50.0, 400.0, 7)
    K_d = realized_stiffness(J, k_true)
    k = joint_stiffness_realized(J, K_d, 10.0, 1000.0, iterations=40)   # bounds that contain k_true
    assert stiffness_fit_error(realized_stiffness(J, k), K_d) < 1e-3
    assert stiffness_fit_error(realized_stiffness(J, joint_stiffness_paper(J, K_d, 10.0, 1000.0)), K_d) > 0.05


# ------------------------------------------------------------------------------------------ full cycle
@pytest.mark.parametrize('mapping', ['paper', 'realized'])
def test_planner_cycle_both_arms(kin, mapping):
    planner = ImpedancePlanner(kin, ImpedanceConfig(mapping=mapping, eps_x=0.005, c_x_per_s=100000.0))
    q = {n: 0.0 for n in kin.joint_names}
    q.update({'LElbj': -1.2, 'RElbj': -1.2, 'LShSag': -0.4, 'RShSag': -0.4})
    out = planner.cycle(q, 'reach')
    assert out.frames == ('torso', 'torso') and out.K_joint.shape == (2, 7) and out.D_joint.shape == (2, 7)
    assert np.all(out.K_joint >= 10.0 - 1e-9) and np.all(out.K_joint <= 1000.0 + 1e-9)
    assert np.all(out.D_joint >= 0.0) and np.all(np.isfinite(out.K_realized))
    np.testing.assert_allclose(out.K_desired[0], KD)
    for i, arm in enumerate(ARMS):
        J = kin.hand_jacobian(arm)
        np.testing.assert_allclose(out.K_realized[i], realized_stiffness(J, out.K_joint[i]), rtol=1e-6, atol=1e-6)
        assert out.fit_error[i] == pytest.approx(stiffness_fit_error(out.K_realized[i], KD), rel=1e-6)
        D_ref = cartesian_damping(KD, cartesian_inertia(J, kin.arm_mass_matrix(arm)), 0.7)
        np.testing.assert_allclose(out.D_desired[i], D_ref, rtol=1e-6, atol=1e-6)   # Eqs. (7)-(8)
        np.testing.assert_allclose(out.D_joint[i], np.diag(J.T @ D_ref @ J), rtol=1e-6)
    if mapping == 'paper':
        np.testing.assert_allclose(out.K_joint[0], joint_stiffness_paper(kin.hand_jacobian('left'), KD))
    # Rotate: hand-frame profile, the update law raises k_x when the hands lag along x
    planner.reset_adaptation()
    p, R, _ = kin.hands()
    desired = {a: (p[i] + 0.02 * R[i][:, 0], R[i]) for i, a in enumerate(ARMS)}
    out = planner.cycle(None, 'rotate', desired)
    assert out.frames == ('left_hand', 'right_hand')
    assert out.e_x == pytest.approx(0.02) and out.adapting and out.k_x == pytest.approx(202.0)
    assert out.K_desired[0, 0, 0] == pytest.approx(202.0) and out.K_desired[0, 1, 1] == pytest.approx(100.0)
    # with a wrench the realized stiffness changes (geometric term), still finite
    w = {a: np.array([0.0, 0.0, -10.0, 0.0, 0.0, 0.0]) for a in ARMS}
    out_w = planner.cycle(None, 'rotate', desired, wrenches=w, adapt=False)
    assert out_w.k_x == pytest.approx(202.0)
    assert np.abs(out_w.K_realized - out.K_realized).max() > 1e-3
    with pytest.raises(NonFiniteInput):
        planner.cycle({'LShSag': float('nan')}, 'reach')
    names_ = list(kin.joint_names)
    out2 = planner.cycle((names_, np.array([q.get(n, 0.0) for n in names_])), 'reach')
    assert out2.arm('left')['frame'] == 'torso'


@pytest.mark.parametrize('mapping', ['paper', 'realized'])
def test_planner_at_the_zero_configuration_is_finite_and_bounded(kin, mapping):
    """Arms hanging straight (near the stretched-arm singularity, how the sim starts): finite, bounded output."""
    planner = ImpedancePlanner(kin, ImpedanceConfig(mapping=mapping))
    out = planner.cycle({n: 0.0 for n in kin.joint_names}, 'hold',
                        wrenches={a: np.array([0.0, 0.0, -5.0, 0.0, 0.0, 0.0]) for a in ARMS})
    for arr in (out.K_joint, out.D_joint, out.K_realized, out.D_desired, out.fit_error):
        assert np.all(np.isfinite(arr))
    assert np.all(out.K_joint <= 1000.0 + 1e-9) and np.all(out.D_joint <= planner.config.d_max)


@pytest.mark.filterwarnings('ignore::RuntimeWarning')  # LAPACK on NaN input, before the check names the culprit
def test_planner_rejects_non_finite_targets_and_wrenches(kin):
    planner = ImpedancePlanner(kin)
    p, R, _ = kin.hands()
    bad = {'left': (np.array([np.nan, 0.0, 0.0]), R[0]), 'right': (p[1], R[1])}
    for phase in ('reach', 'rotate'):
        with pytest.raises(NonFiniteInput):
            planner.cycle(None, phase, bad)
    with pytest.raises(NonFiniteInput):
        planner.cycle(None, 'reach', wrenches={'left': np.full(6, np.inf), 'right': np.zeros(6)})


def test_realized_stiffness_with_load_matches_the_loaded_spring_arm_equilibrium(kin):
    """Physics check of the Chen & Kao term and its sign: a 7-DOF arm of joint springs K_J holding an external
    wrench F (environment -> hand) in equilibrium; perturb F, solve the new equilibrium with the nonlinear FK,
    and compare the measured compliance dx/dF with realized_stiffness(J, K_J, F)."""
    ch = kin.chains['left']
    q_s = np.array([-0.4, 0.3, 0.2, -1.2, 0.3, 0.2, 0.1])
    K_J = np.array([60.0, 50.0, 40.0, 40.0, 20.0, 15.0, 15.0])
    F = np.array([20.0, -10.0, -30.0, 2.0, 1.0, -1.5])
    _, _, J0 = ch.fk(q_s)
    q_rest = q_s - (J0.T @ F) / K_J                       # springs preloaded so q_s is the equilibrium

    def equilibrium(Fe: np.ndarray) -> np.ndarray:        # solve J(q)^T Fe = K_J (q - q_rest)
        q = q_s.copy()
        for _ in range(8):
            J = ch.fk(q)[2]
            r = J.T @ Fe - K_J * (q - q_rest)
            Jac = geometric_stiffness(J, Fe) - np.diag(K_J)   # d r / d q
            q = q - np.linalg.solve(Jac, r)
        return q

    np.testing.assert_allclose(equilibrium(F), q_s, atol=1e-12)
    C = np.zeros((6, 6))
    h = 1e-3
    for i in range(6):
        dF = np.zeros(6)
        dF[i] = h
        pp, Rp, _ = ch.fk(equilibrium(F + dF))
        pm, Rm, _ = ch.fk(equilibrium(F - dF))
        C[:3, i] = (pp - pm) / (2 * h)
        d = Rp @ Rm.T
        C[3:, i] = np.array([d[2, 1] - d[1, 2], d[0, 2] - d[2, 0], d[1, 0] - d[0, 1]]) / (4 * h)
    K_num = np.linalg.inv(C)
    scale = np.abs(K_num).max()
    assert np.abs(realized_stiffness(J0, K_J, wrench=F) - K_num).max() / scale < 1e-5
    assert np.abs(realized_stiffness(J0, K_J, wrench=-F) - K_num).max() / scale > 1e-2   # the sign matters
    assert np.abs(realized_stiffness(J0, K_J) - K_num).max() / scale > 1e-2              # so does the load


# ------------------------------------------------------- the real-time fit's QP solver vs the reference
def _gn_qp_instances(kin, rng, n=60):
    """Gauss-Newton step QPs of the realized fit at random configurations and compliances (both profiles'
    bounds 10..1000 Nm/rad): (H, lin, lo, hi) stacks of shape [n, 7, 7], [n, 7] x 3."""
    c_lo, c_hi = 1.0 / 1000.0, 1.0 / 10.0
    out = []
    for i in range(n):
        arm = ARMS[i % 2]
        _, J = _random_J(kin, rng, arm)
        c = 1.0 / joint_stiffness_paper(J, KD) if i % 3 == 0 else rng.uniform(c_lo, c_hi, 7)
        K_c = realized_stiffness(J, 1.0 / c)
        H, lin = gauss_newton_step_qp(J[None], K_c[None], (K_c - KD)[None])
        out.append((H[0], lin[0], c_lo - c, c_hi - c))
    return [np.stack(x) for x in zip(*out)]


def test_active_set_qp_matches_proxqp_and_satisfies_kkt(kin):
    """The batched active-set solver of the real-time fit against ProxQP (the former solver, via qpsolvers) on
    the fit's own step QPs: where it reports convergence its x satisfies the KKT conditions to rounding and is
    never worse than ProxQP's; it converges on nearly all of them (the rest go to the ProxQP fallback)."""
    qpsolvers = pytest.importorskip('qpsolvers')
    H, lin, lo, hi = _gn_qp_instances(kin, np.random.default_rng(11))
    x, mu, conv = box_qp_active_set(H, lin, lo, hi)
    conv = np.ones(len(H), bool) if conv is None else conv
    assert conv.mean() >= 0.95
    width = (1.0 / 10.0 - 1.0 / 1000.0)
    for n in np.nonzero(conv)[0]:
        assert np.all(x[n] >= lo[n] - 1e-15) and np.all(x[n] <= hi[n] + 1e-15)
        g = H[n] @ x[n] - lin[n]
        np.testing.assert_allclose(g, mu[n], rtol=1e-9, atol=1e-9 * np.abs(lin[n]).max())
        # projected-gradient residual (Jacobi-scaled): 0 at the KKT point
        assert np.abs(x[n] - np.clip(x[n] - g / np.diag(H[n]), lo[n], hi[n])).max() < 1e-9 * width
        s = np.trace(H[n])
        x_ref = qpsolvers.solve_qp(H[n] / s, -lin[n] / s, lb=lo[n], ub=hi[n], solver='proxqp', eps_abs=1e-9,
                                   eps_rel=0.0)
        assert x_ref is not None

        def obj(v, n=n):
            return 0.5 * v @ H[n] @ v - lin[n] @ v
        assert obj(x[n]) <= obj(x_ref) + 1e-7 * abs(obj(x_ref))
    # an instance with a known answer: unconstrained minimiser inside the box, and one pushed onto the bounds
    Hs = np.array([[[2.0, 0.5], [0.5, 1.0]]] * 2)
    x, _, conv = box_qp_active_set(Hs, np.array([[1.0, 1.0], [10.0, -10.0]]), np.full((2, 2), -1.0),
                                   np.full((2, 2), 1.0))
    assert conv is None
    np.testing.assert_allclose(x[0], np.linalg.solve(Hs[0], [1.0, 1.0]))
    np.testing.assert_allclose(x[1], [1.0, -1.0])


def test_realized_fit_with_the_proxqp_fallback_gives_the_same_stiffness(kin):
    """The reference ProxQP solver for every step, and the active-set path forced onto its ProxQP fallback
    (no active-set iterations allowed), give the same fit along a slow random walk as the active-set path
    (within ProxQP's tolerance, after the first cycles from the cold start, where one less accurate ProxQP step
    takes another path); all beat the paper."""
    rng = np.random.default_rng(12)
    # bounds of 10-1000 Nm/rad: most joints at a bound, one optimum the three paths all track (at the softer
    # default bounds more joints are free and a path from a slightly different early step can settle 1 % away)
    fast = RealizedStiffnessQP(10.0, 1000.0, n_arms=2, iterations=1)
    ref = RealizedStiffnessQP(10.0, 1000.0, n_arms=2, iterations=1, solver='proxqp')
    fb = RealizedStiffnessQP(10.0, 1000.0, n_arms=2, iterations=1, max_active_set_iter=0)
    lims = [kin.joint_limits(a) for a in ARMS]
    q = np.stack([lo + 0.5 * (hi - lo) for lo, hi in lims])
    K_d = np.broadcast_to(KD, (2, 6, 6))
    for i in range(60):
        q = q + 0.002 * rng.normal(size=q.shape)
        J = np.stack([kin.chains[a].fk(q[n])[2] for n, a in enumerate(ARMS)])
        e = [stiffness_fit_error(realized_stiffness(J, qp.solve(J, K_d)), KD) for qp in (fast, ref, fb)]
        if i >= 5:
            np.testing.assert_allclose(e[0], e[1], rtol=1e-3)
            np.testing.assert_allclose(e[0], e[2], rtol=1e-3)
        assert np.all(e[0] <= stiffness_fit_error(realized_stiffness(J, joint_stiffness_paper(J, KD, 10.0, 1000.0)),
                                                  KD))
    assert fast.fallbacks == 0 and fast.last_solver == 'active_set'
    assert ref.fallbacks == 0 and ref.last_solver == 'proxqp'
    assert fb.fallbacks > 0


def test_rotate_cycles_while_k_x_adapts_match_the_reference_formulas(kin):
    """During Rotate Eq. (6) changes k_x every cycle; each cycle's desired stiffness, damping (Eqs. (7)-(8) with
    the hand-frame Jacobian), joint stiffness and fit error follow the current k_x, and the arrays returned by
    earlier cycles are not changed afterwards."""
    planner = ImpedancePlanner(kin, ImpedanceConfig(eps_x=0.005, c_x_per_s=500000.0, mapping='paper'))
    kin.update({n: 0.0 for n in kin.joint_names})
    kin.update({'LElbj': -1.1, 'RElbj': -1.3, 'LShSag': -0.5, 'RShSag': -0.3, 'LWrj1': 0.3})
    p, R, _ = kin.hands()
    planner.reset_adaptation()
    outs = []
    for i in range(4):
        desired = {a: (p[n] + (0.01 + 0.01 * i) * R[n][:, 0], R[n]) for n, a in enumerate(ARMS)}
        out = planner.cycle(None, 'rotate', desired)
        K_e = np.diag([out.k_x, 100.0, 100.0, 50.0, 50.0, 50.0])
        np.testing.assert_allclose(out.K_desired, np.stack((K_e, K_e)))
        for n, arm in enumerate(ARMS):
            eJ = rotate_jacobian(R[n], kin.hand_jacobian(arm))
            np.testing.assert_allclose(out.K_joint[n], joint_stiffness_paper(eJ, K_e))
            D_ref = cartesian_damping(K_e, cartesian_inertia(eJ, kin.arm_mass_matrix(arm)), 0.7)
            np.testing.assert_allclose(out.D_desired[n], D_ref, rtol=1e-6, atol=1e-6)
            assert out.fit_error[n] == pytest.approx(
                stiffness_fit_error(realized_stiffness(eJ, out.K_joint[n]), K_e), rel=1e-6)
        outs.append((out.k_x, out.K_desired.copy(), out))
    assert outs[-1][0] > outs[0][0]                        # k_x grew
    for k_x, K_copy, out in outs:
        np.testing.assert_array_equal(out.K_desired, K_copy)   # earlier cycles' outputs untouched
        assert out.K_desired[0, 0, 0] == k_x


@pytest.mark.parametrize('mapping', ['paper', 'realized'])
def test_planner_realized_stiffness_under_load_matches_the_reference(kin, mapping):
    """The cycle's loaded realized stiffness (batched K_g, both frames) equals realized_stiffness(J, K_J, F)
    with the Jacobian and wrench in the frame of K_d."""
    rng = np.random.default_rng(13)
    planner = ImpedancePlanner(kin, ImpedanceConfig(mapping=mapping))
    for phase in ('reach', 'rotate'):
        kin.update({n: rng.uniform(-0.5, 0.5) for n in kin.joint_names})
        w = {a: rng.normal(size=6) * 5.0 for a in ARMS}
        out = planner.cycle(None, phase, wrenches=w)
        _, R, J = kin.hands()
        for n, arm in enumerate(ARMS):
            Jf, F = J[n], w[arm]
            if phase == 'rotate':
                Jf, F = rotate_jacobian(R[n], J[n]), np.concatenate((R[n].T @ F[:3], R[n].T @ F[3:]))
            ref = realized_stiffness(Jf, out.K_joint[n], F)
            assert np.abs(out.K_realized[n] - ref).max() <= 1e-9 * np.abs(ref).max()
            assert np.abs(out.K_realized[n] - realized_stiffness(Jf, out.K_joint[n])).max() > 1e-6
    kin.update({n: 0.0 for n in kin.joint_names})


@pytest.mark.parametrize('k_min', [10.0, 1.0])
def test_realtime_fit_reports_the_stiffness_of_the_bounded_joint_stiffness(kin, k_min):
    """Along a slow random walk (joints at the bounds for k_min = 10, mostly free for k_min = 1) the real-time
    fit stays inside the bounds exactly and its last_realized is the realized stiffness of the joint stiffness
    it returns (no compliance outside the box hidden behind the final clip)."""
    rng = np.random.default_rng(14)
    qp = RealizedStiffnessQP(k_min, 1000.0, n_arms=2, iterations=1)
    q = np.stack([np.array([-0.3, 0.1 * s, 0.0, -1.4, 0.0, 0.0, 0.0]) for s in (1.0, -1.0)])
    K_d = np.broadcast_to(KD, (2, 6, 6))
    for _ in range(40):
        q = q + 2e-3 * rng.normal(size=q.shape)
        J = np.stack([kin.chains[a].fk(q[n])[2] for n, a in enumerate(ARMS)])
        k = qp.solve(J, K_d)
        c = qp._c_prev
        assert np.all(c >= 1.0 / 1000.0) and np.all(c <= 1.0 / k_min)
        for n in range(2):
            ref = realized_stiffness(J[n], k[n])
            assert np.abs(qp.last_realized[n] - ref).max() <= 1e-9 * np.abs(ref).max()
        np.testing.assert_allclose(qp.last_objective, stiffness_fit_error(qp.last_realized, KD) ** 2, rtol=1e-9)
