"""Closed-loop inverse kinematics (CLIK) of both arms (paper Sec. III-A).

Pure module (no rclpy).

* Singularity-robust generalized inverse (Chiaverini 1997, paper ref. [20]): damped least squares
  ``J# = V diag(s_i / (s_i^2 + lambda_i^2)) U^T`` with ``lambda_i^2 = (1 - (s_i/eps)^2) lambda_max^2`` only for
  singular values ``s_i < eps`` - far from singularities it is the exact pseudo-inverse.
* Self-motion: the gradient of the Chan & Dubey (1995, ref. [21]) joint-limit cost
  ``H(q) = sum_i (q_max - q_min)^2 / (4 (q_max - q)(q - q_min))`` projected into the null space
  ``(I - J# J)``, so it does not disturb the hand.

``q`` arguments accept either a mapping joint name -> angle [rad] (e.g. from joint_states; unknown names are
ignored) or a mapping ``{'left': q[7], 'right': q[7]}`` (order of ``names.ARM_JOINTS``). Targets are
``{'left': (p [3] [m], R [3,3]) or (p, R, v [3] [m/s], w [3] [rad/s]), 'right': ...}`` in torso; the
optional twist is a velocity feed-forward. Arms missing from ``targets`` are left alone.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from coman_valve_ros import names
from coman_valve_ros.core.errors import NonFiniteInput, UnreachableTarget, check_finite
from coman_valve_ros.core.kinematics import ARMS, ArmChain, DualArmKinematics
from coman_valve_ros.core.trajectories import rotation_log

ArmQ = Mapping[str, np.ndarray]


@dataclass
class ClikGains:
    """CLIK parameters.

    Attributes:
        k_pos: position error gain [1/s] (streaming :meth:`DualArmClik.velocity`).
        k_rot: orientation error gain [1/s].
        sigma_eps: singular-value threshold below which damping starts (Chiaverini) [-, mixed m/rad].
        lambda_max: damping at a singular value of zero [-].
        k_null: gain on the Chan & Dubey gradient [rad^2/s] (null-space self-motion).
        null_max: clamp of the null-space joint velocity per joint [rad/s].
        velocity_scale: fraction of the URDF joint velocity limits the output may use [-].
        solve_step: fraction of the error corrected per :meth:`DualArmClik.solve` iteration [-] (0, 1].
        solve_max_dq: largest joint step per solve iteration [rad].
        solve_null: null-space step gain per solve iteration [rad^2].
        k_posture: gain [1/s] of the pull towards a preferred posture in the null space (streaming, when a
            posture is given: ``qdot_0 += k_posture (q_pref - q)``; see core/posture.py).
    """

    k_pos: float = 20.0
    k_rot: float = 20.0
    sigma_eps: float = 0.04
    lambda_max: float = 0.04
    k_null: float = 0.5
    null_max: float = 0.5
    velocity_scale: float = 1.0
    solve_step: float = 1.0
    solve_max_dq: float = 0.3
    solve_null: float = 0.02
    k_posture: float = 0.0


@dataclass(frozen=True)
class ClikResult:
    """Outcome of :meth:`DualArmClik.solve` (per arm dictionaries, keys = the arms solved).

    Attributes:
        q: arm joint angles [rad] (order of ``names.ARM_JOINTS[arm]``).
        converged: True when both tolerances are met.
        pos_err: final position error [m]; rot_err: final rotation error [rad].
        iterations: iterations used (including restarts).
    """

    q: dict[str, np.ndarray]
    converged: dict[str, bool]
    pos_err: dict[str, float]
    rot_err: dict[str, float]
    iterations: dict[str, int]

    @property
    def all_converged(self) -> bool:
        """True when every solved arm converged."""
        return all(self.converged.values())

    def q_dict(self) -> dict[str, float]:
        """Joint name -> angle [rad] for all solved arms."""
        return {n: float(v) for arm, q in self.q.items() for n, v in zip(names.ARM_JOINTS[arm], q)}


def chan_dubey_gradient(q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Gradient of ``H(q) = sum_i (u_i - l_i)^2 / (4 (u_i - q_i)(q_i - l_i))`` [1/rad], any leading shape."""
    rng = upper - lower
    a = np.maximum(upper - q, 1e-6)
    b = np.maximum(q - lower, 1e-6)
    return rng ** 2 * (2.0 * q - upper - lower) / (4.0 * a ** 2 * b ** 2)


