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
    # Structured light (Xtion / Kinect v1): depth from the disparity of a projected IR pattern.
    baseline: float = 0.075              # [m] projector to IR camera
    ir_focal_px: float = 570.0           # [px] IR camera focal length at its native 640x480
    disparity_step_px: float = 0.125     # [px] disparity resolution (1/8 px sub-pixel); 0 = not quantised
    dark_luminance: float = 0.08         # [0..1] rendered luminance below which the pattern is not seen ...
    dark_dropout: float = 0.8            # ... and the pixel returns nothing with this probability
    max_incidence_deg: float = 80.0      # [deg] a surface seen more obliquely returns nothing (90: no limit)
    flying_pixel_jump: float = 0.03      # [m per m of range] a farther neighbour this much behind = a depth edge
    flying_pixel_rate: float = 0.5       # probability that a pixel on a depth edge returns a depth in between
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
        if not (self.baseline > 0.0 and self.ir_focal_px > 0.0 and self.disparity_step_px >= 0.0):
            raise ValueError('need baseline > 0, ir_focal_px > 0 and disparity_step_px >= 0')
        if not (0.0 <= self.dark_dropout <= 1.0 and 0.0 <= self.flying_pixel_rate <= 1.0
                and 0.0 < self.max_incidence_deg <= 90.0 and self.flying_pixel_jump > 0.0):
            raise ValueError('need dark_dropout, flying_pixel_rate in 0..1, max_incidence_deg in (0, 90], '
                             'flying_pixel_jump > 0')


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


def _rays(k: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel (x/z, y/z) of its viewing ray [-], float32 (cached per intrinsics)."""
    key = (k.width, k.height, k.fx, k.fy, k.cx, k.cy)
    if key not in _RAY_CACHE:
        v, u = np.mgrid[0:k.height, 0:k.width].astype(np.float32)
        _RAY_CACHE.clear()
        _RAY_CACHE[key] = ((u - k.cx) / k.fx, (v - k.cy) / k.fy)
    return _RAY_CACHE[key]


_RAY_CACHE: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def incidence_cos(depth: np.ndarray, k: Intrinsics) -> np.ndarray:
    """|cos| of the angle between each pixel's viewing ray and the surface normal [-], from the depth image's
    back-projected points (central differences); NaN where a neighbour is missing, on the border, and across a
    depth edge: where the forward and the backward difference disagree (on one surface, however oblique, they
    are alike; at an edge one of them jumps; a thin spoke against the wall is two edges, not an oblique
    surface)."""
    z = np.asarray(depth, np.float32)
    rx, ry = _rays(k)
    x, y = rx * z, ry * z
    out = np.full(z.shape, np.nan, np.float32)
    # central differences along u (a) and v (b), on the interior
    ax, ay, az = (c[1:-1, 2:] - c[1:-1, :-2] for c in (x, y, z))
    bx, by, bz = (c[2:, 1:-1] - c[:-2, 1:-1] for c in (x, y, z))
    nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    px, py, pz = x[1:-1, 1:-1], y[1:-1, 1:-1], z[1:-1, 1:-1]
    with np.errstate(invalid='ignore', divide='ignore'):
        cos = np.abs(nx * px + ny * py + nz * pz) / np.sqrt((nx * nx + ny * ny + nz * nz)
                                                             * (px * px + py * py + pz * pz))
        for fwd, bwd in ((z[1:-1, 2:] - pz, pz - z[1:-1, :-2]), (z[2:, 1:-1] - pz, pz - z[:-2, 1:-1])):
            cos[np.abs(fwd - bwd) > 0.5 * (np.abs(fwd) + np.abs(bwd)) + 1e-4 * pz] = np.nan
    out[1:-1, 1:-1] = cos
    return out


def flying_pixels(depth: np.ndarray, jump: float, rate: float, rng: np.random.Generator) -> np.ndarray:
    """At depth edges (a 4-neighbour farther by more than ``jump`` x range), the foreground pixel returns, with
    probability ``rate``, a depth between it and that neighbour (the pattern straddles both): 'flying pixels'.
    A neighbour with no return does not make an edge (nothing to mix with)."""
    z = np.asarray(depth, np.float32)
    zf = np.nan_to_num(z, nan=-1.0)             # no return: never "behind"
    behind = np.zeros_like(zf)
    for a, b in (((slice(None), slice(1, None)), (slice(None), slice(None, -1))),
                 ((slice(None), slice(None, -1)), (slice(None), slice(1, None))),
                 ((slice(1, None), slice(None)), (slice(None, -1), slice(None))),
                 ((slice(None, -1), slice(None)), (slice(1, None), slice(None)))):
        np.maximum(behind[a], zf[b] - zf[a], out=behind[a])     # neighbour b of pixel a, farther by
    edge = (zf > 0.0) & (behind > jump * zf)
    edge &= rng.random(z.shape, dtype=np.float32) < rate
    out = z.copy()
    out[edge] = z[edge] + rng.uniform(0.2, 0.8, int(edge.sum())).astype(np.float32) * behind[edge]
    return out


def sensor_depth(depth: np.ndarray, p: CameraParams, rng: np.random.Generator,
                 rgb: np.ndarray | None = None) -> np.ndarray:
    """The structured-light sensor model [m] -> float32, NaN = no return, in the order a real one makes them:
    no pattern on oblique surfaces (incidence beyond ``max_incidence_deg``) nor, often, on dark ones (``rgb``'s
    luminance below ``dark_luminance``: ``dark_dropout``); flying pixels at depth edges; z^2 noise; the depth of
    a disparity quantised to ``disparity_step_px`` (steps of z^2 step / (f b): 2.9 mm at 1 m, 12 mm at 2 m);
    range limits and random dropout."""
    out = np.asarray(depth, np.float32).copy()
    valid = np.isfinite(out)
    if p.max_incidence_deg < 90.0:
        cos = incidence_cos(depth, intrinsics(p))
        valid &= ~(cos < math.cos(math.radians(p.max_incidence_deg)))     # NaN (no normal): kept
    if rgb is not None and p.dark_dropout > 0.0:
        lum = (np.asarray(rgb, np.float32)[..., :3] @ np.array([0.299, 0.587, 0.114], np.float32)) / 255.0
        valid &= ~((lum < p.dark_luminance) & (rng.random(out.shape, dtype=np.float32) < p.dark_dropout))
    if p.flying_pixel_rate > 0.0:
        out = flying_pixels(np.where(valid, out, np.nan), p.flying_pixel_jump, p.flying_pixel_rate, rng)
    if p.depth_noise_std_1m > 0.0:
        noise = rng.standard_normal(out.shape, dtype=np.float32) * np.float32(p.depth_noise_std_1m)
        out = out + noise * np.square(np.nan_to_num(out))
    if p.disparity_step_px > 0.0:
        fb = p.ir_focal_px * p.baseline                       # [px m]
        with np.errstate(invalid='ignore', divide='ignore'):
            disparity = np.round(fb / out / p.disparity_step_px) * p.disparity_step_px
            out = fb / disparity
    valid &= np.isfinite(out) & (out >= p.min_range) & (out <= p.max_range)
    if p.depth_dropout > 0.0:
        valid &= rng.random(out.shape, dtype=np.float32) >= p.depth_dropout
    out[~valid] = np.nan
    return out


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
