"""Impedance planning of both arms: paper Sec. III-B, Eqs. (1)-(8), plus the realized-stiffness mapping.

Pure module (no rclpy). Units: translational stiffness [N/m], rotational [Nm/rad], joint stiffness [Nm/rad],
damping [N s/m | Nm s/rad | Nm s/rad (joint)], wrenches [N, Nm], Jacobians as in ``kinematics`` (rows
linear [m/rad] then angular [-]). 6x6 matrices are ordered (x y z | alpha beta gamma).

Sections (grep for them):
* Eq. (1)      :func:`joint_stiffness_paper` - diagonal joint stiffness closest (Frobenius) to J^T K_d J.
* Eqs. (2)-(5) :func:`end_effector_stiffness`, :func:`rotate_jacobian` - the same fit in the hand frame.
* Eq. (6)      :class:`StiffnessUpdateLaw` - the k_x update law shared by both arms.
* Eqs. (7)-(8) :func:`double_diagonalization`, :func:`cartesian_damping`, :func:`joint_damping`.
* Realized stiffness (Chen & Kao 2000, paper ref. [22], Figs. 8-9): :func:`realized_stiffness`,
  :func:`geometric_stiffness`.
* Beyond the paper: :func:`joint_stiffness_realized` / :class:`RealizedStiffnessQP` - bounded QP in joint
  compliances that fits the stiffness the arm actually realizes; :func:`plan_joint_impedance` selects.
  The real-time variant builds each Gauss-Newton step QP (:func:`gauss_newton_step_qp`) and solves it with
  :func:`box_qp_active_set` (batched numpy active set; ProxQP as the reference and fallback).
* Full cycle for both arms: :class:`ImpedancePlanner` (used by impedance_planner_node and the benchmarks).

Speed (the 1 kHz budget): tiny matrices, so the cost is the number of numpy/LAPACK/Pinocchio calls, not flops.
The cycle therefore works on both arms stacked ([2, ...] arrays), calls the LAPACK gufuncs directly, takes
poses, Jacobians in the frame of K_d and M^-1 from Pinocchio in a handful of calls, and skips work that a
cheap exact test shows to be unnecessary (the realized fit's step at a KKT point) -
``test/benchmarks/bench_core_speed.py`` measures it. Where numpy calls still dominated, the work is done by
the compiled kernel ``_cycle_kernel.c`` (``cycle_kernel``: Eq. (1)/(5), Eqs. (7)-(8), the realized stiffness
and fit error, the realized fit's evaluation, restart and KKT test, each one C call), with the numpy code here
as the reference and the fallback (``ImpedanceConfig.backend``; ``test_core_cycle_kernel.py`` compares them).
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from coman_valve_ros import names
from coman_valve_ros.core import cycle_kernel
from coman_valve_ros.core.errors import (InfeasibleStiffness, ModelError, NonFiniteInput, SingularConfiguration,
                                        check_finite)
from coman_valve_ros.core.kinematics import ARMS, DualArmKinematics

# Batched LAPACK gufuncs without numpy.linalg's Python wrappers (about half the cost on 6x6/7x7 stacks, which
# matters at 1 kHz). Failures give NaN instead of LinAlgError; the planner checks its outputs for finiteness.
try:
    from numpy.linalg import _umath_linalg as _ul

    def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return _ul.solve(a, b, signature='dd->d')

    def _inv(a: np.ndarray) -> np.ndarray:
        return _ul.inv(a, signature='d->d')

    def _eigh(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return _ul.eigh_lo(a, signature='d->dd')
except (ImportError, AttributeError):  # pragma: no cover - other numpy layouts
    _solve, _inv, _eigh = np.linalg.solve, np.linalg.inv, np.linalg.eigh

# np.clip's ufunc without the ndarray.clip Python wrapper (bounds broadcast)
_clip = getattr(np, '_core', np).umath.clip
_EYE = {7: np.eye(7), 6: np.eye(6)}
for _e in _EYE.values():
    _e.setflags(write=False)

#: Reach / Grasp / Release / Disengage / Hold: fixed compliant stiffness in torso [N/m x3, Nm/rad x3].
K_FIXED_DEFAULT = (200.0, 200.0, 200.0, 50.0, 50.0, 50.0)
#: Rotate: diagonal stiffness in each hand frame, Eq. (2) [N/m x3, Nm/rad x3]; k_x is adapted by Eq. (6).
K_ROTATE_DEFAULT = (200.0, 100.0, 100.0, 50.0, 50.0, 50.0)
#: joint stiffness bounds per arm joint, shoulder -> wrist (ShSag ShLat ShYaw Elbj ForeArmPlate Wrj1 Wrj2)
#: [Nm/rad]. Lower: from test/benchmarks/bench_sim_joint_impedance_bounds.py, twice (the margin) the softest
#: K whose set-point step the simulated 1 kHz joint impedance settles within 2 s at the planner's damping
#: ratio (1, 0.3 and 0.1 Nm/rad); every K of that sweep (0.1-3000) is stable and passive, so stability is not
#: what bounds it here. Upper: the simulator's stiffness limits where they are lower (WorldConfig.k_max).
K_JOINT_MIN_DEFAULT = (2.0, 2.0, 0.6, 0.6, 0.2, 0.2, 0.2)
K_JOINT_MAX_DEFAULT = (1000.0, 1000.0, 600.0, 600.0, 300.0, 300.0, 300.0)
#: weights of the realized fit per direction of K_d's frame (translation x, y, z [-]; rotation x, y, z
#: [1/m] = 1 / the characteristic length L that makes a rotational stiffness [Nm/rad] comparable with a
#: translational one [N/m]): the fit minimises ||S (K_c - K_d) S||_F with S = diag(weights). Hand y and z
#: (the grasp's constrained directions in Rotate) count twice; rotation at L = 1 m counts little, as the
#: grasp transmits no torque (the hand rolls about the rim). Chosen by measurement: issue 20's closing note.
FIT_WEIGHTS_DEFAULT = (1.0, 2.0, 2.0, 1.0, 1.0, 1.0)
XI_DEFAULT = 0.7              # damping ratio of Eq. (8) [-]
PHASE_ROTATE = 'rotate'
#: the paper's control period [s] (1 kHz): the default time step of one planner cycle (Eq. (6))
PAPER_PERIOD = 1e-3
MAPPINGS = ('paper', 'realized')
BACKENDS = cycle_kernel.BACKENDS


def _fit_weights(weights: np.ndarray | tuple[float, ...]) -> np.ndarray:
    """The realized fit's direction weights ``[6]`` (see :data:`FIT_WEIGHTS_DEFAULT`), checked."""
    w = check_finite('fit_weights', weights)
    if w.shape != (6,) or np.any(w <= 0.0):
        raise InfeasibleStiffness('fit_weights needs 6 positive entries', fit_weights=w.tolist())
    return w


def _as_stiffness_matrix(K: np.ndarray) -> np.ndarray:
    K = np.asarray(K, dtype=float)
    if K.shape[-1:] == (6,) and (K.ndim == 1 or K.shape[-2:] != (6, 6)):
        return K[..., :, None] * np.eye(6)
    return K


def _bounds(k_min: float | np.ndarray, k_max: float | np.ndarray, n: int = 7) -> tuple[np.ndarray, np.ndarray]:
    lo = np.broadcast_to(np.asarray(k_min, dtype=float), (n,))
    hi = np.broadcast_to(np.asarray(k_max, dtype=float), (n,))
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo > 0.0) and np.all(lo <= hi)):
        raise InfeasibleStiffness('joint stiffness bounds must satisfy 0 < k_min <= k_max < inf',
                                  k_min=lo.tolist(), k_max=hi.tolist())
    return lo, hi


# ============================================================================================ Eq. (1)
def joint_stiffness_paper(J: np.ndarray, K_d: np.ndarray, k_min: float | np.ndarray = K_JOINT_MIN_DEFAULT,
                          k_max: float | np.ndarray = K_JOINT_MAX_DEFAULT) -> np.ndarray:
    """Eq. (1) (and Eq. (5) with ``J = eJ``): ``min ||K_J - J^T K_d J||_F`` over diagonal ``K_J`` in bounds.

    The Frobenius norm separates over the entries and the off-diagonal ones do not depend on K_J, so the
    exact minimiser is ``clip(diag(J^T K_d J), k_min, k_max)``.

    Args:
        J: ``[..., 6, 7]`` Jacobian in the frame of ``K_d``.
        K_d: ``[..., 6, 6]`` desired Cartesian stiffness (or its diagonal ``[..., 6]``).
        k_min, k_max: per-joint bounds [Nm/rad] (scalar or ``[7]``).
    Returns:
        ``[..., 7]`` joint stiffness [Nm/rad].
    """
    lo, hi = _bounds(k_min, k_max, J.shape[-1])
    K = np.asarray(K_d, dtype=float)
    if K.shape[-1] == 6 and K.ndim >= 1 and (K.ndim == 1 or K.shape[-2] != 6):
        diag = np.einsum('...ai,...a,...ai->...i', J, K, J)
    else:
        diag = np.einsum('...ai,...ab,...bi->...i', J, K, J)
    return np.clip(diag, lo, hi)


# ======================================================================================= Eqs. (2)-(5)
def end_effector_stiffness(diag6: np.ndarray) -> np.ndarray:
    """Eq. (2): ``eK_cd = diag(k_x, k_y, k_z, k_alpha, k_beta, k_gamma)`` [N/m, Nm/rad] -> ``[6, 6]``."""
    d = check_finite('stiffness diagonal', diag6)
    if d.shape[-1] != 6 or np.any(d < 0.0):
        raise InfeasibleStiffness('end-effector stiffness diagonal must have 6 non-negative entries',
                                  diag=d.tolist())
    return d[..., :, None] * np.eye(6)


def rotate_jacobian(R_hand: np.ndarray, J: np.ndarray) -> np.ndarray:
    """Eqs. (3)-(4): ``eJ = R_hat J`` with ``R_hat = blockdiag(eR_T, eR_T)``, ``eR_T = R_hand^T``.

    Args:
        R_hand: ``[..., 3, 3]`` hand orientation in torso (``tR_e``).
        J: ``[..., 6, 7]`` Jacobian in torso.
    Returns:
        ``[..., 6, 7]`` Jacobian expressed in the hand frame.
    """
    RT = np.swapaxes(R_hand, -1, -2)
    return np.concatenate((RT @ J[..., :3, :], RT @ J[..., 3:, :]), axis=-2)


