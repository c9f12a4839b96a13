"""Planar rigid motions (SE(2)) for step planning and leg odometry.

Pure helpers (numpy only for :meth:`Pose2D.as_matrix`). A :class:`Pose2D` is a planar pose
``(x [m], y [m], theta [rad])``; ``theta`` is kept *unwrapped* (continuous) so that "turn 4 rad
counter-clockwise" stays a 4 rad turn and odometry heading accumulates without jumps. Composition ``a @ b`` is
"b expressed in the frame of a" (a then b).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def wrap_angle(angle: float) -> float:
    """``angle`` [rad] wrapped to (-pi, pi] [rad]."""
    wrapped = math.remainder(angle, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


@dataclass(frozen=True)
class Pose2D:
    """A planar pose / displacement: position ``x``, ``y`` [m] and heading ``theta`` [rad] (unwrapped)."""

    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0

    def __matmul__(self, other: 'Pose2D') -> 'Pose2D':
        """Compose: ``other`` is expressed in this pose's frame; returns it in this pose's parent frame."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        return Pose2D(self.x + c * other.x - s * other.y,
                      self.y + s * other.x + c * other.y,
                      self.theta + other.theta)

    def inverse(self) -> 'Pose2D':
        """The inverse motion: ``p.inverse() @ p == Pose2D()``."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        return Pose2D(-c * self.x - s * self.y, s * self.x - c * self.y, -self.theta)

    def transform_point(self, px: float, py: float) -> tuple[float, float]:
        """A point [m] given in this pose's frame, expressed in the parent frame [m]."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        return self.x + c * px - s * py, self.y + s * px + c * py

    def as_matrix(self) -> np.ndarray:
        """This pose as a 4x4 homogeneous transform [m] (a rotation about z, no height change)."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        T = np.eye(4)
        T[:2, :2] = [[c, -s], [s, c]]
        T[0, 3], T[1, 3] = self.x, self.y
        return T

    @property
    def distance(self) -> float:
        """Length of the translation [m]."""
        return math.hypot(self.x, self.y)

    def is_finite(self) -> bool:
        return all(math.isfinite(v) for v in (self.x, self.y, self.theta))


def _v_coeffs(theta: float) -> tuple[float, float]:
    """Coefficients (a, b) of the SE(2) left Jacobian V = [[a, -b], [b, a]] for heading change ``theta``."""
    if abs(theta) < 1e-6:
        return 1.0 - theta * theta / 6.0, theta / 2.0 - theta ** 3 / 24.0
    return math.sin(theta) / theta, (1.0 - math.cos(theta)) / theta


def se2_log(pose: Pose2D) -> tuple[float, float, float]:
    """Body twist ``(vx [m], vy [m], w [rad])`` whose unit-time exponential is ``pose`` (constant-curvature arc).

    Uses the unwrapped ``theta``; singular only for theta = 2 pi k, k != 0 (a full turn with a translation has no
    constant-curvature arc) - raises :class:`ValueError` there.
    """
    a, b = _v_coeffs(pose.theta)
    det = a * a + b * b
    if det < 1e-9:
        raise ValueError(f'se2_log undefined for theta={pose.theta:.6f} rad (multiple of 2 pi) with translation')
    # V^-1 = [[a, b], [-b, a]] / det
    vx = (a * pose.x + b * pose.y) / det
    vy = (-b * pose.x + a * pose.y) / det
    return vx, vy, pose.theta


def se2_exp(vx: float, vy: float, w: float) -> Pose2D:
    """Pose reached by following the body twist ``(vx [m], vy [m], w [rad])`` for unit time."""
    a, b = _v_coeffs(w)
    return Pose2D(a * vx - b * vy, b * vx + a * vy, w)


def se2_fraction(pose: Pose2D, fraction: float) -> Pose2D:
    """The pose a ``fraction`` [-] of the way along the constant-curvature arc from identity to ``pose``."""
    vx, vy, w = se2_log(pose)
    return se2_exp(fraction * vx, fraction * vy, fraction * w)
