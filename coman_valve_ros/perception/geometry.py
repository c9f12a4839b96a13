"""Pinhole camera model and rigid-transform helpers for valve perception (pure numpy).

Frames: the camera frame is the OPTICAL frame (z forward, x right, y down), as the URDF link ``camera``.
Transforms are 4x4 homogeneous matrices ``T_a_b`` mapping points expressed in frame ``b`` into frame ``a``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coman_valve_ros.core.rotations import matrix_to_quaternion, quaternion_to_matrix


class CameraModelError(ValueError):
    """Intrinsics that cannot describe a pinhole camera (carries the offending values)."""

    def __init__(self, message: str, values: object = None) -> None:
        super().__init__(f'{message}: {values!r}' if values is not None else message)
        self.values = values


@dataclass(frozen=True)
class PinholeCamera:
    """Pinhole intrinsics of the registered colour/depth pair.

    fx, fy: focal lengths [px]; cx, cy: principal point [px]; width, height: image size [px].
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        vals = (self.fx, self.fy, self.cx, self.cy)
        if not all(np.isfinite(v) for v in vals) or self.fx <= 0.0 or self.fy <= 0.0:
            raise CameraModelError('focal lengths must be finite and > 0', vals)
        if self.width <= 0 or self.height <= 0:
            raise CameraModelError('image size must be > 0', (self.width, self.height))

    @classmethod
    def from_k(cls, k: np.ndarray | list[float], width: int, height: int) -> 'PinholeCamera':
        """From a row-major 3x3 camera matrix K (CameraInfo.k) [px] and the image size [px]."""
        k = np.asarray(k, dtype=float).reshape(3, 3)
        return cls(fx=float(k[0, 0]), fy=float(k[1, 1]), cx=float(k[0, 2]), cy=float(k[1, 2]),
                   width=int(width), height=int(height))

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float, vfov_deg: float) -> 'PinholeCamera':
        """From horizontal/vertical field of view [deg]; principal point at the image centre."""
        fx = 0.5 * width / np.tan(np.radians(hfov_deg) / 2.0)
        fy = 0.5 * height / np.tan(np.radians(vfov_deg) / 2.0)
        return cls(fx=fx, fy=fy, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0, width=width, height=height)

    @property
    def k(self) -> np.ndarray:
        """The 3x3 camera matrix [px]."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def backproject(self, u: np.ndarray, v: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Pixels (u column, v row) [px] with depth z [m] (along the optical axis) -> Nx3 points [m]."""
        x = (u - self.cx) * z / self.fx
        y = (v - self.cy) * z / self.fy
        return np.column_stack((x, y, z))

    def project(self, points: np.ndarray) -> np.ndarray:
        """Nx3 points [m] in the camera frame -> Nx2 pixel coordinates (u, v) [px] (z must be > 0)."""
        points = np.atleast_2d(points)
        z = points[:, 2]
        return np.column_stack((self.fx * points[:, 0] / z + self.cx, self.fy * points[:, 1] / z + self.cy))


def transform_points(t_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to Nx3 points [m]: returns the points in frame a."""
    return points_b @ t_a_b[:3, :3].T + t_a_b[:3, 3]


def orthonormal_basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing unit ``axis`` to an orthonormal basis (any rotation about it)."""
    x, y, z = float(axis[0]), float(axis[1]), float(axis[2])
    # axis x helper, with helper = x-axis (or y-axis when axis is close to x); written out (np.cross is slow
    # for single vectors and this runs in every Gauss-Newton iteration).
    e1 = np.array([0.0, z, -y]) if abs(x) < 0.9 else np.array([-z, 0.0, x])
    e1 /= np.sqrt(e1 @ e1)
    return e1, np.array([y * e1[2] - z * e1[1], z * e1[0] - x * e1[2], x * e1[1] - y * e1[0]])


#: the torso's up direction
UP = np.array([0.0, 0.0, 1.0])


def valve_frame_rotation(axis: np.ndarray, up: np.ndarray = UP) -> np.ndarray:
    """Rotation matrix (columns x, y, z) of the valve frame: z = ``axis``, x horizontal where possible.

    x = normalize(up x z): for a valve facing the robot (z ~ -x_torso) this is x to the robot's right,
    y = z x x = up, i.e. "x right, y up, z toward the viewer" as seen from the robot. When the axis is
    (nearly) vertical, up x z degenerates and x falls back to the torso x axis projected onto the face.
    """
    z = axis / np.linalg.norm(axis)
    x = np.cross(up, z)
    if np.linalg.norm(x) < 1e-3:
        fallback = np.array([1.0, 0.0, 0.0])
        x = fallback - z * float(fallback @ z)
    x /= np.linalg.norm(x)
    return np.column_stack((x, np.cross(z, x), z))


def rotation_to_quaternion(rot: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix -> unit quaternion (x, y, z, w), w >= 0, as an array: the conversion is
    :func:`coman_valve_ros.core.rotations.matrix_to_quaternion` (a tuple); this only gives perception's callers
    an ndarray."""
    return np.array(matrix_to_quaternion(rot))


def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) -> 3x3 rotation matrix (:mod:`coman_valve_ros.core.rotations`)."""
    return quaternion_to_matrix(*np.asarray(q, dtype=float))
