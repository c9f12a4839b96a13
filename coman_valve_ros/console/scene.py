"""What the console's 3D view draws, as JSON-ready lists (pure, no rclpy): the robot's visuals once, its link
poses, the depth camera's point cloud and the valve, all in the robot's ``base`` frame [m].

Poses go out as 12 numbers (the 3x4 upper part of a homogeneous matrix, row-major), rounded to 0.1 mm /
1e-4: a page redraws from them without any ROS library.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from coman_valve_ros.robot_state.urdf_tree import UrdfVisual


def pose12(T: np.ndarray) -> list[float]:
    """The 3x4 upper part of ``T`` [4, 4], row-major, rounded (4 decimals)."""
    return np.round(np.asarray(T, float)[:3, :4], 4).ravel().tolist()


def model(visuals: Sequence[UrdfVisual]) -> list[dict[str, Any]]:
    """The robot's shapes for the page: link, shape, size [m], origin in the link (pose12), colour."""
    return [{'link': v.link, 'shape': v.shape, 'size': [round(s, 4) for s in v.size], 'origin': pose12(v.origin),
             'rgba': [round(c, 3) for c in v.rgba]} for v in visuals]


def depth_cloud(depth: np.ndarray, fx: float, fy: float, cx: float, cy: float, T_base_camera: np.ndarray,
                stride: int, max_range: float, color: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Points [N, 3] in base [m] and their colours [N, 3] (uint8; grey where ``color`` is None) from a depth image
    [H, W] [m] (NaN or <= 0: no return; beyond ``max_range`` [m]: dropped) seen by an optical-frame camera (z
    forward, x right, y down) with intrinsics ``fx fy cx cy`` [px] at ``T_base_camera`` [4, 4], every ``stride``-th
    pixel in each direction."""
    d = np.asarray(depth, dtype=np.float32)[::stride, ::stride]
    v, u = np.mgrid[0:depth.shape[0]:stride, 0:depth.shape[1]:stride]
    ok = np.isfinite(d) & (d > 0.0) & (d <= max_range)
    z = d[ok].astype(float)
    cam = np.stack([(u[ok] - cx) / fx * z, (v[ok] - cy) / fy * z, z], axis=1)
    pts = cam @ T_base_camera[:3, :3].T + T_base_camera[:3, 3]
    if color is None:
        rgb = np.full((len(pts), 3), 160, dtype=np.uint8)
    else:
        rgb = np.asarray(color)[::stride, ::stride][ok][:, :3].astype(np.uint8)
    return pts, rgb


def cloud_json(points: np.ndarray, colors: np.ndarray) -> dict[str, list]:
    """A point cloud for the page: flat lists, positions in mm (integers) and colours 0-255."""
    return {'mm': np.round(points * 1000.0).astype(int).ravel().tolist(), 'rgb': colors.ravel().tolist()}


def valve_json(center: np.ndarray, R: np.ndarray, radius: float, carried: bool) -> dict[str, Any]:
    """The valve estimate in base: centre [m], axes (columns of ``R``), rim radius [m], and whether it is
    carried by odometry (no fresh detection)."""
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, center
    return {'pose': pose12(T), 'radius': round(float(radius), 4), 'carried': bool(carried)}
