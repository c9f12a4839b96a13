"""Synthetic RGB-D frames of a wheel valve, for unit tests and benchmarks of the valve detector (pure numpy).

The valve is modelled as the simulator draws it: a red rim torus (rim radius R, tube radius r), red spokes,
a dark grey hub, optionally a grey wall behind it and red distractors. Surfaces are sampled densely, projected
through the pinhole model and z-buffered; depth gets structured-light-like noise (sigma = a + b z^2),
random and edge dropout (NaN), and the sensor range limits. This renderer knows the true pose by construction:
it is test tooling, never used by the detector.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from coman_valve_ros.perception.geometry import PinholeCamera, orthonormal_basis

RIM_RGB = np.array([200.0, 30.0, 30.0])
HUB_RGB = np.array([60.0, 60.0, 62.0])
WALL_RGB = np.array([150.0, 150.0, 145.0])


@dataclass
class SceneValve:
    """A valve in the camera frame: centre [m], unit axis (out of the face), rim radius R and tube radius [m]."""

    center: np.ndarray
    axis: np.ndarray
    radius: float = 0.15
    tube_radius: float = 0.012
    spokes: int = 3
    spoke_radius: float = 0.008
    hub_radius: float = 0.03
    angle: float = 0.0                # valve angle about its axis [rad] (rotates the spokes)


@dataclass
class SceneNoise:
    """Depth noise sigma = a + b z^2 [m] (a [m], b [1/m]), dropout probabilities, colour noise [0..255]."""

    depth_a: float = 0.001
    depth_b: float = 0.0015
    dropout: float = 0.02
    edge_dropout: float = 0.5
    color_sigma: float = 3.0
    min_range: float = 0.4
    max_range: float = 4.0


@dataclass
class Scene:
    """What to render: valves, an optional wall (plane z = wall_depth in the camera frame [m]), red boxes."""

    valves: list[SceneValve] = field(default_factory=list)
    wall_depth: float | None = None
    red_patches: list[tuple[np.ndarray, np.ndarray, float]] = field(default_factory=list)  # centre, normal, half-size


def _surface_points(valve: SceneValve, spacing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dense surface samples of one valve: points (Nx3) [m], outward normals (Nx3), base colours (Nx3)."""
    n = valve.axis / np.linalg.norm(valve.axis)
    e1, e2 = orthonormal_basis(n)
    R, r = valve.radius, valve.tube_radius
    # Rim torus.
    nt = int(np.ceil(2 * np.pi * (R + r) / spacing))
    npp = int(np.ceil(2 * np.pi * r / spacing))
    th, ph = np.meshgrid(np.linspace(0, 2 * np.pi, nt, endpoint=False),
                         np.linspace(0, 2 * np.pi, npp, endpoint=False), indexing='ij')
    th, ph = th.ravel(), ph.ravel()
    u = np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2
    nrm = np.cos(ph)[:, None] * u + np.sin(ph)[:, None] * n
    pts = [valve.center + R * u + r * nrm]
    nrms = [nrm]
    cols = [np.tile(RIM_RGB, (len(th), 1))]
    # Spokes: cylinders in the rim plane from the hub to the rim.
    rs = valve.spoke_radius
    for k in range(valve.spokes):
        a = valve.angle + 2 * np.pi * k / valve.spokes
        d = np.cos(a) * e1 + np.sin(a) * e2
        side = np.cross(n, d)
        nl = int(np.ceil((R - valve.hub_radius) / spacing))
        nc = int(np.ceil(2 * np.pi * rs / spacing))
        t, psi = np.meshgrid(np.linspace(valve.hub_radius, R, nl), np.linspace(0, 2 * np.pi, nc, endpoint=False),
                             indexing='ij')
        t, psi = t.ravel(), psi.ravel()
        cn = np.cos(psi)[:, None] * side + np.sin(psi)[:, None] * n
        pts.append(valve.center + t[:, None] * d + rs * cn)
        nrms.append(cn)
        cols.append(np.tile(RIM_RGB, (len(t), 1)))
    # Hub: a grey disc on the face, 2 cm proud of the rim plane.
    rh = valve.hub_radius
    nr = int(np.ceil(rh / spacing)) + 1
    na = int(np.ceil(2 * np.pi * rh / spacing))
    rr, aa = np.meshgrid(np.linspace(0, rh, nr), np.linspace(0, 2 * np.pi, na, endpoint=False), indexing='ij')
    rr, aa = rr.ravel(), aa.ravel()
    hub = valve.center + 0.02 * n + rr[:, None] * (np.cos(aa)[:, None] * e1 + np.sin(aa)[:, None] * e2)
    pts.append(hub)
    nrms.append(np.tile(n, (len(rr), 1)))
    cols.append(np.tile(HUB_RGB, (len(rr), 1)))
    return np.vstack(pts), np.vstack(nrms), np.vstack(cols)