def null_space_velocity(q: np.ndarray, lower: np.ndarray, upper: np.ndarray, gain: float, clamp: float,
                        posture: np.ndarray | None = None, k_posture: float = 0.0) -> np.ndarray:
    """The CLIK's null-space joint velocity ``qdot_0`` [rad/s] (any leading shape): the Chan & Dubey limit
    avoidance ``-gain grad H(q)`` [gain: rad^2/s], plus ``k_posture (posture - q)`` [1/s] towards a preferred
    posture [rad] when one is given, clipped to +-``clamp`` [rad/s]."""
    qd0 = -gain * chan_dubey_gradient(q, lower, upper)
    if posture is not None and k_posture > 0.0:
        qd0 = qd0 + k_posture * (posture - q)
    return np.clip(qd0, -clamp, clamp)


def sr_inverse(J: np.ndarray, sigma_eps: float, lambda_max: float,
               rank_tol: float = 1e-6) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Singularity-robust inverse of ``J[..., m, n]`` (Chiaverini 1997).

    Returns ``(J# [..., n, m], sigma_min [...], N [..., n, n])``: J# is the exact pseudo-inverse when every
    singular value >= ``sigma_eps``; N is the exact orthogonal projector onto the null space of J (singular
    values below ``rank_tol`` count as zero), so self-motion through N never leaks into the task even when
    J# is damped.
    """
    U, S, Vt = np.linalg.svd(J, full_matrices=False)
    lam2 = np.where(S < sigma_eps, (1.0 - (S / sigma_eps) ** 2) * lambda_max ** 2, 0.0)
    inv = S / (S ** 2 + lam2 + 1e-300)
    V = Vt.swapaxes(-1, -2)
    Jp = (V * inv[..., None, :]) @ U.swapaxes(-1, -2)
    Vr = V * (S > rank_tol)[..., None, :]
    N = np.eye(J.shape[-1]) - Vr @ Vr.swapaxes(-1, -2)
    return Jp, S[..., -1], N


def pose_error(p: np.ndarray, R: np.ndarray, p_d: np.ndarray, R_d: np.ndarray) -> np.ndarray:
    """``[..., 6]`` error ``[p_d - p ; log(R_d R^T)]`` [m, rad] in torso."""
    return np.concatenate((p_d - p, rotation_log(R_d @ R.swapaxes(-1, -2))), axis=-1)


class DualArmClik:
    """CLIK for both arms (same kinematic model as :class:`DualArmKinematics`)."""

    def __init__(self, kin: DualArmKinematics, gains: ClikGains | None = None) -> None:
        self.kin = kin
        self.gains = gains if gains is not None else ClikGains()
        self.chains: dict[str, ArmChain] = kin.chains
        self.limits = {a: kin.joint_limits(a) for a in ARMS}
        self.qdot_max = {a: kin.velocity_limits(a) for a in ARMS}
        self.last_sigma_min: dict[str, float] = {}

    # ------------------------------------------------------------------------------------- helpers
    def _arm_q(self, q: Mapping[str, float] | ArmQ, arm: str) -> np.ndarray:
        if arm in q:
            return check_finite(f'{arm} arm q', q[arm]).reshape(7)  # type: ignore[index]
        out = self.kin.arm_q(arm)  # joint-name mapping: names missing keep the model's value
        for k, n in enumerate(names.ARM_JOINTS[arm]):
            if n in q:
                v = float(q[n])  # type: ignore[arg-type]
                if not np.isfinite(v):
                    raise NonFiniteInput(f'joint position {n}', v)
                out[k] = v
        return out

    @staticmethod
    def _target(tgt: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p = check_finite('target position', tgt[0])
        R = check_finite('target rotation', tgt[1])
        ff = np.zeros(6)
        if len(tgt) >= 4:
            ff = np.concatenate((check_finite('target velocity', tgt[2]), check_finite('target omega', tgt[3])))
        return p, R, ff

    def _null_velocity(self, q: np.ndarray, arm: str, gain: float, clamp: float) -> np.ndarray:
        return null_space_velocity(q, *self.limits[arm], gain, clamp)

    # ---------------------------------------------------------------------------------- streaming
    def velocity(self, q: Mapping[str, float] | ArmQ, targets: Mapping[str, tuple]) -> dict[str, np.ndarray]:
        """One CLIK step: joint velocities [rad/s] per arm in ``targets``.

        ``qdot = J# (xdot_ff + K e) + (I - J# J) qdot_0``, ``qdot_0 = -k_null grad H`` (Chan & Dubey), scaled
        uniformly to stay within ``velocity_scale`` x the URDF velocity limits.
        """
        g = self.gains
        out: dict[str, np.ndarray] = {}
        for arm, tgt in targets.items():
            if arm not in ARMS:
                raise ValueError(f'unknown arm {arm!r}')
            qa = self._arm_q(q, arm)
            p_d, R_d, ff = self._target(tgt)
            p, R, J = self.chains[arm].fk(qa)
            e = pose_error(p, R, p_d, R_d)
            xdot = ff + np.concatenate((g.k_pos * e[:3], g.k_rot * e[3:]))
            Jp, smin, N = sr_inverse(J, g.sigma_eps, g.lambda_max)
            self.last_sigma_min[arm] = float(smin)
            qdot = Jp @ xdot + N @ self._null_velocity(qa, arm, g.k_null, g.null_max)
            lim = g.velocity_scale * self.qdot_max[arm]
            ratio = np.max(np.abs(qdot) / np.maximum(lim, 1e-9))
            if ratio > 1.0:  # uniform scaling keeps the Cartesian direction
                qdot = qdot / ratio
            out[arm] = qdot
        return out

    def step(self, q: Mapping[str, float] | ArmQ, targets: Mapping[str, tuple],
             dt: float) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Integrate one CLIK step of ``dt`` [s]: returns ``(q_next, qdot)`` per arm, q clipped to the limits."""
        qdot = self.velocity(q, targets)
        q_next = {a: np.clip(self._arm_q(q, a) + dt * qd, *self.limits[a]) for a, qd in qdot.items()}
        return q_next, qdot

    def track(self, q0: Mapping[str, float] | ArmQ, trajectory, dt: float = 0.01,
              t_end: float | None = None, settle: float = 0.0) -> JointTrajectory:
        """Joint trajectory that follows a Cartesian trajectory with CLIK, step by step.

        Args:
            q0: start configuration (see module doc).
            trajectory: object with ``sample(t) -> {'left': (p, R, v, w), 'right': ...}`` and ``duration`` [s]
                (e.g. :class:`~coman_valve_ros.core.trajectories.ValveArc`, ``DualArmTrajectory``).
            dt: integration step [s] (dt * k_pos and dt * k_rot must be < 1); t_end: end time [s]
                (default duration + settle).
            settle: extra time [s] holding the final target so the CLIK error decays.
        Returns:
            :class:`JointTrajectory` with ``t [N]``, per arm ``q [N, 7]``, ``qd [N, 7]``, and the Cartesian
            tracking errors ``pos_err [N]`` [m], ``rot_err [N]`` [rad] (max over both arms).
        """
        if not dt > 0.0:
            raise ValueError(f'dt must be positive, got {dt!r}')
        if dt * max(self.gains.k_pos, self.gains.k_rot) >= 1.0:  # discrete CLIK would overshoot / diverge
            raise ValueError(f'dt * gain must be < 1 (dt={dt} s, k_pos={self.gains.k_pos}, k_rot={self.gains.k_rot})')
        t_end = trajectory.duration + settle if t_end is None else t_end
        ts = np.arange(0.0, t_end + 0.5 * dt, dt)
        first = trajectory.sample(0.0)
        arms = tuple(first)
        q = {a: self._arm_q(q0, a) for a in arms}
        qs = {a: np.empty((len(ts), 7)) for a in arms}
        qds = {a: np.empty((len(ts), 7)) for a in arms}
        pos_err, rot_err = np.zeros(len(ts)), np.zeros(len(ts))
        for i, t in enumerate(ts):
            tgt = trajectory.sample(float(t)) if i else first
            qdot = self.velocity(q, tgt)
            for a in arms:
                p, R, _ = self.chains[a].fk(q[a])
                e = pose_error(p, R, tgt[a][0], tgt[a][1])
                pos_err[i] = max(pos_err[i], float(np.linalg.norm(e[:3])))
                rot_err[i] = max(rot_err[i], float(np.linalg.norm(e[3:])))
                qs[a][i], qds[a][i] = q[a], qdot[a]
                q[a] = np.clip(q[a] + dt * qdot[a], *self.limits[a])
        return JointTrajectory(ts, qs, qds, pos_err, rot_err)

    # ------------------------------------------------------------------------------------- solving
    def solve_batch(self, arm: str, q0: np.ndarray, p_d: np.ndarray, R_d: np.ndarray,
                    tol_pos: float = 1e-3, tol_rot: float = np.deg2rad(0.5), max_iter: int = 60,
                    restarts: int = 10, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                                               np.ndarray]:
        """Vectorised CLIK to N targets of one arm (damped Newton steps with the SR inverse + null space).

        Args:
            q0: ``[N, 7]`` (or ``[7]``, broadcast) start configurations [rad].
            p_d: ``[N, 3]`` target positions [m]; R_d: ``[N, 3, 3]`` target orientations (torso).
            restarts: unconverged rows restart this many times from seeded random configurations.
        Returns:
            ``(q [N,7] [rad], converged [N] bool, pos_err [N] [m], rot_err [N] [rad], iterations [N])``.
        """
        g = self.gains
        chain = self.chains[arm]
        lo, hi = self.limits[arm]
        p_d = np.atleast_2d(check_finite('target positions', p_d))
        R_d = check_finite('target rotations', R_d).reshape(-1, 3, 3)
        n = p_d.shape[0]
        q = np.clip(np.broadcast_to(check_finite('q0', q0), (n, 7)).copy(), lo, hi)
        conv = np.zeros(n, bool)
        iters = np.zeros(n, int)
        pe, re = np.full(n, np.inf), np.full(n, np.inf)
        rng = np.random.default_rng(seed)
        for attempt in range(restarts + 1):
            if attempt:
                todo = ~conv
                if not np.any(todo):
                    break
                q[todo] = rng.uniform(lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo), (int(todo.sum()), 7))
            active = np.nonzero(~conv)[0]
            for _ in range(max_iter):
                if active.size == 0:
                    break
                p, R, J = chain.fk(q[active])
                e = pose_error(p, R, p_d[active], R_d[active])
                pe[active] = np.linalg.norm(e[:, :3], axis=1)
                re[active] = np.linalg.norm(e[:, 3:], axis=1)
                ok = (pe[active] < tol_pos) & (re[active] < tol_rot)
                conv[active[ok]] = True
                active = active[~ok]
                if active.size == 0:
                    break
                e, J, qa = e[~ok], J[~ok], q[active]
                qd0 = np.clip(-g.solve_null * chan_dubey_gradient(qa, lo, hi), -0.1, 0.1)
                # Joint clamping: a joint at its limit whose step points outward is removed from the
                # Jacobian and the step recomputed, so the other joints take over instead of stalling.
                free = np.ones_like(qa)
                for _pass in range(2):
                    Jf = J * free[:, None, :]
                    Jp, _, N = sr_inverse(Jf, g.sigma_eps, g.lambda_max)
                    dq = np.einsum('nij,nj->ni', Jp, g.solve_step * e) + np.einsum('nij,nj->ni', N, qd0 * free)
                    out = ((qa + dq < lo + 1e-9) & (dq < 0)) | ((qa + dq > hi - 1e-9) & (dq > 0))
                    out &= (qa <= lo + 1e-6) | (qa >= hi - 1e-6)
                    if not np.any(out):
                        break
                    free = free * ~out
                big = np.max(np.abs(dq), axis=1, keepdims=True) / g.solve_max_dq
                dq = dq / np.maximum(big, 1.0)
                q[active] = np.clip(qa + dq, lo, hi)
                iters[active] += 1
        # final errors of rows that ran out of iterations
        if not np.all(conv):
            bad = np.nonzero(~conv)[0]
            p, R, _ = chain.fk(q[bad])
            e = pose_error(p, R, p_d[bad], R_d[bad])
            pe[bad] = np.linalg.norm(e[:, :3], axis=1)
            re[bad] = np.linalg.norm(e[:, 3:], axis=1)
        return q, conv, pe, re, iters

    def solve(self, q0: Mapping[str, float] | ArmQ, targets: Mapping[str, tuple], tol_pos: float = 1e-3,
              tol_rot: float = np.deg2rad(0.5), max_iter: int = 100, restarts: int = 5,
              raise_on_failure: bool = False) -> ClikResult:
        """Iterate CLIK to the ``targets`` (per arm) from ``q0`` until within ``tol_pos`` [m] / ``tol_rot`` [rad].

        The result respects the URDF joint limits. With ``raise_on_failure`` an unconverged arm raises
        :class:`UnreachableTarget` (residual = (pos_err [m], rot_err [rad])).
        """
        qs, conv, pe, re, it = {}, {}, {}, {}, {}
        for arm, tgt in targets.items():
            p_d, R_d, _ = self._target(tgt)
            q, c, e_p, e_r, n = self.solve_batch(arm, self._arm_q(q0, arm), p_d, R_d, tol_pos, tol_rot,
                                                 max_iter, restarts)
            qs[arm], conv[arm], pe[arm], re[arm], it[arm] = q[0], bool(c[0]), float(e_p[0]), float(e_r[0]), int(n[0])
            if raise_on_failure and not c[0]:
                raise UnreachableTarget(arm, (p_d, R_d), (pe[arm], re[arm]))
        return ClikResult(qs, conv, pe, re, it)


@dataclass(frozen=True)
class JointTrajectory:
    """Joint trajectory from :meth:`DualArmClik.track`.

    Attributes: ``t [N]`` [s]; ``q[arm] [N, 7]`` [rad]; ``qd[arm] [N, 7]`` [rad/s]; ``pos_err [N]`` [m],
    ``rot_err [N]`` [rad] Cartesian tracking error (max over arms) at each sample.
    """

    t: np.ndarray
    q: dict[str, np.ndarray]
    qd: dict[str, np.ndarray]
    pos_err: np.ndarray = field(repr=False)
    rot_err: np.ndarray = field(repr=False)

    def at(self, t: float) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Linear interpolation ``(q, qd)`` per arm at time ``t`` [s] (clamped)."""
        out_q, out_qd = {}, {}
        for a in self.q:
            out_q[a] = np.array([np.interp(t, self.t, self.q[a][:, k]) for k in range(7)])
            out_qd[a] = np.array([np.interp(t, self.t, self.qd[a][:, k]) for k in range(7)])
        return out_q, out_qd


Sampler = Callable[[float], Mapping[str, tuple]]
