"""Trajectory generation (paper Sec. III-A): quintic point-to-point and circular valve arcs (Fig. 4).

Pure module (no rclpy). All poses are in the torso frame [m]; time in seconds [s]. A trajectory's
``sample(t)`` returns ``(p [3] [m], R [3,3], v [3] [m/s], w [3] [rad/s])``; ``t`` is clamped to ``[0, T]``
(before the start: the start pose at rest; after the end: the end pose at rest).
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from coman_valve_ros.core.errors import check_finite
from coman_valve_ros.core.kinematics import ARMS, axis_angle_matrix

Sample = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def quintic_profile(t: float | np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fifth-order time scaling s(t) = 10 tau^3 - 15 tau^4 + 6 tau^5, tau = t/T, clamped to [0, 1].

    Zero velocity and acceleration at both ends.

    Args:
        t: time(s) [s]; T: duration [s] (> 0).
    Returns:
        ``(s [-], sd [1/s], sdd [1/s^2])`` with the shape of ``t``.
    """
    if not T > 0.0 or not np.isfinite(T):
        raise ValueError(f'duration T must be positive and finite, got {T!r}')
    if type(t) is float:    # the 1 kHz path (one sample per tick): plain float arithmetic, ~10x fewer us
        tau = t / T
        tau = 0.0 if tau < 0.0 else 1.0 if tau > 1.0 else tau       # (NaN stays NaN, like np.clip)
        u = 1.0 - tau
        return (tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau ** 2), 30.0 * tau ** 2 * u ** 2 / T,
                60.0 * tau * u * (1.0 - 2.0 * tau) / T ** 2)
    tau = np.clip(np.asarray(t, dtype=float) / T, 0.0, 1.0)
    s = tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau ** 2)
    sd = 30.0 * tau ** 2 * (1.0 - tau) ** 2 / T
    sdd = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / T ** 2
    return s, sd, sdd