def rotate_stiffness(R: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Re-express a 6x6 stiffness given in frame e (orientation ``R`` in torso) in torso: R_hat^T K R_hat."""
    Rh = np.zeros(R.shape[:-2] + (6, 6))
    Rh[..., :3, :3] = R
    Rh[..., 3:, 3:] = R
    return Rh @ K @ np.swapaxes(Rh, -1, -2)


# ============================================================================================ Eq. (6)
def x_error(p_d: np.ndarray, R_d: np.ndarray, p_m: np.ndarray) -> float:
    """Signed tracking error ``x_d - x_m`` along the desired hand x axis [m] (input of Eq. (6))."""
    return float(np.asarray(R_d)[:, 0] @ (np.asarray(p_d) - np.asarray(p_m)))


class StiffnessUpdateLaw:
    """Eq. (6): ``e_x = max(|x_dL - x_mL|, |x_dR - x_mR|)``; if ``e_x > eps_x``: ``k_x += c_x e_x``, saturated.

    Both arms share ``k_x``. One :meth:`update` per planner cycle.

    Args:
        k_init: initial k_x [N/m] (the Rotate profile's k_x, 200 N/m in the paper).
        eps_x: dead band on e_x [m].
        c_x: update gain [N/m per m of error per cycle] (choose it with the cycle rate in mind).
        k_max: saturation k_x_max [N/m] (anti wind-up).
    """

    def __init__(self, k_init: float = K_ROTATE_DEFAULT[0], eps_x: float = 0.01, c_x: float = 200.0,
                 k_max: float = 1000.0) -> None:
        for n, v in (('k_init', k_init), ('eps_x', eps_x), ('c_x', c_x), ('k_max', k_max)):
            if not np.isfinite(v) or v < 0.0:
                raise InfeasibleStiffness(f'update law {n} must be finite and >= 0', **{n: v})
        if k_init > k_max:
            raise InfeasibleStiffness('update law needs k_init <= k_max', k_init=k_init, k_max=k_max)
        self.k_init, self.eps_x, self.c_x, self.k_max = float(k_init), float(eps_x), float(c_x), float(k_max)
        self.k_x = self.k_init
        self.e_x = 0.0
        self.adapting = False

    def reset(self, k_init: float | None = None) -> None:
        """Restart at ``k_init`` [N/m] (a new Rotate)."""
        if k_init is not None:
            self.k_init = float(k_init)
        self.k_x, self.e_x, self.adapting = self.k_init, 0.0, False

    def update(self, e_left: float, e_right: float) -> float:
        """One iteration with the hands' x errors ``x_d - x_m`` [m] (signed or absolute). Returns k_x [N/m]."""
        e_l, e_r = float(e_left), float(e_right)
        if not (math.isfinite(e_l) and math.isfinite(e_r)):
            raise NonFiniteInput('update-law errors', (e_left, e_right))
        self.e_x = max(abs(e_l), abs(e_r))
        self.adapting = self.e_x > self.eps_x and self.k_x < self.k_max
        if self.adapting:
            self.k_x = min(self.k_x + self.c_x * self.e_x, self.k_max)
        return self.k_x


# ======================================================================================= Eqs. (7)-(8)
def cartesian_inertia(J: np.ndarray, M: np.ndarray, arm: str = '') -> np.ndarray:
    """Cartesian inertia ``Lambda = (J M^-1 J^T)^-1`` [kg | kg m^2] of ``J [..., 6, n]``, ``M [..., n, n]``.

    Raises SingularConfiguration when J M^-1 J^T is singular (arm at a kinematic singularity).
    """
    C = J @ np.linalg.solve(M, np.swapaxes(J, -1, -2))
    s = np.linalg.eigvalsh(C)
    if np.any(s[..., 0] <= 1e-12 * np.maximum(s[..., -1], 1e-300)):
        raise SingularConfiguration(arm, float(np.min(s[..., 0])), 'J M^-1 J^T is singular')
    return np.linalg.inv(C)


def double_diagonalization(K_d: np.ndarray, Lambda: np.ndarray, arm: str = '') -> tuple[np.ndarray, np.ndarray]:
    """Eq. (7): ``K_d = Q B Q^T`` with ``Lambda = Q Q^T`` (Albu-Schaeffer et al. 2007, ref. [26]).

    Q is non-singular, B diagonal (the squared natural frequencies [1/s^2] of the decoupled modes).
    Computed as ``Lambda = L L^T`` (Cholesky), ``L^-1 K_d L^-T = V B V^T`` (eigen), ``Q = L V``.

    Returns:
        ``(Q [..., 6, 6], B [..., 6])``.
    """
    K = _as_stiffness_matrix(K_d)
    try:
        L = np.linalg.cholesky(Lambda)
    except np.linalg.LinAlgError as exc:
        raise SingularConfiguration(arm, 0.0, 'Cartesian inertia is not positive definite') from exc
    Li = np.linalg.inv(L)
    B, V = np.linalg.eigh(Li @ K @ np.swapaxes(Li, -1, -2))
    if np.any(B < 0.0):
        raise InfeasibleStiffness('desired stiffness is not positive semi-definite', eigenvalues=B.tolist())
    return L @ V, B


def cartesian_damping(K_d: np.ndarray, Lambda: np.ndarray, xi: float | np.ndarray = XI_DEFAULT) -> np.ndarray:
    """Eq. (8): ``D_d = 2 Q D_xi B^(1/2) Q^T`` with Q, B of Eq. (7) and ``D_xi = diag(xi)``.

    In the decoupled coordinates (``Q^-1 (.) Q^-T``) the inertia is I, the stiffness B and the damping
    ``2 xi sqrt(B)``: every mode is damped with ratio xi.

    Args:
        K_d: ``[..., 6, 6]`` (or diagonal ``[..., 6]``) stiffness; Lambda: ``[..., 6, 6]`` Cartesian inertia,
        both in the same frame. xi: damping ratio (scalar or ``[6]``) [-].
    Returns:
        ``[..., 6, 6]`` damping [N s/m | Nm s/rad].
    """
    Q, B = double_diagonalization(K_d, Lambda)
    return 2.0 * (Q * (np.asarray(xi, dtype=float) * np.sqrt(B))[..., None, :]) @ np.swapaxes(Q, -1, -2)


def cartesian_damping_from_mobility(K_d: np.ndarray, Lambda_inv: np.ndarray, xi: float | np.ndarray = XI_DEFAULT,
                                    max_modal_mass: float = 1.0e3) -> np.ndarray:
    """Eq. (8) from the *inverse* Cartesian inertia ``Lambda^-1 = J M^-1 J^T`` (no inversion of a possibly
    singular matrix; the fast, singularity-tolerant form used by :class:`ImpedancePlanner`).

    With ``K_d = L L^T`` and ``L^T Lambda^-1 L = W S W^T``: ``Q = L W S^-1/2``, ``B = S``, so
    ``D_d = 2 xi L W S^-1/2 W^T L^T``. Modal masses are capped at ``max_modal_mass`` [kg] (S >= B_min) so the damping
    stays bounded at a singularity. Requires K_d positive definite.
    """
    K = _as_stiffness_matrix(K_d)
    try:
        L = np.linalg.cholesky(K)
    except np.linalg.LinAlgError as exc:
        raise InfeasibleStiffness('desired stiffness must be positive definite') from exc
    S, W = np.linalg.eigh(np.swapaxes(L, -1, -2) @ Lambda_inv @ L)
    # S_i = k_i / m_i in the modal coordinates; cap the mass m_i = k_i / S_i  <=>  S_i >= k_min / max_modal_mass.
    kmin = np.linalg.eigvalsh(K)[..., :1]
    S = np.maximum(S, kmin / max_modal_mass)
    LW = L @ W
    return 2.0 * (LW * (np.asarray(xi, dtype=float) / np.sqrt(S))[..., None, :]) @ np.swapaxes(LW, -1, -2)


def joint_damping(J: np.ndarray, D_d: np.ndarray, d_min: float = 0.0, d_max: float = np.inf) -> np.ndarray:
    """Cartesian damping projected into joint space with the congruence ``J^T D_d J`` and reduced to its
    diagonal, the only form the per-joint (DSP) impedance controllers accept.

    Args:
        J: ``[..., 6, 7]`` Jacobian in the frame of ``D_d``; D_d: ``[..., 6, 6]`` [N s/m | Nm s/rad].
        d_min, d_max: joint damping bounds [Nm s/rad].
    Returns:
        ``[..., 7]`` joint damping [Nm s/rad].
    """
    return np.clip(np.einsum('...ai,...ab,...bi->...i', J, D_d, J), d_min, d_max)


# ============================================================================ realized stiffness [22]
def geometric_stiffness(J: np.ndarray, wrench: np.ndarray) -> np.ndarray:
    """``K_g = (dJ^T/dq) F`` (Chen & Kao 2000) of a serial chain of revolute joints, from J alone.

    With columns ``J_i = [z_i x (p - o_i); z_i]`` ordered base -> tip: for ``j <= i``, joint j rotates both z_i
    and p - o_i, so ``dJ_i/dq_j = [z_j x Jv_i; z_j x z_i]``; for ``j > i``, ``dJ_i/dq_j = [z_i x Jv_j; 0]``.

    Args:
        J: ``[..., 6, n]`` Jacobian (any fixed frame); wrench: ``[..., 6]`` = ``[f; m]`` [N, Nm] in the same frame,
            moment about the hand origin: the EXTERNAL wrench the environment applies to the hand (the load the
            joint springs hold: ``K_J (q - q0) = J^T F`` at equilibrium). With this sign
            ``K_J = J^T K_c J + K_g`` gives the stiffness ``K_c = dF/dx`` felt by whoever displaces the hand
            (checked against a quasi-static equilibrium of the loaded spring arm in the tests).
    Returns:
        ``[..., n, n]`` [Nm/rad].
    """
    F = np.asarray(wrench, dtype=float)
    Jv, Z = J[..., :3, :], J[..., 3:, :]
    fxZ = np.cross(F[..., None, :3], np.swapaxes(Z, -1, -2))          # [..., n, 3]: f x z_j
    mxZ = np.cross(F[..., None, 3:], np.swapaxes(Z, -1, -2))          # m x z_j
    A = np.swapaxes(Jv, -1, -2) @ np.swapaxes(fxZ, -1, -2)            # A_ij = Jv_i . (f x z_j) = f . (z_j x Jv_i)
    Bm = np.swapaxes(Z, -1, -2) @ np.swapaxes(mxZ, -1, -2)           # B_ij = z_i . (m x z_j) = m . (z_j x z_i)
    n = J.shape[-1]
    low = np.tril(np.ones((n, n), bool))
    return np.where(low, A + Bm, np.swapaxes(A, -1, -2))


def realized_stiffness(J: np.ndarray, K_J: np.ndarray, wrench: np.ndarray | None = None,
                       dJ: np.ndarray | None = None, K_g: np.ndarray | None = None) -> np.ndarray:
    """Cartesian stiffness the arm realizes (conservative congruence transformation, Chen & Kao 2000).

    ``K_J = J^T K_c J + K_g`` with ``K_g = (dJ^T/dq) F``. For a redundant arm (n > m) whose self-motion is
    free (no null-space stiffness other than the joint springs) the Cartesian stiffness is
    ``K_c = (J (K_J - K_g)^-1 J^T)^-1``; for n = m it equals ``J^-T (K_J - K_g) J^-1``.

    Args:
        J: ``[..., m, n]`` Jacobian (m <= n) in the frame of the result.
        K_J: ``[..., n]`` diagonal or ``[..., n, n]`` joint stiffness [Nm/rad].
        wrench: ``[..., 6]`` F = external wrench on the hand (see :func:`geometric_stiffness`) [N, Nm], same frame
            as J (m = 6). None = no load.
        dJ: optional ``[..., n, m, n]`` with ``dJ[..., j, :, :] = dJ/dq_j`` (overrides the revolute formula).
        K_g: optional precomputed geometric term ``[..., n, n]``.
    Returns:
        ``[..., m, m]`` [N/m | N/rad ; Nm/m | Nm/rad].
    """
    K = np.asarray(K_J, dtype=float)
    if K.shape[-1:] == (J.shape[-1],) and (K.ndim == 1 or K.shape[-2:] != (J.shape[-1],) * 2):
        K = K[..., :, None] * np.eye(J.shape[-1])
    if K_g is None and dJ is not None and wrench is not None:
        K_g = np.einsum('...jai,...a->...ij', dJ, np.asarray(wrench, dtype=float))
    elif K_g is None and wrench is not None:
        K_g = geometric_stiffness(J, wrench)
    if K_g is not None:
        K = K - K_g
    try:
        C = J @ np.linalg.solve(K, np.swapaxes(J, -1, -2))
        return np.linalg.inv(C)
    except np.linalg.LinAlgError as exc:
        raise SingularConfiguration('', 0.0, 'J (K_J - K_g)^-1 J^T is singular') from exc


def stiffness_fit_error(K_real: np.ndarray, K_des: np.ndarray) -> np.ndarray:
    """Relative Frobenius error ``||K_real - K_des||_F / ||K_des||_F`` [-]."""
    K_des = _as_stiffness_matrix(K_des)
    return np.linalg.norm(K_real - K_des, axis=(-2, -1)) / np.linalg.norm(K_des, axis=(-2, -1))


# ======================================================================= beyond the paper: realized fit
# A redundant arm with diagonal joint stiffness realizes K_c(c) = (J diag(c) J^T)^-1 (c = 1/k, joint
# compliances [rad/Nm]), not J^T K_d J. We minimise the error that matters,
#     f(c) = ||K_c(c) - K_d||_F^2 / ||K_d||_F^2   s.t.  1/k_max <= c <= 1/k_min,
# by Gauss-Newton: dK_c/dc_i = -w_i w_i^T with w_i = K_c j_i, so each step is a bounded QP in c
#     min ||r - sum_i (c_i' - c_i) w_i w_i^T||^2,  r = K_c(c) - K_d,
# whose Hessian is (W^T W) o (W^T W) - solved with ProxQP, warm-started, followed by a backtracking line
# search on the true f. It starts from the better of the paper's solution (Eq. (1)) and the previous
# solution, so it is never worse than the paper's mapping.
def _realized_objective(J: np.ndarray, c: np.ndarray, K_d: np.ndarray, nrm2: np.ndarray) -> np.ndarray:
    try:
        Kc = np.linalg.inv((J * c[..., None, :]) @ np.swapaxes(J, -1, -2))
    except np.linalg.LinAlgError:
        return np.full(c.shape[:-1], np.inf)
    return np.sum((Kc - K_d) ** 2, axis=(-2, -1)) / nrm2


def _gauss_newton_qp(J: np.ndarray, c: np.ndarray, K_d: np.ndarray, nrm2: np.ndarray,
                     c_scale: float) -> tuple[np.ndarray, np.ndarray]:
    """QP terms ``(P, g)`` of one Gauss-Newton step in the scaled absolute variable ``x = c' / c_scale``."""
    Kc = np.linalg.inv((J * c[..., None, :]) @ np.swapaxes(J, -1, -2))
    W = Kc @ J                                            # columns w_i = K_c j_i
    G = np.swapaxes(W, -1, -2) @ W
    H = 2.0 * (G * G) / nrm2[..., None, None]
    r = Kc - K_d
    lin = -2.0 * np.einsum('...ai,...ab,...bi->...i', W, r, W) / nrm2[..., None]
    g = lin - np.einsum('...ij,...j->...i', H, c)
    H, g = H * c_scale ** 2, g * c_scale
    # Normalise (same minimiser) so ProxQP's absolute tolerances mean the same near singularities,
    # where K_c and hence H grow by orders of magnitude.
    s = np.max(np.diagonal(H, axis1=-2, axis2=-1), axis=-1)[..., None]
    s = np.where(s > 0.0, s, 1.0)
    return H / s[..., None], g / s


def _line_search(J: np.ndarray, c: np.ndarray, c_new: np.ndarray, K_d: np.ndarray, nrm2: np.ndarray,
                 f0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Backtracking on the true objective (alpha = 1, 1/2, 1/4, 1/8; keep c if none improves)."""
    best_c, best_f = c.copy(), f0.copy()
    alpha = 1.0
    for _ in range(4):
        cand = c + alpha * (c_new - c)
        f = _realized_objective(J, cand, K_d, nrm2)
        better = f < best_f
        best_c = np.where(better[..., None], cand, best_c)
        best_f = np.where(better, f, best_f)
        if np.all(better | (best_f < f0)):
            break
        alpha *= 0.5
    return best_c, best_f


def joint_stiffness_realized(J: np.ndarray, K_d: np.ndarray, k_min: float | np.ndarray = K_JOINT_MIN_DEFAULT,
                             k_max: float | np.ndarray = K_JOINT_MAX_DEFAULT, warm_start: np.ndarray | None = None,
                             solver: str = 'proxqp', iterations: int = 15, tol: float = 1e-10,
                             weights: np.ndarray | tuple[float, ...] | None = None) -> np.ndarray:
    """Beyond the paper: diagonal joint stiffness whose *realized* Cartesian stiffness
    ``(J K_J^-1 J^T)^-1`` best matches ``K_d`` (relative Frobenius error), by Gauss-Newton steps, each a
    bounded QP in joint compliances solved through qpsolvers (default ProxQP), warm-started.

    Args:
        J: ``[6, 7]`` Jacobian in the frame of K_d; K_d: ``[6, 6]`` or ``[6]`` desired stiffness.
        k_min, k_max: joint stiffness bounds [Nm/rad]; warm_start: previous joint stiffness [Nm/rad]
            (the better of it and the paper's Eq. (1) solution starts the iterations).
        iterations: maximum Gauss-Newton steps; tol: stop when f decreases by less than this.
        weights: ``[6]`` per direction of K_d's frame (see :data:`FIT_WEIGHTS_DEFAULT`): the error minimised
            is that of ``S K S``, ``S = diag(weights)``; None = unweighted.
    Returns:
        ``[7]`` joint stiffness [Nm/rad].
    """
    import qpsolvers  # local: only this path needs it

    lo, hi = _bounds(k_min, k_max, J.shape[-1])
    K = _as_stiffness_matrix(K_d)
    J = check_finite('Jacobian', J)
    if weights is not None:   # S K_c S = ((S^-1 J) C (S^-1 J)^T)^-1: the plain fit of scaled data
        w = _fit_weights(weights)
        J, K = J / w[:, None], K * (w[:, None] * w[None, :])
    nrm2 = np.asarray(np.sum(K ** 2))
    c_scale = float(1.0 / np.min(lo))
    lb, ub = 1.0 / (hi * c_scale), 1.0 / (lo * c_scale)
    c = 1.0 / joint_stiffness_paper(J, K, lo, hi)
    f = _realized_objective(J, c, K, nrm2)
    if warm_start is not None:
        c_w = 1.0 / np.clip(np.asarray(warm_start, dtype=float), lo, hi)
        f_w = _realized_objective(J, c_w, K, nrm2)
        if f_w < f:
            c, f = c_w, f_w
    for _ in range(iterations):
        P, g = _gauss_newton_qp(J, c, K, nrm2, c_scale)
        x = qpsolvers.solve_qp(P, g, lb=lb, ub=ub, solver=solver, initvals=c / c_scale, eps_abs=1e-10,
                               eps_rel=0.0)
        if x is None or not np.all(np.isfinite(x)):  # retry cold with a looser tolerance
            x = qpsolvers.solve_qp(P, g, lb=lb, ub=ub, solver=solver, eps_abs=1e-7, eps_rel=0.0)
        if x is None or not np.all(np.isfinite(x)):
            break  # keep the best iterate so far (never worse than the start)
        c_new, f_new = _line_search(J, c, np.clip(x * c_scale, lb * c_scale, ub * c_scale), K, nrm2, f)
        done = f - f_new < tol
        c, f = c_new, f_new
        if done:
            break
    return np.clip(1.0 / c, lo, hi)


def _load_fit_objective(J: np.ndarray, k: np.ndarray, K_d: np.ndarray, K_g: np.ndarray,
                        W2: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Per arm ``f = ||W2 o (K_c - K_d)||_F^2`` with ``K_c = (J (diag(k) - K_g)^-1 J^T)^-1``, and ``(A^-1, K_c)``
    (None where not defined). ``f`` is inf for an arm whose ``diag(k) - K_g`` is not positive definite: under
    that load the arm would not be statically stable."""
    n = J.shape[0]
    A = -K_g.copy()
    A.reshape(n, -1)[:, ::8] += k
    f = np.full(n, np.inf)
    try:
        ok = np.all(np.linalg.eigvalsh(0.5 * (A + A.transpose(0, 2, 1))) > 0.0, axis=1)
    except np.linalg.LinAlgError:       # non-finite data
        return f, None, None
    if not ok.any():
        return f, None, None
    with np.errstate(invalid='ignore', divide='ignore', over='ignore'):
        try:
            A_inv = np.linalg.inv(np.where(ok[:, None, None], A, np.eye(7)))
            K_c = np.linalg.inv(J @ A_inv @ J.transpose(0, 2, 1))
        except np.linalg.LinAlgError:
            return f, None, None
        f = np.where(ok, np.sum(((K_c - K_d) * W2) ** 2, axis=(1, 2)), np.inf)
    return np.where(np.isfinite(f), f, np.inf), A_inv, K_c


def refine_under_load(J: np.ndarray, K_d: np.ndarray, K_g: np.ndarray, k0: np.ndarray, k_min: np.ndarray,
                      k_max: np.ndarray, weights: np.ndarray | None = None, iterations: int = 2,
                      k_alt: np.ndarray | None = None) -> np.ndarray:
    """Beyond the paper: the joint stiffness ``[n, 7]`` [Nm/rad] whose realized stiffness UNDER THE MEASURED LOAD,
    ``(J (diag(k) - K_g)^-1 J^T)^-1`` (Chen & Kao, :func:`realized_stiffness` with the wrench), fits ``K_d``.

    The realized fit (:class:`RealizedStiffnessQP`) matches the unloaded ``(J diag(k)^-1 J^T)^-1``; with joints
    of 0.2-2 Nm/rad a contact load of a few N x 0.1-0.4 m levers (K_g) is of the same size, so the arm under load
    realizes something else. From ``k0`` (that fit's answer) a few Gauss-Newton steps in the joint compliances
    1/k: the derivative of K_c along k_i is ``u_i v_i^T`` with ``u_i = K_c J A^-1 e_i``,
    ``v_i^T = e_i^T A^-1 J^T K_c`` (A = diag(k) - K_g); each step a bounded QP (:func:`box_qp_active_set`) and a
    backtracking line search on the true objective; a step that would leave A not positive definite is refused.
    Never worse than ``k0``; when the arm is not stable under the load at ``k0``, its joints are first stiffened
    to the Gershgorin bound of A (positive definite from there).

    Args:
        J: ``[n, 6, 7]`` Jacobians in the frame of K_d; K_d: ``[n, 6, 6]``; K_g: ``[n, 7, 7]`` [Nm/rad]
            (:func:`geometric_stiffness` of the wrench in that frame); k0: ``[n, 7]``; k_min, k_max: ``[7]``.
        weights: ``[6]`` per direction of K_d's frame (see :data:`FIT_WEIGHTS_DEFAULT`), None = unweighted.
        iterations: Gauss-Newton steps.
        k_alt: another start ``[n, 7]`` (e.g. the previous cycle's answer): per arm the better of it and k0.
    """
    w = np.ones(6) if weights is None else _fit_weights(weights)
    W2 = w[:, None] * w[None, :]
    k = np.clip(np.asarray(k0, dtype=float), k_min, k_max)
    f, A_inv, K_c = _load_fit_objective(J, k, K_d, K_g, W2)
    if k_alt is not None:
        k_b = np.clip(np.asarray(k_alt, dtype=float), k_min, k_max)
        f_b, A_b, K_b = _load_fit_objective(J, k_b, K_d, K_g, W2)
        pick = f_b < f
        if pick.any() and A_b is not None and K_b is not None:
            k, f = np.where(pick[:, None], k_b, k), np.where(pick, f_b, f)
            A_inv = A_b if A_inv is None else np.where(pick[:, None, None], A_b, A_inv)
            K_c = K_b if K_c is None else np.where(pick[:, None, None], K_b, K_c)
    if not np.isfinite(f).all():
        # Not stable under this load (soft joints, a load on long levers): first stiffen each joint of such an
        # arm to the Gershgorin bound of diag(k) - K_g (positive definite from there), then fit.
        S = 0.5 * (K_g + K_g.transpose(0, 2, 1))
        off = np.sum(np.abs(S), axis=2) - np.abs(np.diagonal(S, axis1=1, axis2=2))
        need = np.diagonal(S, axis1=1, axis2=2) + off + 0.05 * np.maximum(k_min, 1.0)
        k = np.where(np.isfinite(f)[:, None], k, np.clip(np.maximum(k, need), k_min, k_max))
        f, A_inv, K_c = _load_fit_objective(J, k, K_d, K_g, W2)
    n = k.shape[0]
    for _ in range(iterations):
        if A_inv is None or K_c is None or not np.isfinite(f).any():
            break
        P = K_c @ J @ A_inv                                    # [n, 6, 7]: column i = u_i
        Q = A_inv @ J.transpose(0, 2, 1) @ K_c                 # [n, 7, 6]: row i = v_i^T
        # In joint compliances c = 1/k, as the unloaded fit (K_c^-1 is linear in them there, and nearly so under
        # a load): dK_c/dc_i = -k_i^2 dK_c/dk_i.
        M = (P.transpose(0, 2, 1)[:, :, :, None] * Q[:, :, None, :]) * W2   # [n, 7, 6, 6]: W2 o dK_c/dk_i
        Jr = M.reshape(n, 7, 36) * (-k * k)[:, :, None]
        r = ((K_c - K_d) * W2).reshape(n, 36, 1)
        H = Jr @ Jr.transpose(0, 2, 1)
        g = (Jr @ r)[:, :, 0]
        scale = np.maximum(np.max(np.diagonal(H, axis1=1, axis2=2), axis=1), 1e-300)[:, None]
        c = 1.0 / k
        # (a little Levenberg damping: a joint that hardly moves the hand makes H singular)
        Hs = H / scale[:, :, None] + 1e-9 * np.eye(7)
        delta, _, bad = box_qp_active_set(Hs, -g / scale, 1.0 / k_max - c, 1.0 / k_min - c, 30)
        if bad is not None:
            delta = np.where(bad[:, None], 0.0, delta)
        delta = np.where(np.isfinite(f)[:, None] & np.isfinite(delta), delta, 0.0)
        improved = np.zeros(n, bool)
        for alpha in (1.0, 0.5, 0.25, 0.125):
            cand = np.clip(1.0 / np.maximum(c + alpha * delta, 1e-12), k_min, k_max)
            f_c, A_c, K_cc = _load_fit_objective(J, cand, K_d, K_g, W2)
            better = (f_c < f) & ~improved
            if better.any() and A_c is not None and K_cc is not None:
                k = np.where(better[:, None], cand, k)
                f = np.where(better, f_c, f)
                A_inv = np.where(better[:, None, None], A_c, A_inv)
                K_c = np.where(better[:, None, None], K_cc, K_c)
                improved |= better
            if improved.all():
                break
        if not improved.any():
            break
    return k


def _fro2(A: np.ndarray) -> np.ndarray:
    """Squared Frobenius norms of a stack ``[n, a, b]`` -> ``[n]`` (one matmul, cheaper than einsum)."""
    n = A.shape[0]
    v = A.reshape(n, 1, -1)
    return (v @ v.reshape(n, -1, 1)).reshape(n)


def gauss_newton_gradient(J: np.ndarray, K_c: np.ndarray, dK: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear term of the Gauss-Newton step QP of the realized fit (see :func:`gauss_newton_step_qp`):
    ``(W [n, 6, 7] with columns w_i = K_c j_i, lin [n, 7] with lin_i = w_i^T (K_c - K_d) w_i)``."""
    W = K_c @ J
    return W, np.add.reduce(W * (dK @ W), 1)


def gauss_newton_hessian(W: np.ndarray) -> np.ndarray:
    """Hessian of the Gauss-Newton step QP: ``H = (W^T W) o (W^T W)`` ``[n, 7, 7]`` (PSD, a Hadamard square)."""
    G = W.transpose(0, 2, 1) @ W
    return G * G


def gauss_newton_step_qp(J: np.ndarray, K_c: np.ndarray, dK: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Build the Gauss-Newton step of the realized fit at compliances c: the QP in the step ``delta = c' - c``
    [rad/Nm]

        min 0.5 delta^T H delta - lin^T delta,   H = (W^T W) o (W^T W),  lin_i = w_i^T (K_c - K_d) w_i,

    with ``w_i = K_c j_i`` (so ``dK_c/dc_i = -w_i w_i^T``); this is ``||K_c(c) - K_d - sum_i delta_i
    dK_c/dc_i||_F^2 / 2`` up to a constant. The predicted decrease of ``||K_c - K_d||_F^2`` is
    ``2 lin.delta - delta^T H delta``.

    Args:
        J: ``[n, 6, 7]`` Jacobians; K_c: ``[n, 6, 6]`` realized stiffness at c; dK: ``K_c - K_d``.
    Returns:
        ``(H [n, 7, 7], lin [n, 7])``.
    """
    W, lin = gauss_newton_gradient(J, K_c, dK)
    return gauss_newton_hessian(W), lin


def box_qp_active_set(H: np.ndarray, lin: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                      max_iter: int = 10) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Solve ``min 0.5 x^T H x - lin^T x  s.t.  lo <= x <= hi`` for a stack of small dense QPs at once, by a
    primal-dual active-set method (Hintermueller, Ito & Kunisch 2002, the semismooth Newton method for box
    constraints) in numpy.

    From ``x = 0`` (the previous compliances: the warm start of the real-time iteration; returned at once if
    it already satisfies the KKT conditions) each iteration predicts the bound-active set from the
    Jacobi-scaled projected point ``z = x - (H x - lin) / diag(H)``,
    solves the equality-constrained QP with those variables at their bounds (one batched solve), and stops
    when the prediction repeats: then x satisfies the KKT conditions exactly (free variables inside the box
    with zero gradient, fixed ones at a bound with the gradient pushing outward), up to rounding.

    Args:
        H: ``[n, m, m]`` symmetric positive definite; lin: ``[n, m]``; lo, hi: ``[n, m]`` with lo <= hi.
        max_iter: solves before giving up (the set changes at least once per iteration).
    Returns:
        ``(x [n, m], mu [n, m] = H x - lin (the gradient at x), converged)``: ``converged`` is None when all
        QPs converged, else ``[n]`` bool; a QP that has not converged (or has non-finite data) is marked False
        and its x is the last iterate, not to be used.
    """
    # A singular subsystem (aligned joint axes at a singular configuration) gives NaN, which never passes the
    # convergence test (the caller then falls back): no LAPACK warning for it.
    with np.errstate(invalid='ignore', divide='ignore'):
        return _box_qp_pdas(H, lin, lo, hi, max_iter)


def _box_qp_pdas(H: np.ndarray, lin: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                 max_iter: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    n, m = lin.shape
    eye = _EYE[m] if m in _EYE else np.eye(m)
    lin_ = lin[:, :, None]                                  # columns: matmul/solve without reshapes
    lo_, hi_ = lo[:, :, None], hi[:, :, None]
    idH = 1.0 / H.reshape(n, m * m)[:, ::m + 1, None]        # 1 / diag(H)
    z = lin_ * idH                                          # from x = 0, where the gradient is -lin
    cl = _clip(z, lo_, hi_)
    if np.count_nonzero(cl) == 0:  # the projected step from 0 is 0: x = 0 satisfies the KKT conditions
        return cl[:, :, 0], -lin, None
    fixed = cl != z                                         # predicted at a bound (NaN: never converges)
    key = np.where(fixed, cl, np.inf)                       # the predicted set: bound value, inf = free
    same = None
    if max_iter < 1:
        return cl[:, :, 0], -lin, np.zeros(n, bool)
    for _ in range(max_iter):
        nf = np.count_nonzero(fixed)
        if nf == 0:
            x = _solve(H, lin_)
        elif nf == n * m:
            x = np.where(fixed, cl, 0.0)
        else:  # equality-constrained QP: fixed rows/columns replaced by identity rows, x_fixed on the right
            xf = np.where(fixed, cl, 0.0)
            x = _solve(np.where(fixed | fixed.transpose(0, 2, 1), eye, H), np.where(fixed, xf, lin_ - H @ xf))
        mu = H @ x - lin_
        z = x - mu * idH
        cl = _clip(z, lo_, hi_)
        fixed = cl != z
        key_new = np.where(fixed, cl, np.inf)
        same = key_new == key
        if np.count_nonzero(same) == n * m:  # (count_nonzero: the cheapest reduction of a small bool array)
            return x[:, :, 0], mu[:, :, 0], None
        key = key_new
    conv = np.zeros(n, bool) if same is None else same.all(axis=(1, 2))
    return x[:, :, 0], mu[:, :, 0], conv


class _FitPoint:
    """A point of the realized fit's iteration (see :meth:`RealizedStiffnessQP.solve`): compliances ``c``
    ``[n, 7]`` [rad/Nm], realized stiffness ``Kc`` and ``dK = Kc - K_d``, squared relative error ``f`` (None:
    not computed yet), the step QP's ``grad = (W, lin)`` if known, ``done`` (KKT point: no step to take) and
    ``kernel`` = ``(c, output block, its address)`` when the compiled kernel evaluated it."""

    __slots__ = ('c', 'Kc', 'dK', 'f', 'grad', 'done', 'kernel')

    def __init__(self, c: np.ndarray, Kc: np.ndarray, dK: np.ndarray, f: np.ndarray | None,
                 grad: tuple[np.ndarray, np.ndarray] | None, done: bool, kernel: tuple | None) -> None:
        self.c, self.Kc, self.dK, self.f, self.grad, self.done, self.kernel = c, Kc, dK, f, grad, done, kernel


class RealizedStiffnessQP:
    """The realized-stiffness fit of :func:`joint_stiffness_realized` for both arms as a warm-started real-time
    iteration - the fast path of the 1 kHz cycle.

    Each :meth:`solve` runs ``iterations`` Gauss-Newton steps from the previous cycle's solution (as the
    configuration changes slowly between cycles, the solution keeps tracking the optimum). Each step: build the
    bounded QP in the step of the joint compliances (:func:`gauss_newton_step_qp`); stop if the current
    compliances already satisfy its KKT conditions (the common case: all joints at a stiffness bound); else
    solve it exactly with the batched active-set method :func:`box_qp_active_set` (both arms in a few numpy
    calls), then backtrack on the true objective (alpha = 1, 1/2, 1/4, 1/8; an arm keeps its compliances if
    none lowers it). If the active-set method does not converge within ``max_active_set_iter`` for an arm
    (degenerate or cycling active sets: one step in the 20000 realized-fit cycles of the speed benchmark),
    that arm's step comes from the reference solver, a persistent warm-started ProxQP dense problem
    (``fallbacks`` counts these steps; ``last_solver`` says which solver made the last step);
    ``solver='proxqp'`` uses the reference solver for every step. On the first call, after :meth:`reset` and
    every ``paper_check_every`` calls it starts from the better of the previous solution and the paper's
    Eq. (1) solution, so it cannot drift into something worse than the paper's mapping.

    Args:
        k_min, k_max: joint stiffness bounds [Nm/rad] (scalar or ``[7]``); n_arms: 1 or 2.
        iterations: Gauss-Newton steps per :meth:`solve`; eps_abs: ProxQP tolerance (fallback, scaled QP).
        max_active_set_iter: active-set solves per step before the fallback; solver: 'active_set' | 'proxqp'.
        use_kernel: evaluate the fit at the previous solution (and its KKT test) in the compiled kernel
            (``cycle_kernel``) when it is built; False: numpy only.
    """

    def __init__(self, k_min: float | np.ndarray = K_JOINT_MIN_DEFAULT, k_max: float | np.ndarray = K_JOINT_MAX_DEFAULT,
                 n_arms: int = 2, iterations: int = 1, eps_abs: float = 1e-6, paper_check_every: int = 10,
                 max_active_set_iter: int = 10, solver: str = 'active_set', use_kernel: bool = True) -> None:
        if solver not in ('active_set', 'proxqp'):
            raise ValueError(f"solver must be 'active_set' or 'proxqp', got {solver!r}")
        self.solver = solver
        self.lo, self.hi = _bounds(k_min, k_max)
        self.n_arms = n_arms
        self.iterations = int(iterations)
        self.max_active_set_iter = int(max_active_set_iter)
        self.c_scale = float(1.0 / np.min(self.lo))
        self._c_lo, self._c_hi = 1.0 / self.hi, 1.0 / self.lo   # compliance bounds [rad/Nm]
        self._eps_abs = float(eps_abs)
        self._proxqp = None                                      # built on the first fallback
        self._c_prev: np.ndarray | None = None
        self._box: tuple[np.ndarray, np.ndarray] | None = None
        self._calls = 0
        self.paper_check_every = int(paper_check_every)
        self._arm_idx = np.arange(n_arms)
        self.fallbacks = 0
        self.last_solver = ''
        self.last_status = None
        self.last_realized: np.ndarray | None = None
        self._dK: np.ndarray | None = None
        self._f: np.ndarray | None = None
        self._nrm2: np.ndarray | None = None
        self._point = cycle_kernel.load_realized_point() if use_kernel else None
        self._start = cycle_kernel.load_realized_start() if use_kernel else None
        if self._point is not None:
            self._c_lo, self._c_hi = np.ascontiguousarray(self._c_lo), np.ascontiguousarray(self._c_hi)
            self.lo, self.hi = np.ascontiguousarray(self.lo, dtype=float), np.ascontiguousarray(self.hi, dtype=float)
            self._c_bounds_ptr = (self._c_lo.ctypes.data, self._c_hi.ctypes.data)
            self._k_bounds_ptr = (self.lo.ctypes.data, self.hi.ctypes.data)
            self._point_pool = cycle_kernel.BlockPool(cycle_kernel.realized_point_size(n_arms))
        self._k_pool = cycle_kernel.BlockPool(7 * n_arms)
        #: the array last returned by :meth:`solve` and its address (for the compiled planner core)
        self.last_k: np.ndarray | None = None
        self.last_k_ptr = 0
        self._addr_cache: dict[str, tuple[np.ndarray, int]] = {}

    def _kernel_result(self, res: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(K_c, dK, f) views of a ``cvr_realized_point`` / ``_start`` output block."""
        na = self.n_arms
        m = na * 36
        return res[:m].reshape(na, 6, 6), res[m:2 * m].reshape(na, 6, 6), res[na * 121:na * 122]

    def _kernel_grad(self, res: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(W, lin) views of the same block: the step QP's terms."""
        na = self.n_arms
        return res[na * 72:na * 114].reshape(na, 6, 7), res[na * 114:na * 121].reshape(na, 7)

    def _addr(self, slot: str, a: np.ndarray) -> int:
        """Address of ``a``'s data, cached while ``slot`` holds the same array (the lookup costs ~1.5 us)."""
        hit = self._addr_cache.get(slot)
        if hit is not None and hit[0] is a:
            return hit[1]
        ptr = a.ctypes.data
        self._addr_cache[slot] = (a, ptr)
        return ptr

    def reset(self) -> None:
        """Forget the previous solution (e.g. after a jump in configuration or a profile change)."""
        self._c_prev = None
        self._box = None
        self._calls = 0

    def _proxqp_step(self, H: np.ndarray, lin: np.ndarray, c: np.ndarray) -> np.ndarray:
        """The reference solver: the same QP for all arms as one block-diagonal ProxQP problem in the scaled
        absolute variable ``x = c' / c_scale`` (trace-normalised, fixed box), warm-started. Returns delta."""
        import proxsuite

        na, cs = self.n_arms, self.c_scale
        if self._proxqp is None:
            n = 7 * na
            qp = proxsuite.proxqp.dense.QP(n, 0, 0, True)
            qp.settings.eps_abs = self._eps_abs
            qp.settings.eps_rel = 0.0
            qp.settings.verbose = False
            qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            P = np.zeros((n, n))
            st = P.strides
            blocks = np.lib.stride_tricks.as_strided(P, (na, 7, 7), (7 * (st[0] + st[1]), *st))
            self._proxqp = [qp, P, blocks, False, np.tile(self._c_lo / cs, na), np.tile(self._c_hi / cs, na)]
        qp, P, blocks, initialised, lb, ub = self._proxqp
        tr = np.einsum('nii->n', H)[:, None]
        Hn = H / tr[:, :, None]
        g = lin / (-cs * tr) - np.einsum('nij,nj->ni', Hn, c / cs)
        blocks[...] = Hn
        if not initialised:
            qp.init(P, g.reshape(-1), None, None, None, None, None, lb, ub)
            self._proxqp[3] = True
        else:
            qp.update(H=P, g=g.reshape(-1), update_preconditioner=False)
        qp.solve()
        self.last_status = qp.results.info.status
        return np.clip(qp.results.x.reshape(na, 7) * cs, self._c_lo, self._c_hi) - c

    def solve(self, J: np.ndarray, K_d: np.ndarray, k_paper: np.ndarray | None = None,
              iterations: int | None = None, nrm2: np.ndarray | None = None,
              K_address: int | None = None) -> np.ndarray:
        """Joint stiffness ``[n_arms, 7]`` [Nm/rad] for ``J [n_arms, 6, 7]`` and ``K_d [n_arms, 6, 6]``.

        ``k_paper``: the Eq. (1) solution and ``nrm2``: ``||K_d||_F^2`` per arm, if already computed (saves
        work; the paper solution is only needed on the check calls); ``K_address``: the address of ``K_d``'s data
        if the caller knows it (a C-contiguous float64 ``[n_arms, 6, 6]``; saves a lookup). After the call,
        ``self.last_realized`` holds the realized stiffness ``[n_arms, 6, 6]`` of the returned solution (without
        external load) and :attr:`last_objective` the squared relative errors.

        Steps: the start point (:meth:`_continue_point` from the previous solution, or :meth:`_start_point` on a
        check call or when that is singular), then up to ``iterations`` Gauss-Newton steps (:meth:`_step` builds
        and solves the step QP, :meth:`_backtrack` takes it), then :meth:`_finish`.
        """
        na = self.n_arms
        if J.shape != (na, 6, 7):
            J = J.reshape(na, 6, 7)
        K = K_d if (isinstance(K_d, np.ndarray) and K_d.shape == (na, 6, 6)) else \
            np.broadcast_to(_as_stiffness_matrix(K_d), (na, 6, 6))
        if nrm2 is None:
            nrm2 = _fro2(np.ascontiguousarray(K))
        self._nrm2 = nrm2
        self._calls += 1
        use_kernel = (self._point is not None and J.flags.c_contiguous and K.flags.c_contiguous and J.dtype == float
                      and K.dtype == float and nrm2.dtype == float and nrm2.flags.c_contiguous)
        K_ptr = 0
        if use_kernel:
            K_ptr = K_address if (K_address is not None and K is K_d) else self._addr('K', K)
        pt = None
        if not (self._c_prev is None or self._calls % self.paper_check_every == 0):
            pt = self._continue_point(J, K, nrm2, K_ptr if use_kernel else None)
        if pt is None:   # a check call, or the previous solution is singular now: restart
            pt = self._start_point(J, K, nrm2, k_paper, K_ptr if use_kernel else None)
        if not pt.done:
            self._iterate(pt, J, K, nrm2, self.iterations if iterations is None else iterations)
        return self._finish(pt)

    def _continue_point(self, J: np.ndarray, K: np.ndarray, nrm2: np.ndarray, K_ptr: int | None) -> _FitPoint | None:
        """The fit evaluated at the previous solution (the configuration moved little), with its KKT test
        (``done``: already optimal for the step QP); None when it is singular there (restart from the paper's
        solution). ``K_ptr``: ``K``'s address for the compiled kernel, None = numpy."""
        c = self._c_prev
        if self._box is None:  # the step's bounds: the compliance box around c (kept while c is)
            self._box = (self._c_lo - c, self._c_hi - c)
        if K_ptr is not None:
            # the same evaluation and KKT test as the numpy lines below, in one kernel call
            na = self.n_arms
            res, res_ptr = self._point_pool.take()
            kkt = self._point(na, self._addr('J', J), self._addr('c', c), K_ptr,
                              self._addr('nrm2', nrm2), *self._k_bounds_ptr, *self._c_bounds_ptr, res_ptr)
            if kkt < 0:
                return None
            Kc, dK, f = self._kernel_result(res)
            return _FitPoint(c, Kc, dK, f, None if kkt == 1 else self._kernel_grad(res), kkt == 1, (c, res, res_ptr))
        Kc = _inv((J * c[:, None, :]) @ J.transpose(0, 2, 1))
        dK = Kc - K
        grad = gauss_newton_gradient(J, Kc, dK)
        if np.count_nonzero(_clip(grad[1], *self._box)) == 0:
            # already optimal for the step QP (see _iterate; NaN never passes this test)
            return _FitPoint(c, Kc, dK, None, grad, True, None)
        if not math.isfinite(grad[1].reshape(-1) @ grad[1].reshape(-1)):
            return None
        return _FitPoint(c, Kc, dK, None, grad, False, None)

    def _start_point(self, J: np.ndarray, K: np.ndarray, nrm2: np.ndarray, k_paper: np.ndarray | None,
                     K_ptr: int | None) -> _FitPoint:
        """The better of the previous solution and the paper's Eq. (1) solution, per arm (``k_paper``: that
        solution if the caller has it). ``K_ptr``: ``K``'s address for the compiled kernel, None = numpy."""
        na = self.n_arms
        if K_ptr is not None and k_paper is None:
            # the start below in one kernel call
            res, res_ptr = self._point_pool.take()
            kkt = self._start(na, self._addr('J', J), None if self._c_prev is None else self._addr('c', self._c_prev),
                              K_ptr, self._addr('nrm2', nrm2), *self._k_bounds_ptr, *self._c_bounds_ptr, res_ptr)
            Kc, dK, f = self._kernel_result(res)
            c = res[na * 122:na * 129].reshape(na, 7)
            return _FitPoint(c, Kc, dK, f, None if kkt == 1 else self._kernel_grad(res), kkt == 1, (c, res, res_ptr))
        if k_paper is None:  # Eq. (1) without joint_stiffness_paper's input checks (bounds checked at init)
            k_paper = _clip(np.einsum('nai,nab,nbi->ni', J, K, J), self.lo, self.hi)
        c_paper = 1.0 / k_paper
        cands = c_paper[None] if self._c_prev is None else np.stack((c_paper, self._c_prev))
        Kc_all = _inv((J * cands[..., None, :]) @ J.transpose(0, 2, 1))
        dK_all = Kc_all - K
        f_all = np.einsum('...ij,...ij->...', dK_all, dK_all) / nrm2
        if not np.isfinite(f_all).all():
            f_all = np.where(np.isfinite(f_all), f_all, np.inf)
        best = f_all.argmin(axis=0)
        idx = self._arm_idx
        return _FitPoint(cands[best, idx], Kc_all[best, idx], dK_all[best, idx], f_all[best, idx], None, False, None)

    def _iterate(self, pt: _FitPoint, J: np.ndarray, K: np.ndarray, nrm2: np.ndarray, n_iter: int) -> None:
        """Up to ``n_iter`` Gauss-Newton steps from ``pt`` (updated in place)."""
        JT = J.transpose(0, 2, 1)
        for _ in range(n_iter):
            # Build the Gauss-Newton step QP (bounds on the step: the compliance box around c) ...
            c = pt.c
            W, lin = gauss_newton_gradient(J, pt.Kc, pt.dK) if pt.grad is None else pt.grad
            pt.grad = None
            lo, hi = self._box if (c is self._c_prev and self._box is not None) else (self._c_lo - c, self._c_hi - c)
            if np.count_nonzero(_clip(lin, lo, hi)) == 0:
                break  # ... delta = 0 solves it (KKT: each variable at a bound it pushes against): converged
            step = self._step(W, lin, lo, hi, c)
            if step is None:
                break
            if pt.f is None:
                pt.f = _fro2(pt.dK) / nrm2
            if not self._backtrack(pt, J, JT, K, nrm2, *step, lin):
                break

    def _step(self, W: np.ndarray, lin: np.ndarray, lo: np.ndarray, hi: np.ndarray,
              c: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Solve the step QP ``(W, lin)`` within the box ``[lo, hi]`` around ``c``: the active-set method, the
        reference solver where it did not converge (or for every step with ``solver='proxqp'``). Returns
        ``(delta, mu = H delta - lin)``, or None when there is no step (singular data, or delta = 0)."""
        H = gauss_newton_hessian(W)
        if self.solver == 'proxqp':  # the reference solver for every step
            delta, ok = None, np.zeros(self.n_arms, bool)
        else:
            delta, mu, ok = box_qp_active_set(H, lin, lo, hi, self.max_active_set_iter)
            self.last_solver = 'active_set'
        if ok is not None:
            if not (np.isfinite(H).all() and np.isfinite(lin).all()):
                return None  # singular: keep the best iterate so far (the planner reports it)
            ref = self._proxqp_step(H, lin, c)
            delta = ref if delta is None else np.where(ok[:, None], delta, ref)
            mu = (H @ delta[:, :, None])[:, :, 0] - lin
            self.fallbacks += self.solver != 'proxqp'
            self.last_solver = 'proxqp'
        if np.count_nonzero(delta) == 0:
            return None
        return delta, mu

    def _backtrack(self, pt: _FitPoint, J: np.ndarray, JT: np.ndarray, K: np.ndarray, nrm2: np.ndarray,
                   delta: np.ndarray, mu: np.ndarray, lin: np.ndarray) -> bool:
        """Backtracking on the true objective along ``delta`` (alpha = 1, 1/2, 1/4, 1/8); an arm keeps its
        compliances if no step lowers f. Updates ``pt``; returns whether any arm progressed."""
        na = self.n_arms
        c, f = pt.c, pt.f
        todo = None
        progressed = False
        alpha = 1.0
        for ls in range(4):
            cand = c + delta if ls == 0 else c + alpha * delta
            Kn = _inv((J * cand[:, None, :]) @ JT)
            dKn = Kn - K
            fn = _fro2(dKn) / nrm2
            better = fn < f if todo is None else todo & (fn < f)
            n_better = np.count_nonzero(better)
            if n_better == na:
                pt.c, pt.f, pt.Kc, pt.dK = cand, fn, Kn, dKn
                return True
            if n_better:
                b = better[:, None]
                c = pt.c = np.where(b, cand, c)
                f = pt.f = np.where(better, fn, f)
                pt.Kc = np.where(b[:, :, None], Kn, pt.Kc)
                pt.dK = np.where(b[:, :, None], dKn, pt.dK)
                progressed = True
            if ls == 0:
                # Backtrack only where the Gauss-Newton model predicts a real decrease of f (its predicted
                # decrease 2 lin.delta - delta^T H delta ~ 0: converged up to rounding, nothing to find).
                pred = (delta[:, None, :] @ (lin - mu)[:, :, None]).reshape(na)
                todo = ~better & (pred > (1e-13 * f) * nrm2)
            else:
                todo = todo & ~better
            if np.count_nonzero(todo) == 0:
                break
            alpha *= 0.5
        return progressed

    def _finish(self, pt: _FitPoint) -> np.ndarray:
        """Keep ``pt`` as the previous solution and return its joint stiffness (the kernel's, when it evaluated
        this very c; its address in :attr:`last_k_ptr`)."""
        na, c = self.n_arms, pt.c
        if c is not self._c_prev:
            self._c_prev, self._box = c, None
        self.last_realized = pt.Kc
        self._dK, self._f = pt.dK, pt.f
        if pt.kernel is not None and pt.kernel[0] is c:  # the kernel evaluated this c: its k as well
            res, res_ptr = pt.kernel[1:]
            k, self.last_k_ptr = res[na * 129:].reshape(na, 7), res_ptr + 8 * na * 129
        else:
            k, self.last_k_ptr = self._k_pool.take()
            k = _clip(1.0 / c, self.lo, self.hi, out=k.reshape(na, 7))
        self.last_k = k
        return k

    @property
    def last_objective(self) -> np.ndarray | None:
        """Squared relative errors ``||K_c - K_d||_F^2 / ||K_d||_F^2`` ``[n_arms]`` of the last solution."""
        if self._f is None and self._dK is not None:
            self._f = _fro2(self._dK) / self._nrm2
        return self._f


def plan_joint_impedance(J: np.ndarray, K_d: np.ndarray, mapping: str = 'paper',
                         k_min: float | np.ndarray = K_JOINT_MIN_DEFAULT,
                         k_max: float | np.ndarray = K_JOINT_MAX_DEFAULT,
                         warm_start: np.ndarray | None = None) -> np.ndarray:
    """Joint stiffness [Nm/rad] for ``K_d`` with the selected ``mapping``: 'paper' (Eq. (1)/(5), diagonal fit of
    J^T K_d J) or 'realized' (fit of the realized stiffness, :func:`joint_stiffness_realized`)."""
    if mapping == 'paper':
        return joint_stiffness_paper(J, K_d, k_min, k_max)
    if mapping == 'realized':
        return joint_stiffness_realized(J, K_d, k_min, k_max, warm_start)
    raise ValueError(f'mapping must be one of {MAPPINGS}, got {mapping!r}')


def _x_errors(p: np.ndarray, dl: tuple, dr: tuple) -> np.ndarray:
    """``[2]`` errors ``(p_d - p) . x_d`` [m] along each desired hand x axis (Eq. (6)'s input): hand positions
    ``p [2, 3]`` [m], desired poses ``(p_d [3], R_d [3, 3])``. Written out on floats for numpy arrays (half the
    cost of the array expression at this size); anything else takes the array expression."""
    try:
        (l0, l1, l2), (r0, r1, r2) = p.tolist()
        a0, a1, a2 = dl[0].tolist()
        b0, b1, b2 = dr[0].tolist()
        (x0,), (x1,), (x2,) = dl[1][:, :1].tolist()
        (y0,), (y1,), (y2,) = dr[1][:, :1].tolist()
    except (AttributeError, TypeError, ValueError, IndexError):
        pd = np.array((dl[0], dr[0]), dtype=float)
        xd = np.array((dl[1], dr[1]), dtype=float)[:, None, :, 0]  # desired hand x axes as rows
        return (xd @ (pd - p)[:, :, None]).reshape(2)
    return np.array((x0 * (a0 - l0) + x1 * (a1 - l1) + x2 * (a2 - l2),
                     y0 * (b0 - r0) + y1 * (b1 - r1) + y2 * (b2 - r2)))


# ================================================================================== full planning cycle
@dataclass
class ImpedanceConfig:
    """Parameters of :class:`ImpedancePlanner` (defaults = the paper's values).

    Attributes:
        k_fixed: Reach/Grasp/Release/Disengage/Hold stiffness, diagonal in torso [N/m x3, Nm/rad x3].
        k_rotate: Rotate stiffness, diagonal in each hand frame, Eq. (2); its k_x starts Eq. (6).
        k_min, k_max: joint stiffness bounds [Nm/rad] (scalar or [7]).
        xi: damping ratio, Eq. (8) [-]; max_modal_mass: cap of the modal masses in Eq. (8) [kg].
        d_min, d_max: joint damping bounds [Nm s/rad].
        eps_x [m], c_x_per_s [N/m per m of e_x per s], k_x_max [N/m]: Eq. (6). The gain is per second of
            adaptation: a cycle of ``dt`` applies ``c_x_per_s * dt`` (the paper's per-iteration gain c_x at its
            1 kHz rate is ``c_x_per_s / 1000``), so the adaptation does not depend on the joint_states rate.
        mapping: 'paper' | 'realized'.
        fit_weights: per direction of K_d's frame, the realized fit's weights (see :data:`FIT_WEIGHTS_DEFAULT`;
            translation [-], rotation [1/m]); all ones = the plain relative Frobenius error.
        fit_under_load: with the realized mapping and a measured wrench, refine the fit so that the realized
            stiffness under that load matches (:func:`refine_under_load`, two Gauss-Newton steps per cycle).
            Off by default: in the default demo it brought the left hand's z from 0.66 to 1.02 x desired but
            not the right's (1.42 -> 1.48), cost the mission's real-time factor 1.37 -> 1.08 and let one wrist
            peak reach 35 N (issue 20's closing note).
        use_wrench: include the measured wrench (K_g) in the realized stiffness.
        contact_wrench_only: the impedance loop takes the weight of what hangs below each F/T sensor out of
            its reading before K_g (DualArmKinematics.sensor_loads): the joint gravity compensation already
            carries that weight at every posture, so only the contact load adds a geometric stiffness.
        backend: numeric core of the cycle: 'auto' (the compiled kernel of ``_cycle_kernel.c`` if built, else
            numpy), 'c' (the kernel; ModelError if it is not built) or 'numpy' (the reference path).
    """

    k_fixed: tuple[float, ...] = K_FIXED_DEFAULT
    k_rotate: tuple[float, ...] = K_ROTATE_DEFAULT
    k_min: float | np.ndarray = K_JOINT_MIN_DEFAULT
    k_max: float | np.ndarray = K_JOINT_MAX_DEFAULT
    xi: float = XI_DEFAULT
    max_modal_mass: float = 1.0e3
    d_min: float = 0.0
    d_max: float = 12.0
    eps_x: float = 0.005
    c_x_per_s: float = 100000.0
    k_x_max: float = 3000.0
    mapping: str = 'realized'
    fit_weights: tuple[float, ...] = FIT_WEIGHTS_DEFAULT
    fit_under_load: bool = False
    use_wrench: bool = True
    contact_wrench_only: bool = True
    backend: str = 'auto'


@dataclass(slots=True)
class ImpedanceCycle:
    """Output of one :meth:`ImpedancePlanner.cycle` (index 0 = left, 1 = right in every stacked array).

    Attributes:
        phase, mapping: as used; frames: per arm the frame of the 6x6 matrices ('torso' or the hand frame).
        joint_names: per arm joint names; K_joint, D_joint: ``[2, 7]`` [Nm/rad], [Nm s/rad].
        K_desired, K_realized, D_desired: ``[2, 6, 6]``; fit_error: ``[2]`` relative Frobenius error [-].
        x_error: ``[2]`` signed error along the desired hand x [m] (0 when no target); e_x, adapting: Eq. (6)
        (0 and False outside Rotate); k_x [N/m]: the stiffness along the hand x axes, Eq. (6)'s in Rotate, the
        fixed profile's outside it.
    """

    phase: str
    mapping: str
    frames: tuple[str, str]
    K_joint: np.ndarray
    D_joint: np.ndarray
    K_desired: np.ndarray
    K_realized: np.ndarray
    D_desired: np.ndarray
    fit_error: np.ndarray
    x_error: np.ndarray
    e_x: float
    k_x: float
    adapting: bool
    joint_names: tuple[tuple[str, ...], tuple[str, ...]] = field(
        default=(names.ARM_JOINTS['left'], names.ARM_JOINTS['right']))

    def arm(self, arm: str) -> dict:
        """Per-arm view (dict of the fields above for ``arm``)."""
        i = ARMS.index(arm)
        return dict(frame=self.frames[i], joint_names=self.joint_names[i], K_joint=self.K_joint[i],
                    D_joint=self.D_joint[i], K_desired=self.K_desired[i], K_realized=self.K_realized[i],
                    D_desired=self.D_desired[i], fit_error=float(self.fit_error[i]),
                    x_error=float(self.x_error[i]))


class ImpedancePlanner:
    """One impedance-planning cycle for both arms (paper Sec. III-B): kinematics, Jacobians, stiffness
    mapping (Eq. (1) or Eqs. (2)-(5), or the realized fit), update law (Eq. (6)), damping (Eqs. (7)-(8)) and
    realized stiffness.

    Usage (node): ``planner.cycle(q_measured, phase, desired_hand_poses, wrenches)`` every control period;
    ``planner.reset_adaptation()`` at the start of each Rotate. Both arms are processed as stacked arrays
    (index 0 = left, 1 = right), so one cycle costs under a hundred numpy/LAPACK/Pinocchio calls (the realized
    fit adds about 15 at a KKT point, about 50 when its step QP has free joints).
    """

    def __init__(self, kin: DualArmKinematics, config: ImpedanceConfig | None = None) -> None:
        self.kin = kin
        self.config = config if config is not None else ImpedanceConfig()
        c = self.config
        if c.mapping not in MAPPINGS:
            raise ValueError(f'mapping must be one of {MAPPINGS}, got {c.mapping!r}')
        self.k_lo, self.k_hi = _bounds(c.k_min, c.k_max)
        if not (math.isfinite(c.c_x_per_s) and c.c_x_per_s >= 0.0):
            raise InfeasibleStiffness('update law c_x_per_s must be finite and >= 0', c_x_per_s=c.c_x_per_s)
        # (its per-iteration gain is set from c_x_per_s and the cycle's dt at every cycle)
        self.update_law = StiffnessUpdateLaw(c.k_rotate[0], c.eps_x, c.c_x_per_s * PAPER_PERIOD, c.k_x_max)
        kf = check_finite('k_fixed', c.k_fixed)
        kr = check_finite('k_rotate', c.k_rotate)
        if kf.shape != (6,) or kr.shape != (6,) or np.any(kf <= 0.0) or np.any(kr <= 0.0):
            raise InfeasibleStiffness('k_fixed and k_rotate need 6 positive entries', k_fixed=kf.tolist(),
                                      k_rotate=kr.tolist())
        if not (math.isfinite(c.xi) and c.xi >= 0.0):
            raise InfeasibleStiffness('damping ratio xi must be finite and >= 0', xi=c.xi)
        self._sqrt_2xi = math.sqrt(2.0 * c.xi)
        self._kd_fixed = np.stack((kf, kf))
        self._kd_rot = np.stack((kr, kr))
        self._fixed_prof = self._profile(self._kd_fixed)
        self._rot_prof: tuple | None = None
        self._zeros2 = np.zeros(2)
        self._zeros2.setflags(write=False)  # the x_error of cycles without targets (shared)
        self._frames_fixed = (names.FRAME_TORSO, names.FRAME_TORSO)
        self._frames_rot = (names.FRAME_LEFT_HAND, names.FRAME_RIGHT_HAND)
        self._tril = np.tril(np.ones((7, 7), bool))
        # Levi-Civita tensor: skew(v) = einsum('k,kij->ij', v, _LC)
        lc = np.zeros((3, 3, 3))
        lc[0, 2, 1], lc[0, 1, 2], lc[1, 0, 2], lc[1, 2, 0], lc[2, 1, 0], lc[2, 0, 1] = 1, -1, 1, -1, 1, -1
        self._lc9_neg = -lc.reshape(3, 9)
        self._qp: RealizedStiffnessQP | None = None
        self._last_rotate: bool | None = None
        w = _fit_weights(c.fit_weights)
        # The weighted fit is the plain fit of S K_c S to S K_d S, and S K_c S = ((S^-1 J) C (S^-1 J)^T)^-1:
        # the fit runs on row-scaled Jacobians (a buffer) and the scaled K_d (cached per K_d array).
        self._fit_w: tuple[np.ndarray, np.ndarray] | None = None
        if np.any(w != 1.0):
            self._fit_w = ((1.0 / w)[None, :, None], w[:, None] * w[None, :])
        self._fit_J = np.empty((2, 6, 7))
        self._k_load: np.ndarray | None = None      # the last refine_under_load answer [2, 7]
        self._fit_K: tuple[np.ndarray | None, np.ndarray, np.ndarray] = (None, np.empty(0), np.empty(0))
        # The numeric core: the compiled kernel (one ctypes call for Eq. (1)/(5), Eqs. (7)-(8), realized
        # stiffness and fit error of both arms) or the numpy reference below. The kernel reads persistent
        # buffers whose addresses are taken once (an address lookup costs as much as a small numpy call).
        if c.backend not in BACKENDS:
            raise ValueError(f'backend must be one of {BACKENDS}, got {c.backend!r}')
        self._kernel = None if c.backend == 'numpy' else cycle_kernel.load()
        if self._kernel is None and c.backend == 'c':
            raise ModelError(f'backend c requested: {cycle_kernel.UNAVAILABLE_REASON}')
        #: the numeric core in use: 'c' or 'numpy'
        self.backend = 'numpy' if self._kernel is None else 'c'
        #: ``[2, 6, 7]`` buffer of the Jacobians in the frame of K_d, written by kin.hands or by the caller (see
        #: ``hands`` of :meth:`cycle`); the compiled kernel reads it at a fixed address
        self.jacobians = np.empty((2, 6, 7))
        self._F = np.empty((2, 6))                               # wrenches as received (torso)
        self._F_frame = np.empty((2, 2, 3))                      # ... in the frame of K_d
        self._params = np.concatenate(([self._sqrt_2xi, c.d_min, c.d_max], self.k_lo, self.k_hi))
        self._minv_view: np.ndarray | None = None
        self._minv_args = (0, 0, 0, 0)
        self._out_pool = cycle_kernel.BlockPool(cycle_kernel.OUT_SIZE)
        self._K_pool = cycle_kernel.BlockPool(72)                # Rotate's K_des while Eq. (6) adapts
        self._K_ptr: tuple[np.ndarray, int] | None = None        # (that K_des, its address)
        self._buf_ptr = (self.jacobians.ctypes.data, self._F.ctypes.data, self._F_frame.ctypes.data,
                         self._params.ctypes.data)

    def _profile(self, kd: np.ndarray) -> tuple:
        """Constants of a diagonal stiffness profile ``kd [2, 6]``: (kd, K_des [2,6,6], kd as rows [2,1,6]
        (Eq. (1)), sqrt(kd) as columns [2,6,1] (K_d = L L^T, Eqs. (7)-(8)), sqrt(2 xi kd) as columns [2,6,1]
        (Eq. (8)), modal floor min(kd)/max_modal_mass [1/s^2] [2,1], ||K_des||_F^2 [2])."""
        sq = np.sqrt(kd)[:, :, None]
        K_des = kd[:, :, None] * _EYE[6]
        K_des.setflags(write=False)  # shared by every ImpedanceCycle of this profile
        s_floor = np.minimum.reduce(kd, axis=1)[:, None] / self.config.max_modal_mass
        nrm2 = np.add.reduce(kd * kd, axis=1)
        # addresses for the compiled kernel (these arrays are updated in place, never replaced)
        ptrs = (kd.ctypes.data, s_floor.ctypes.data, nrm2.ctypes.data)
        return (kd, K_des, kd[:, None, :], sq, sq * self._sqrt_2xi, s_floor, nrm2, ptrs)

    def _rotate_profile(self, k_x: float) -> tuple:
        """The Rotate profile (see :meth:`_profile`) with Eq. (6)'s current ``k_x`` [N/m]. Only k_x changes
        between cycles, so after the first build the constants that depend on it are updated in place (a few
        writes instead of a rebuild at every adapting cycle); K_des is a new array each time, as earlier
        ImpedanceCycles keep theirs."""
        prof = self._rot_prof
        if prof is None:
            kd = self._kd_rot.copy()
            kd[:, 0] = k_x
            prof = self._rot_prof = self._profile(kd)
            rest = kd[0, 1:].tolist()  # both arms share the profile (and k_x, Eq. (6))
            self._rot_rest = (min(rest), math.fsum(v * v for v in rest))  # min, sum of squares of the rest
            return prof
        kd, K_des, kd_row, sq, sqx, s_floor, nrm2, ptrs = prof
        if kd[0, 0] == k_x:
            return prof
        # element writes (~0.1 us each) rather than slice assignments (~0.7 us): this runs at every adapting cycle
        kd[0, 0] = kd[1, 0] = k_x                        # (kd_row is a view of kd)
        s = math.sqrt(k_x)
        sq[0, 0, 0] = sq[1, 0, 0] = s
        sqx[0, 0, 0] = sqx[1, 0, 0] = s * self._sqrt_2xi
        r_min, r_sq = self._rot_rest
        s_floor[0, 0] = s_floor[1, 0] = min(r_min, k_x) / self.config.max_modal_mass
        nrm2[0] = nrm2[1] = r_sq + k_x * k_x
        block, K_ptr = self._K_pool.take()                # new K_des with its address known (see cycle)
        K_new = block.reshape(2, 6, 6)
        K_new[...] = K_des
        K_new[0, 0, 0] = K_new[1, 0, 0] = k_x
        K_new.setflags(write=False)
        self._rot_prof = prof = (kd, K_new, kd_row, sq, sqx, s_floor, nrm2, ptrs)
        self._K_ptr = (K_new, K_ptr)
        return prof

    @staticmethod
    def _raise_non_finite(x_err: np.ndarray, wrenches: Mapping[str, np.ndarray] | None) -> None:
        """Name the culprit of a non-finite cycle (inputs are checked only on this failure path)."""
        if not np.isfinite(x_err).all():
            raise NonFiniteInput('desired hand poses', x_err)
        if wrenches is not None and not all(np.isfinite(np.asarray(w, dtype=float)).all() for w in wrenches.values()):
            raise NonFiniteInput('wrenches', wrenches)
        raise SingularConfiguration('both', 0.0, 'realized stiffness or damping undefined (singular)')

    def reset_adaptation(self) -> None:
        """Restart Eq. (6) at the Rotate profile's k_x."""
        self.update_law.reset(self.config.k_rotate[0])

    def _realized_qp(self) -> RealizedStiffnessQP:
        if self._qp is None:
            self._qp = RealizedStiffnessQP(self.config.k_min, self.config.k_max, use_kernel=self._kernel is not None)
        return self._qp

    def _core_kernel(self, Minv: np.ndarray, prof: tuple, F: np.ndarray | None,
                     k_in: np.ndarray | None) -> tuple[np.ndarray, ...]:
        """Eq. (1)/(5), Eqs. (7)-(8), realized stiffness and fit error of both arms in one call of the compiled
        kernel (see :meth:`_core_numpy`, the reference; the Jacobians are read from ``self.jacobians``, where
        ``kin.hands`` wrote them; ``F`` is ``self._F`` or ``self._F_frame``). Returns views of one new output
        block and whether all of it is finite."""
        if Minv is not self._minv_view:  # Pinocchio's M^-1 storage: address and strides, taken once
            st = Minv.strides
            self._minv_view = Minv
            self._minv_args = (Minv.ctypes.data, st[0] // 8, st[1] // 8, st[2] // 8)
        J_ptr, F_ptr, Ff_ptr, par_ptr = self._buf_ptr
        kd_ptr, floor_ptr, nrm2_ptr = prof[7]
        if k_in is None:
            k_ptr = None
        elif self._qp is not None and k_in is self._qp.last_k:  # the realized fit's result: address known
            k_ptr = self._qp.last_k_ptr
        else:
            k_in = np.ascontiguousarray(k_in, dtype=float)
            k_ptr = k_in.ctypes.data
        out, out_ptr = self._out_pool.take()
        bad = self._kernel(J_ptr, *self._minv_args, kd_ptr, floor_ptr, nrm2_ptr, par_ptr,
                           None if F is None else (F_ptr if F is self._F else Ff_ptr), k_ptr, out_ptr)
        return (out[:14].reshape(2, 7), out[14:28].reshape(2, 7), out[28:100].reshape(2, 6, 6),
                out[100:172].reshape(2, 6, 6), out[172:], bad == 0)

    def _core_numpy(self, Jf: np.ndarray, Minv: np.ndarray, prof: tuple, F: np.ndarray | None,
                    k_in: np.ndarray | None, realized: bool) -> tuple[np.ndarray, ...]:
        """The numpy reference of the cycle's numeric core. Args: Jacobians and wrenches ``F`` (``[2, 6]`` or
        ``[2, 2, 3]``, None = no load) in the frame of K_d, ``Minv [2, 7, 7]``, the stiffness profile, the
        realized fit's joint stiffness ``k_in`` (None: Eq. (1)/(5)). Returns (k, d, D_des, K_real, err2,
        all finite)."""
        c = self.config
        kd, K_des, kd_row, sq, sqx, s_floor, nrm2 = prof[:7]
        JfT = Jf.transpose(0, 2, 1)
        if k_in is None:
            # Eq. (1) / Eq. (5): clip(diag(J^T K_d J)); K_d is diagonal in its frame.
            k = _clip((kd_row @ (Jf * Jf)).reshape(2, 7), self.k_lo, self.k_hi)
        else:
            k = k_in
        # Eqs. (7)-(8) with K_d = L L^T, L = diag(sqrt(k_d)), and Lambda^-1 = J M^-1 J^T (same frame):
        # L^T Lambda^-1 L = W S W^T, Q = L W S^-1/2, B = S, D_d = 2 xi L W S^-1/2 W^T L = V V^T with
        # V = sqrt(2 xi) L W S^-1/4; the modal mass cap (S >= min k / max mass) keeps D bounded at singularities.
        Js = sq * Jf                                              # L^T J
        S, W = _eigh(Js @ (Minv @ Js.transpose(0, 2, 1)))
        V = sqx * W * (np.maximum(S, s_floor) ** -0.25)[:, None, :]
        D_des = V @ V.transpose(0, 2, 1)
        VJ = V.transpose(0, 2, 1) @ Jf                          # diag(J^T D J)_i = ||V^T j_i||^2
        d = _clip(np.add.reduce(VJ * VJ, 1), c.d_min, c.d_max)
        # Realized stiffness (Chen & Kao) in the frame of K_d, with the measured load if any.
        if F is not None:
            # [skew(f); skew(m)] (one product with the Levi-Civita tensor, negated: we need K_J - K_g) times
            # the joint axes: P = -[f x z_j; m x z_j]
            P = (F.reshape(4, 3) @ self._lc9_neg).reshape(2, 6, 3) @ Jf[:, 3:, :]
            # K_g: lower triangle (j <= i) f . (z_j x Jv_i) + m . (z_j x z_i) = j_i . [f x z_j; m x z_j],
            # upper (j > i) the transpose of the first term
            Kq = np.where(self._tril, JfT @ P, (JfT[:, :, :3] @ P[:, :3]).transpose(0, 2, 1))  # = -K_g
            Kq.reshape(2, 49)[:, ::8] += k                          # K_J - K_g
            K_real = _inv(Jf @ _solve(Kq, JfT))
        elif realized:
            K_real = self._fit_realized()  # already computed by the fit
        else:
            K_real = _inv(Jf @ (JfT / k[:, :, None]))
        err2 = _fro2(K_real - K_des) / nrm2
        # NaN/inf anywhere propagates into this sum (d carries D_des, err2 K_real)
        return k, d, D_des, K_real, err2, math.isfinite(np.add.reduce(d, None) + err2 @ err2)

    def cycle(self, q: Mapping[str, float] | tuple | None = None, phase: str = 'hold',
              desired: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
              wrenches: Mapping[str, np.ndarray] | None = None, mapping: str | None = None,
              adapt: bool = True, hands: tuple[np.ndarray, np.ndarray] | None = None,
              dt: float = PAPER_PERIOD) -> ImpedanceCycle:
        """Plan both arms' joint impedance for the current configuration.

        Args:
            q: measured joint positions [rad]: a mapping name -> value, or ``(names, positions)`` arrays (fast
                path, e.g. straight from a JointState), or None (keep the kinematics' current state).
            phase: ArmTargets phase; 'rotate' uses the hand-frame profile with Eq. (6), others the fixed one.
            desired: desired hand poses ``{'left': (p_d, R_d), 'right': ...}`` in torso (needed for Eq. (6)).
            wrenches: per arm the external wrench ON the hand (environment -> hand), in torso at the hand origin
                [N, Nm], as in :func:`geometric_stiffness`; from a forearm F/T reading that reports the force the
                hand side exerts on the sensor: ``kin.sensor_wrench_to_hand(arm, w)`` (no sign change; the
                hand's own weight is part of it unless compensated).
            mapping: override of ``config.mapping`` ('paper' | 'realized').
            adapt: run the update law this cycle (Rotate only).
            hands: the hand positions ``[2, 3]`` [m] and rotations ``[2, 3, 3]`` in torso for the current
                configuration, computed by the caller (the impedance loop's compiled sensing), which also wrote
                the Jacobians into :attr:`jacobians` in the frame of K_d (the hand frame during Rotate);
                None: from ``kin.hands``.
            dt: the time this cycle adapts Eq. (6) over [s]: its gain is ``config.c_x_per_s * dt``.
        Raises:
            NonFiniteInput, SingularConfiguration, ValueError (unknown mapping).
        """
        c = self.config
        mapping = c.mapping if mapping is None else mapping
        if mapping not in MAPPINGS:
            raise ValueError(f'mapping must be one of {MAPPINGS}, got {mapping!r}')
        rotate = phase == PHASE_ROTATE
        p, R, Jf = self._kinematics(q, rotate, hands)
        Minv = self.kin.arm_inverse_inertias(False)
        x_err = self._zeros2
        if desired is not None:
            # Eq. (6) input: error along the desired hand x axis (NaN is caught by the law / the final check).
            x_err = _x_errors(p, desired['left'], desired['right'])
        if rotate:
            if adapt and desired is not None:
                self.update_law.c_x = c.c_x_per_s * dt      # Eq. (6) gain of this cycle
                self.update_law.update(x_err[0], x_err[1])
            prof = self._rotate_profile(self.update_law.k_x)
            frames = self._frames_rot
        else:
            prof = self._fixed_prof
            frames = self._frames_fixed
        k_in = self._realized_fit(Jf, prof, rotate) if mapping == 'realized' else None
        F = self._wrench_in_frame(wrenches, R, rotate) if c.use_wrench and wrenches is not None else None
        if k_in is not None and F is not None and c.fit_under_load:
            k_in = self._fit_load(Jf, prof[1], F, k_in, rotate)
        self._last_rotate = rotate
        if self._kernel is not None:
            k, d, D_des, K_real, err2, ok = self._core_kernel(Minv, prof, F, k_in)
        else:
            k, d, D_des, K_real, err2, ok = self._core_numpy(Jf, Minv, prof, F, k_in, mapping == 'realized')
        err = np.sqrt(err2)
        if not (ok and math.isfinite(x_err @ x_err)):
            self._raise_non_finite(x_err, wrenches if c.use_wrench else None)
        law = self.update_law
        # k_x reports the stiffness in force along the hand x axes: Eq. (6)'s k_x in Rotate; else the fixed
        # torso profile's (diagonal) along them, sum_i kd_i x_i^2 averaged over the hands, not the k_x
        # the last Rotate adapted to (the next Rotate restarts Eq. (6) anyway).
        k_x = law.k_x if rotate else float(np.vdot(prof[0][:, :3], R[:, :, 0] * R[:, :, 0])) * 0.5
        return ImpedanceCycle(phase, mapping, frames, k, d, prof[1], K_real, D_des, err, x_err,
                              law.e_x if rotate else 0.0, k_x, law.adapting if rotate else False)

    def _kinematics(self, q: Mapping[str, float] | tuple | None, rotate: bool,
                    hands: tuple[np.ndarray, np.ndarray] | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Hand poses in torso ``(p [2, 3], R [2, 3, 3])`` and the Jacobians directly in the frame of K_d
        (Eqs. (3)-(4): during Rotate eJ = R_hat J, the hand-frame Jacobian), after taking ``q`` (see
        :meth:`cycle`)."""
        kin = self.kin
        if isinstance(q, tuple):
            kin.update_positions(q[0], q[1])
        elif q is not None:
            kin.update(q)
        if hands is None:
            return kin.hands(rotate, self.jacobians)
        return hands[0], hands[1], self.jacobians

    def _realized_fit(self, Jf: np.ndarray, prof: tuple, rotate: bool) -> np.ndarray:
        """The realized fit's joint stiffness ``[2, 7]`` for the profile ``prof`` (restarted on a profile
        change: the previous optimum is no longer a good start)."""
        qp = self._realized_qp()
        if rotate != self._last_rotate:
            qp.reset()
        # (the paper's solution, its start and safeguard, is computed inside when it is needed; J^T K_d J and
        # hence that solution are the same for the weighted data)
        K_des, kp = prof[1], self._K_ptr
        if self._fit_w is None:
            return qp.solve(Jf, K_des, None, nrm2=prof[6],
                            K_address=kp[1] if kp is not None and kp[0] is K_des else None)
        w_rows, w2 = self._fit_w
        Jw = np.multiply(Jf, w_rows, out=self._fit_J)
        if self._fit_K[0] is not K_des:   # a new K_d (Rotate while Eq. (6) adapts): scale it once
            Kw = K_des * w2
            self._fit_K = (K_des, Kw, _fro2(Kw))
        return qp.solve(Jw, self._fit_K[1], None, nrm2=self._fit_K[2])

    def _fit_load(self, Jf: np.ndarray, K_des: np.ndarray, F: np.ndarray, k_fit: np.ndarray,
                  rotate: bool) -> np.ndarray:
        """:func:`refine_under_load` of the realized fit's ``k_fit`` [2, 7] for the wrench ``F`` (in the frame of
        K_d), warm-started from the previous cycle's answer when it fits better (same profile)."""
        if not math.isfinite(float(np.add.reduce(F, None))):
            return k_fit          # (the cycle's finiteness check names the wrench)
        K_g = geometric_stiffness(Jf, F.reshape(2, 6))
        prev = self._k_load if rotate == self._last_rotate else None
        self._k_load = refine_under_load(Jf, K_des, K_g, k_fit, self.k_lo, self.k_hi, self.config.fit_weights,
                                         k_alt=prev)
        return self._k_load

    def _fit_realized(self) -> np.ndarray:
        """The realized stiffness ``[2, 6, 6]`` of the fit's solution (no load), in the frame of K_d."""
        K = self._qp.last_realized  # type: ignore[union-attr]
        return K if self._fit_w is None else K / self._fit_w[1]

    def _wrench_in_frame(self, wrenches: Mapping[str, np.ndarray], R: np.ndarray, rotate: bool) -> np.ndarray:
        """The wrenches ``[2, 6]`` (torso), or ``[2, 2, 3]`` in the hand frames during Rotate (like the
        Jacobian: rows R^T f, R^T m), in the planner's buffers."""
        F = self._F
        F[0] = wrenches['left']
        F[1] = wrenches['right']
        if rotate:
            return np.matmul(F.reshape(2, 2, 3), R, out=self._F_frame)
        return F
