"""Beyond the paper: the arm posture (self-motion of a 7-DOF arm) that best realizes a desired hand stiffness.

A 7-joint arm holding its hand still can still swing its elbow (a one-dimensional self-motion). With diagonal
joint stiffness the Cartesian stiffness the arm can realize, ``(J K_J^-1 J^T)^-1``, depends on that swing: at
one elbow position the joint springs that make the hand stiff along the valve tangent (hand x) also make it
stiff into the valve face (hand z), at another they do not. Measured on the demo's Rotate (issue 20): the right
arm's posture realized hand z at 3.9 x the desired 100 N/m while k_x adapted, and a swing of the elbow found
here brings it to about 1.1.

:func:`realizable_posture` sweeps the self-motion at fixed hand pose (the null-space direction of J, each sample
pulled back onto the hand pose by damped Newton steps), fits the joint stiffness at each sample
(:func:`~coman_valve_ros.core.impedance.joint_stiffness_realized`) and returns the posture with the lowest
weighted fit error. The CLIK then pulls its null-space motion towards it (``ClikGains.k_posture``). Pure numpy.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coman_valve_ros.core.impedance import (FIT_WEIGHTS_DEFAULT, K_JOINT_MAX_DEFAULT, K_JOINT_MIN_DEFAULT,
                                            joint_stiffness_realized, realized_stiffness, rotate_jacobian)
from coman_valve_ros.core.clik import pose_error


@dataclass(frozen=True)
class PostureChoice:
    """Result of :func:`realizable_posture`: the chosen arm configuration ``q`` [7] [rad], its weighted fit
    error and the start's [-], the realized / desired diagonal there (hand frame, x y z then rotations) [-]."""

    q: np.ndarray
    error: float
    error_start: float
    diagonal_ratio: np.ndarray


def _fit_error(J_hand: np.ndarray, K_d: np.ndarray, w: np.ndarray, k_min: np.ndarray,
               k_max: np.ndarray) -> tuple[float, np.ndarray]:
    """Weighted relative fit error [-] and realized / desired diagonal [-] of the realized fit at ``J_hand``."""
    k = joint_stiffness_realized(J_hand, K_d, k_min, k_max, iterations=10, weights=w)
    K_c = realized_stiffness(J_hand, k)
    W2 = w[:, None] * w[None, :]
    err = float(np.linalg.norm((K_c - K_d) * W2) / np.linalg.norm(K_d * W2))
    return err, np.diag(K_c) / np.diag(K_d)


def realizable_posture(chain, q0: np.ndarray, K_d_hand: np.ndarray, limits: tuple[np.ndarray, np.ndarray],
                       weights: np.ndarray | tuple[float, ...] = FIT_WEIGHTS_DEFAULT,
                       k_min: np.ndarray | tuple[float, ...] = K_JOINT_MIN_DEFAULT,
                       k_max: np.ndarray | tuple[float, ...] = K_JOINT_MAX_DEFAULT,
                       swing: float = 0.8, samples: int = 9, newton_steps: int = 12,
                       tolerance: float = 1e-4) -> PostureChoice:
    """The self-motion of ``chain`` at the hand pose of ``q0`` [7] [rad] whose realized stiffness best fits
    ``K_d_hand`` [6x6] (in the hand frame, [N/m | Nm/rad]).

    Args:
        chain: the arm's kinematic chain (``fk(q [n, 7]) -> (p [n, 3], R [n, 3, 3], J [n, 6, 7])``, torso).
        limits: joint limits ``(lo [7], hi [7])`` [rad]; weights: the fit's (see FIT_WEIGHTS_DEFAULT).
        swing: how far along the null-space direction to look, each way [rad of joint motion];
        samples: points of the sweep (odd: the start is one); newton_steps, tolerance [m, rad]: the pull-back
            onto the hand pose (samples that do not reach it within the tolerance are left out).
    Returns:
        :class:`PostureChoice` (``q0`` itself when no other sample fits better).
    """
    lo, hi = (np.asarray(x, float) for x in limits)
    w = np.asarray(weights, float)
    k_lo, k_hi = np.asarray(k_min, float), np.asarray(k_max, float)
    q0 = np.clip(np.asarray(q0, float), lo, hi)
    p0, R0, J0 = (a[0] for a in chain.fk(q0[None]))
    _, _, vt = np.linalg.svd(J0)
    n = vt[-1] / np.max(np.abs(vt[-1]))            # the self-motion direction, largest joint step = 1 rad
    err0, ratio0 = _fit_error(rotate_jacobian(R0, J0), K_d_hand, w, k_lo, k_hi)
    best = (err0, q0, ratio0)
    for s in np.linspace(-swing, swing, samples):
        if s == 0.0:
            continue
        q = _pull_back(chain, np.clip(q0 + s * n, lo, hi), p0, R0, lo, hi, newton_steps, tolerance)
        if q is None:
            continue
        _, R, J = (a[0] for a in chain.fk(q[None]))
        err, ratio = _fit_error(rotate_jacobian(R, J), K_d_hand, w, k_lo, k_hi)
        if err < best[0]:
            best = (err, q, ratio)
    return PostureChoice(best[1], best[0], err0, best[2])


def _pull_back(chain, q: np.ndarray, p0: np.ndarray, R0: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               steps: int, tolerance: float) -> np.ndarray | None:
    """Damped Newton steps from ``q`` back onto the hand pose ``(p0, R0)``; None if it is not reached."""
    for _ in range(steps):
        p, R, J = (a[0] for a in chain.fk(q[None]))
        e = pose_error(p, R, p0, R0)
        if np.max(np.abs(e)) < tolerance:
            return q
        JJt = J @ J.T + 1e-6 * np.eye(6)
        q = np.clip(q + J.T @ np.linalg.solve(JJt, e), lo, hi)
    p, R, _ = (a[0] for a in chain.fk(q[None]))
    e = pose_error(p, R, p0, R0)
    return q if np.max(np.abs(e)) < tolerance else None
