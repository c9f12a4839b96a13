"""Shapes of the scene markers (pure, no rclpy): the valve as a torus, its spokes, stiffness ellipsoids, force
arrows. :mod:`coman_valve_ros.nodes.markers_node` turns them into visualization_msgs/Marker.

Every function returns numpy arrays in the frame of the thing it draws (the valve frame: z = rotation axis;
a hand frame; a sensor frame), in [m].
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from coman_valve_ros.core.rotations import matrix_to_quaternion


class MarkerGeometryError(ValueError):
    """A shape that cannot be drawn (``what``) from this input (``value``): not finite, not symmetric, ..."""

    def __init__(self, what: str, value: object, reason: str) -> None:
        super().__init__(f'{what}: {reason} ({value!r})')
        self.what, self.value, self.reason = what, value, reason


def torus_triangles(radius: float, tube: float, n_major: int = 32, n_minor: int = 8) -> np.ndarray:
    """Triangles [n_major * n_minor * 2 * 3, 3] [m] of a torus about the z axis: rim ``radius`` (centre of the
    tube) and ``tube`` radius [m], as a TRIANGLE_LIST marker takes them (three points per triangle, outward-facing:
    counter-clockwise seen from outside)."""
    if not (math.isfinite(radius) and math.isfinite(tube) and 0.0 < tube < radius):
        raise MarkerGeometryError('torus', (radius, tube), 'need finite 0 < tube < radius [m]')
    u = np.linspace(0.0, 2.0 * math.pi, n_major + 1)          # about the valve axis
    v = np.linspace(0.0, 2.0 * math.pi, n_minor + 1)          # about the tube
    U, V = np.meshgrid(u, v, indexing='ij')
    ring = radius + tube * np.cos(V)
    P = np.stack([ring * np.cos(U), ring * np.sin(U), tube * np.sin(V)], axis=-1)     # [n_major+1, n_minor+1, 3]
    a, b = P[:-1, :-1], P[1:, :-1]          # quad corners: (i, j), (i+1, j), (i+1, j+1), (i, j+1)
    c, d = P[1:, 1:], P[:-1, 1:]
    tris = np.concatenate([np.stack([a, b, c], axis=2), np.stack([a, c, d], axis=2)], axis=1)
    return tris.reshape(-1, 3)


def spoke_segments(radius: float, angles: np.ndarray | list[float]) -> np.ndarray:
    """Line segments [2 * len(angles), 3] [m] from the hub to the rim along each spoke direction ``angles`` [rad]
    (about z, from x), as a LINE_LIST marker takes them."""
    a = np.asarray(angles, dtype=float).reshape(-1)
    if not np.all(np.isfinite(a)):
        raise MarkerGeometryError('spokes', a.tolist(), 'angles not finite')
    rim = np.stack([radius * np.cos(a), radius * np.sin(a), np.zeros_like(a)], axis=1)
    out = np.zeros((2 * len(a), 3))
    out[1::2] = rim
    return out


@dataclass(frozen=True)
class Ellipsoid:
    """A SPHERE marker's shape: ``scale`` = the three diameters [m] along the axes of ``quaternion`` (x, y, z, w)."""

    scale: np.ndarray
    quaternion: tuple[float, float, float, float]
    eigenvalues: np.ndarray          # the stiffness along those axes [N/m]

    @property
    def indefinite(self) -> bool:
        """A negative eigenvalue: no stiffness ellipsoid exists (drawn at ``min_diameter`` along that axis)."""
        return bool(np.any(self.eigenvalues < 0.0))


def stiffness_ellipsoid(K: np.ndarray, metres_per_unit: float, max_diameter: float,
                        min_diameter: float = 0.005) -> Ellipsoid:
    """The stiffness ellipsoid of a translational stiffness ``K`` [3, 3] [N/m] (the upper-left block of a 6x6
    Cartesian stiffness): its axes are K's eigenvectors, and its diameter along each is that eigenvalue times
    ``metres_per_unit`` [m per N/m], clipped to [``min_diameter``, ``max_diameter``] [m] so that both a planned
    100 N/m and a realized 20,000 N/m stay visible (a negative eigenvalue, along which K pushes away, gets the
    smallest: see :attr:`Ellipsoid.indefinite`). ``K`` is symmetrized first (a realized stiffness is symmetric
    only to rounding); a non-finite ``K`` raises :class:`MarkerGeometryError`."""
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise MarkerGeometryError('stiffness ellipsoid', K.tolist(), 'need a finite 3x3 matrix [N/m]')
    w, V = np.linalg.eigh(0.5 * (K + K.T))
    if np.linalg.det(V) < 0.0:
        V[:, 2] = -V[:, 2]           # a rotation, not a reflection
    scale = np.clip(np.maximum(w, 0.0) * metres_per_unit, min_diameter, max_diameter)
    return Ellipsoid(scale, matrix_to_quaternion(V), w)


def force_arrow(force: np.ndarray, metres_per_newton: float, max_length: float) -> np.ndarray | None:
    """Start and end [2, 3] [m] of an ARROW marker for ``force`` [N] applied at the frame origin: its length is
    ``|force| * metres_per_newton``, at most ``max_length`` [m]. None for a zero or non-finite force."""
    f = np.asarray(force, dtype=float).reshape(3)
    n = float(np.linalg.norm(f))
    if not math.isfinite(n) or n < 1e-9:
        return None
    length = min(n * metres_per_newton, max_length)
    return np.array([np.zeros(3), f / n * length])


def translational_block(K6: np.ndarray | list[float]) -> np.ndarray:
    """The translational [3, 3] block [N/m] of a row-major 6x6 stiffness ``K6`` [36] (ImpedanceState arms)."""
    K = np.asarray(K6, dtype=float)
    if K.size != 36:
        raise MarkerGeometryError('stiffness', K.size, 'need 36 values (row-major 6x6)')
    return K.reshape(6, 6)[:3, :3]