def rotation_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle [rad], angle in [0, pi]) of ``R[..., 3, 3]``; robust also near pi."""
    R = np.asarray(R, dtype=float)
    Rb = R.reshape(-1, 3, 3)
    w = 0.5 * np.stack((Rb[:, 2, 1] - Rb[:, 1, 2], Rb[:, 0, 2] - Rb[:, 2, 0], Rb[:, 1, 0] - Rb[:, 0, 1]), -1)
    s = np.linalg.norm(w, axis=-1)
    c = 0.5 * (np.trace(Rb, axis1=-2, axis2=-1) - 1.0)
    ang = np.arctan2(s, c)
    out = w * np.where(s > 1e-9, ang / np.maximum(s, 1e-300), 1.0)[:, None]
    for i in np.nonzero(ang > np.pi - 1e-4)[0]:  # rare: sin(angle) ~ 0, axis from R + I ~ 2 a a^T
        B = 0.5 * (Rb[i] + np.eye(3))
        a = B[:, int(np.argmax(np.diag(B)))]
        a = a / np.linalg.norm(a)
        out[i] = a * ang[i] * (-1.0 if a @ w[i] < 0.0 else 1.0)
    return out.reshape(R.shape[:-1])


def rotation_exp(v: np.ndarray) -> np.ndarray:
    """Rotation matrix of rotation vector ``v[..., 3]`` [rad]."""
    v = np.asarray(v, dtype=float)
    ang = np.linalg.norm(v, axis=-1)
    axis = v / np.where(ang > 1e-12, ang, 1.0)[..., None]
    return axis_angle_matrix(axis, ang)


@dataclass(frozen=True)
class CartesianQuintic:
    """Quintic point-to-point motion of one hand from ``(p0, R0)`` to ``(p1, R1)`` in duration ``T`` [s].

    Position: straight line; orientation: geodesic ``R0 exp(s log(R0^T R1))``; both with the quintic s(t),
    so velocity and acceleration are zero at both ends.
    """

    p0: np.ndarray
    R0: np.ndarray
    p1: np.ndarray
    R1: np.ndarray
    T: float
    _axis_angle: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ('p0', 'R0', 'p1', 'R1'):
            object.__setattr__(self, name, check_finite(name, getattr(self, name)))
        if not self.T > 0.0:
            raise ValueError(f'duration T must be positive, got {self.T!r}')
        object.__setattr__(self, '_axis_angle', rotation_log(self.R0.T @ self.R1))

    @property
    def duration(self) -> float:
        """Duration [s]."""
        return float(self.T)

    def sample(self, t: float) -> Sample:
        """``(p [m], R, v [m/s], w [rad/s])`` at time ``t`` [s], all in torso."""
        s, sd, _ = quintic_profile(t, self.T)
        p = self.p0 + s * (self.p1 - self.p0)
        v = sd * (self.p1 - self.p0)
        R = self.R0 @ pin.exp3(s * self._axis_angle)     # (= rotation_exp, one C++ call at 1 kHz)
        # The rotation axis is constant in R0's frame, so w_torso = R0 (axis angle) sd.
        w = self.R0 @ (self._axis_angle * sd)
        return p, R, v, w


@dataclass(frozen=True)
class ValveArc:
    """Both hands moving on the valve rim as the valve turns by ``rotation`` [rad] (paper Fig. 4).

    Args:
        center: ``[3]`` valve centre in torso [m].
        R_valve: ``[3,3]`` valve frame in torso; z = rotation axis, out of the face toward the robot.
        radius: rim radius [m].
        hand_angles: per arm, angle [rad] of the grasp point on the rim, measured in the valve x-y plane from
            the valve x axis (right-handed about valve z), at the start of the arc.
        rotation: valve rotation to perform [rad] (right-handed about valve z).
        T: duration [s]; the angle follows the quintic profile (zero velocity/acceleration at both ends).
        hand_frames: per arm, the hand orientation ``[3,3]`` at the start. Default: paper Fig. 4 frames with
            x tangent in the direction of motion, z into the valve face (= -valve z), y = z x x.
            Each frame is carried rigidly by the valve rotation, so x stays tangent to the rim.
    """

    center: np.ndarray
    R_valve: np.ndarray
    radius: float
    hand_angles: Mapping[str, float]
    rotation: float
    T: float
    hand_frames: Mapping[str, np.ndarray] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, 'center', check_finite('center', self.center))
        object.__setattr__(self, 'R_valve', check_finite('R_valve', self.R_valve))
        check_finite('radius', self.radius)
        check_finite('rotation', self.rotation)
        if not self.radius > 0.0 or not self.T > 0.0:
            raise ValueError(f'radius and T must be positive, got {self.radius!r}, {self.T!r}')
        frames = dict(self.hand_frames) if self.hand_frames is not None else {
            arm: self.default_hand_frame(self.hand_angles[arm]) for arm in self.hand_angles}
        object.__setattr__(self, 'hand_frames', {a: check_finite(f'hand_frames[{a}]', R) for a, R in frames.items()})

    @property
    def duration(self) -> float:
        """Duration [s]."""
        return float(self.T)

    @property
    def axis(self) -> np.ndarray:
        """Valve rotation axis (valve z) in torso."""
        return self.R_valve[:, 2]

    def rim_point(self, angle: float) -> np.ndarray:
        """Point of the rim at ``angle`` [rad] from valve x (in torso) [m]."""
        return self.center + self.radius * (np.cos(angle) * self.R_valve[:, 0] + np.sin(angle) * self.R_valve[:, 1])

    def tangent(self, angle: float) -> np.ndarray:
        """Unit rim tangent at ``angle`` for positive rotation (valve z x radial) in torso."""
        return -np.sin(angle) * self.R_valve[:, 0] + np.cos(angle) * self.R_valve[:, 1]

    def default_hand_frame(self, angle: float) -> np.ndarray:
        """Fig. 4 hand frame at rim ``angle``: x = tangent along the commanded rotation, z = -valve z."""
        x = self.tangent(angle) * (1.0 if self.rotation >= 0.0 else -1.0)
        z = -self.R_valve[:, 2]
        return np.column_stack((x, np.cross(z, x), z))

    def angle(self, t: float) -> tuple[float, float, float]:
        """Valve angle (theta [rad], theta_dot [rad/s], theta_ddot [rad/s^2]) at time ``t`` [s]."""
        s, sd, sdd = quintic_profile(t, self.T)
        return float(self.rotation * s), float(self.rotation * sd), float(self.rotation * sdd)

    def sample_arm(self, arm: str, t: float) -> Sample:
        """``(p [m], R, v [m/s], w [rad/s])`` of ``arm``'s hand at time ``t`` [s] in torso."""
        th, thd, _ = self.angle(t)
        rot = axis_angle_matrix(self.axis, th)
        p = self.center + rot @ (self.rim_point(self.hand_angles[arm]) - self.center)
        R = rot @ self.hand_frames[arm]
        w = self.axis * thd
        v = np.cross(w, p - self.center)
        return p, R, v, w

    def sample(self, t: float) -> dict[str, Sample]:
        """Both hands: ``{'left': (p, R, v, w), 'right': (...)}`` at time ``t`` [s]."""
        return {arm: self.sample_arm(arm, t) for arm in self.hand_angles}


@dataclass(frozen=True)
class DualArmTrajectory:
    """Two single-hand trajectories (anything with ``sample(t)`` and ``duration``) run together."""

    left: CartesianQuintic
    right: CartesianQuintic

    @property
    def duration(self) -> float:
        """Duration [s] (the longer of the two)."""
        return max(self.left.duration, self.right.duration)

    def sample(self, t: float) -> dict[str, Sample]:
        """``{'left': (p, R, v, w), 'right': (...)}`` at time ``t`` [s]."""
        return {'left': self.left.sample(t), 'right': self.right.sample(t)}


def dual_quintic(start: Mapping[str, tuple[np.ndarray, np.ndarray]],
                 goal: Mapping[str, tuple[np.ndarray, np.ndarray]], T: float) -> DualArmTrajectory:
    """Quintic point-to-point for both hands from ``start[arm] = (p, R)`` to ``goal[arm]`` in ``T`` [s]."""
    return DualArmTrajectory(*(CartesianQuintic(start[a][0], start[a][1], goal[a][0], goal[a][1], T)
                               for a in ARMS))
