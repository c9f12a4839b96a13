"""RGB-D camera model (Xtion-like) for the simulator: intrinsics, OpenGL matrices, depth noise.

Pure numpy (PyBullet is called by :mod:`coman_valve_ros.simulation.world`). Pinhole model with square
pixels: fy = fx = (h/2) / tan(fov_v/2). Principal point (ROS/OpenCV convention, pixel centres at
integer coordinates) as PyBullet's TinyRenderer actually rasterises: it samples pixel column i at
NDC x = 2 i / w - 1 and row v at NDC y = 1 - 2 (v + 1) / h, so cx = w/2 and cy = h/2 - 1 (measured with
markers at known points, test/test_sim_camera.py; within 0.1 px).
Depth is z-depth along the optical axis [m] (what a 32FC1 depth image holds), registered to colour.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class CameraParams:
    """Camera settings. Angles [deg], ranges [m]."""

    width: int = 320                     # [px]; 640x480 costs ~4x the render time (see sim/README.md)
    height: int = 240                    # [px]
    fov_vertical_deg: float = 45.0       # Xtion: ~58 x 45 deg at 4:3
    min_range: float = 0.4               # [m] closer -> NaN (no return)
    max_range: float = 4.0               # [m] farther -> NaN
    depth_noise_std_1m: float = 0.0015   # [m] Gaussian std at 1 m, grows with z^2 (structured light)
    depth_dropout: float = 0.01          # probability that a valid pixel returns NaN
    near_plane: float = 0.05             # [m] OpenGL clip planes (not sensor limits)
    far_plane: float = 8.0               # [m]
    # TinyRenderer's cost is mostly pixel fill and the floor fills a third of the image: hiding the floor
    # from the camera (white background, NaN depth there) makes a frame ~3.5x cheaper (24 -> 7 ms).
    render_ground: bool = True

    def validate(self) -> None:
        if not (16 <= self.width <= 1280 and 16 <= self.height <= 960):
            raise ValueError(f'camera size {self.width}x{self.height} out of 16..1280 x 16..960')
        if not (10.0 <= self.fov_vertical_deg <= 120.0):
            raise ValueError(f'fov_vertical_deg {self.fov_vertical_deg} out of 10..120')
        if not (0.0 < self.min_range < self.max_range):
            raise ValueError('need 0 < min_range < max_range')
        if not (0.0 <= self.depth_dropout < 1.0) or self.depth_noise_std_1m < 0.0:
            raise ValueError('need 0 <= depth_dropout < 1 and depth_noise_std_1m >= 0')


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics [px]."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def k(self) -> np.ndarray:
        """3x3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, p_cam: np.ndarray) -> np.ndarray:
        """Pixel (u, v) of a point in the optical frame [m] (z > 0)."""
        return np.array([self.fx * p_cam[0] / p_cam[2] + self.cx, self.fy * p_cam[1] / p_cam[2] + self.cy])


def intrinsics(p: CameraParams) -> Intrinsics:
    f = (p.height / 2.0) / math.tan(math.radians(p.fov_vertical_deg) / 2.0)
    return Intrinsics(p.width, p.height, f, f, p.width / 2.0, p.height / 2.0 - 1.0)


def view_matrix(position: np.ndarray, rotation: np.ndarray) -> list[float]:
    """OpenGL view matrix (column-major, 16 floats) of an optical frame (z fwd, x right, y down).

    ``rotation`` is world<-optical (3x3). The GL camera looks along -z_gl with y_gl up, so
    R_gl = R_opt diag(1, -1, -1); view = inverse(world<-gl)."""
    r_gl = rotation @ np.diag([1.0, -1.0, -1.0])
    view = np.eye(4)
    view[:3, :3] = r_gl.T
    view[:3, 3] = -r_gl.T @ position
    return view.T.reshape(-1).tolist()       # column-major


def projection_matrix(p: CameraParams) -> list[float]:
    """OpenGL projection (column-major) matching :func:`intrinsics`."""
    n, f = p.near_plane, p.far_plane
    t = math.tan(math.radians(p.fov_vertical_deg) / 2.0)
    aspect = p.width / p.height
    proj = np.array([[1.0 / (aspect * t), 0.0, 0.0, 0.0],
                     [0.0, 1.0 / t, 0.0, 0.0],
                     [0.0, 0.0, -(f + n) / (f - n), -2.0 * f * n / (f - n)],
                     [0.0, 0.0, -1.0, 0.0]])
    return proj.T.reshape(-1).tolist()


def depth_from_zbuffer(zbuf: np.ndarray, p: CameraParams) -> np.ndarray:
    """Metric z-depth [m] from PyBullet's non-linear depth buffer in [0, 1]; background -> NaN."""
    n, f = p.near_plane, p.far_plane
    z = np.asarray(zbuf, dtype=np.float64)
    depth = f * n / (f - (f - n) * z)
    depth[z >= 1.0 - 1e-7] = np.nan
    return depth


def sensor_depth(depth: np.ndarray, p: CameraParams, rng: np.random.Generator) -> np.ndarray:
    """Apply the structured-light sensor model: range limits, z^2 noise, random dropout -> float32."""
    out = depth.copy()
    valid = np.isfinite(out) & (out >= p.min_range) & (out <= p.max_range)
    if p.depth_noise_std_1m > 0.0:
        noise = rng.standard_normal(out.shape) * p.depth_noise_std_1m * np.square(np.nan_to_num(out))
        out = out + noise
    if p.depth_dropout > 0.0:
        valid &= rng.random(out.shape) >= p.depth_dropout
    out[~valid] = np.nan
    return out.astype(np.float32)


def image_fields(rgb: np.ndarray, depth: np.ndarray, k: Intrinsics) -> tuple[dict, dict]:
    """The sensor_msgs/Image fields (all but the header) of a frame: colour ``rgb8`` (h, w, 3 uint8) and depth
    ``32FC1`` (h, w) [m], little endian."""
    color = {'height': k.height, 'width': k.width, 'encoding': 'rgb8', 'is_bigendian': 0, 'step': 3 * k.width,
             'data': rgb.tobytes()}
    z = {'height': k.height, 'width': k.width, 'encoding': '32FC1', 'is_bigendian': 0, 'step': 4 * k.width,
         'data': np.ascontiguousarray(depth, dtype='<f4').tobytes()}
    return color, z


def camera_info_fields(k: Intrinsics) -> dict:
    """The sensor_msgs/CameraInfo fields (all but the header) of the pinhole camera ``k``: no distortion."""
    return {'height': k.height, 'width': k.width, 'distortion_model': 'plumb_bob', 'd': [0.0] * 5,
            'k': [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0], 'r': [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            'p': [k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0]}