def _patch_points(center: np.ndarray, normal: np.ndarray, half: float,
                  spacing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A flat red square (a distractor that is red but not a rim)."""
    normal = normal / np.linalg.norm(normal)
    e1, e2 = orthonormal_basis(normal)
    m = int(np.ceil(2 * half / spacing)) + 1
    a, b = np.meshgrid(np.linspace(-half, half, m), np.linspace(-half, half, m), indexing='ij')
    pts = center + a.ravel()[:, None] * e1 + b.ravel()[:, None] * e2
    return pts, np.tile(normal, (len(pts), 1)), np.tile(RIM_RGB, (len(pts), 1))


def render(camera: PinholeCamera, scene: Scene, noise: SceneNoise | None = None,
           seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Render ``scene`` -> (rgb HxWx3 uint8, depth HxW float32 [m], NaN = no return)."""
    noise = noise or SceneNoise()
    rng = np.random.default_rng(seed)
    h, w = camera.height, camera.width
    depth = np.full(h * w, np.inf)
    rgb = np.zeros((h * w, 3))
    vv, uu = np.mgrid[0:h, 0:w]
    if scene.wall_depth is not None:
        depth[:] = scene.wall_depth
        rgb[:] = WALL_RGB
    else:
        rgb[:] = (90.0, 110.0, 140.0)          # far background (no depth return)
    groups = []
    for valve in scene.valves:
        z_near = max(0.2, float(valve.center[2]) - valve.radius)
        groups.append(_surface_points(valve, 0.35 * z_near / max(camera.fx, camera.fy)))
    for c, nrm, half in scene.red_patches:
        groups.append(_patch_points(np.asarray(c, float), np.asarray(nrm, float), half,
                                    0.35 * max(0.2, float(c[2]) - half) / camera.fx))
    if groups:
        pts = np.vstack([g[0] for g in groups])
        nrms = np.vstack([g[1] for g in groups])
        cols = np.vstack([g[2] for g in groups])
        front = pts[:, 2] > 0.05
        pts, nrms, cols = pts[front], nrms[front], cols[front]
        uv = camera.project(pts)
        u = np.round(uv[:, 0]).astype(int)
        v = np.round(uv[:, 1]).astype(int)
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        pts, nrms, cols, u, v = pts[inside], nrms[inside], cols[inside], u[inside], v[inside]
        flat = v * w + u
        z = pts[:, 2]
        order = np.lexsort((z, flat))
        flat_s = flat[order]
        first = np.concatenate(([True], flat_s[1:] != flat_s[:-1]))
        sel = order[first]
        closer = z[sel] < depth[flat[sel]]
        sel = sel[closer]
        depth[flat[sel]] = z[sel]
        view = pts[sel] / np.linalg.norm(pts[sel], axis=1, keepdims=True)
        shade = 0.55 + 0.45 * np.abs(np.einsum('ij,ij->i', nrms[sel], view))
        rgb[flat[sel]] = cols[sel] * shade[:, None]
    rgb = np.clip(rgb + rng.normal(0.0, noise.color_sigma, rgb.shape), 0, 255).astype(np.uint8).reshape(h, w, 3)
    depth = depth.reshape(h, w)
    finite = np.isfinite(depth)
    # Edge dropout: structured light loses returns at depth discontinuities.
    d_pad = np.where(finite, depth, 10.0)
    jump = np.zeros_like(finite)
    jump[:, 1:] |= np.abs(np.diff(d_pad, axis=1)) > 0.05
    jump[:, :-1] |= np.abs(np.diff(d_pad, axis=1)) > 0.05
    jump[1:, :] |= np.abs(np.diff(d_pad, axis=0)) > 0.05
    jump[:-1, :] |= np.abs(np.diff(d_pad, axis=0)) > 0.05
    sigma = noise.depth_a + noise.depth_b * np.where(finite, depth, 0.0) ** 2
    depth = depth + rng.normal(0.0, 1.0, depth.shape) * sigma
    drop = (rng.random(depth.shape) < noise.dropout) | (jump & (rng.random(depth.shape) < noise.edge_dropout))
    drop |= ~finite | (depth < noise.min_range) | (depth > noise.max_range)
    depth[drop] = np.nan
    return rgb, depth.astype(np.float32)
