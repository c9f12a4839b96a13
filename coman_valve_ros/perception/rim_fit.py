"""Robust 3D fit of a valve rim (a torus: circle of radius R swept by a tube of radius r) to RGB-D points.

Pure numpy. The pipeline (``fit_rim``) is:

1. RANSAC plane (3-point hypotheses, vectorised) on all rim+spoke points: rim and spokes are coplanar, the
   grey hub is not in the mask, the background behind the valve is an outlier.
2. RANSAC circle in that plane (3-point circumcircles, vectorised), radius limited to the configured range;
   the spokes are outliers of the circle.
3. Robust least squares of the torus model (Gauss-Newton, Huber IRLS weights, MAD scale) in 3D:
   residual d_i = sqrt((rho_i - R)^2 + h_i^2) - r_tube, where h_i is the height of point i above the rim
   plane and rho_i its distance from the axis. Modelling the tube (instead of fitting a circle to the points)
   matters: a depth camera only sees the tube's front surface, which lies about (pi/4) r_tube in front of the
   rim centre line, so a bare circle fit is biased toward the camera (up to ~9 mm for the 12 mm tube). The tube
   radius is a known property of the valve model (a parameter), not estimated. Measured on 82 simulator frames
   (test/benchmarks/bench_perception.py --compare-bare): centre error along the axis +10.3 mm (toward the
   camera) for a bare circle, +1.0 mm with this model (median total centre error 13.1 mm vs 1.2 mm).

All lengths in metres, angles in radians. Points are Nx3 in the camera optical frame.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coman_valve_ros.perception.geometry import orthonormal_basis


class RimFitRejected(RuntimeError):
    """A fit was rejected; ``reason`` is a short machine-readable key, ``data`` holds debug numbers."""

    def __init__(self, reason: str, detail: str, **data: float) -> None:
        super().__init__(f'{reason}: {detail}')
        self.reason = reason
        self.detail = detail
        self.data = data


@dataclass(frozen=True)
class RimModelParams:
    """The valve model and fit effort, shared with :class:`coman_valve_ros.perception.detector.DetectorParams`
    (which configures them per node parameter and derives the bands below from the depth noise).

    tube_radius: rim tube radius r of the valve model [m]; radius_min/max: accepted rim radius R [m];
    plane_iterations / circle_iterations: RANSAC hypotheses [-]; refine_iterations: Gauss-Newton iterations per
    pass [-]; visible_residual: measure residuals along the camera ray to the visible tube surface, instead of
    the distance to the tube (removes a noise-dependent bias, see ``_torus_terms``).
    """

    tube_radius: float = 0.012
    radius_min: float = 0.06
    radius_max: float = 0.30
    plane_iterations: int = 120
    circle_iterations: int = 120
    refine_iterations: int = 10
    visible_residual: bool = True


@dataclass(frozen=True)
class RimFitParams(RimModelParams):
    """Parameters of the rim fit: the model (:class:`RimModelParams`) and

    plane_threshold / circle_threshold: RANSAC inlier bands beyond the tube radius [m] (the detector scales
    them with the expected depth noise); ransac_points: subsample scoring the hypotheses [-]; huber_k: Huber
    constant in units of the robust scale [-]; tukey_k: Tukey constant, likewise [-];
    inlier_threshold: |residual| bound for a final inlier [m]; lateral_tolerance: in-plane position
    uncertainty of a point [m] (where the rim's hole begins); min_scale: floor of the robust scale [m];
    min_arc_coverage: smallest share of 10-deg sectors around the RANSAC circle holding its inliers, checked
    BEFORE the least squares [0..1]: a short arc (e.g. the top of a rim cut by the image border) does not
    constrain centre and radius, and refining it diverges (radius -0.7 m, +11 m seen at close range);
    max_step: trust region of one Gauss-Newton step, as a share of the current radius [-].
    """

    plane_threshold: float = 0.01
    circle_threshold: float = 0.01
    ransac_points: int = 500
    huber_k: float = 1.5
    tukey_k: float = 4.685
    inlier_threshold: float = 0.01
    lateral_tolerance: float = 0.005
    min_scale: float = 0.0005
    min_arc_coverage: float = 0.0
    max_step: float = 0.2


@dataclass
class RimFit:
    """A fitted rim in the camera frame: centre [m], unit axis (sign: toward the camera), radius R [m]."""

    center: np.ndarray
    axis: np.ndarray
    radius: float
    rms: float                    # RMS torus residual of the inliers [m]
    inlier_count: int             # points within inlier_threshold of the torus surface [-]
    point_count: int              # points given to the fit [-]
    angular_coverage: float       # fraction of 10-deg sectors around the axis holding inliers [0..1]
    hole_occupancy: float         # fraction of 10-deg sectors just inside the rim holding red points [0..1]

    @property
    def inlier_fraction(self) -> float:
        """Inliers over all fitted points [0..1]."""
        return self.inlier_count / max(1, self.point_count)


def _sample_triplets(n: int, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` x 3 indices of distinct points out of ``n`` (rows with repeats are dropped later)."""
    idx = rng.integers(0, n, size=(count, 3))
    ok = (idx[:, 0] != idx[:, 1]) & (idx[:, 1] != idx[:, 2]) & (idx[:, 0] != idx[:, 2])
    return idx[ok]


def fit_plane_ransac(points: np.ndarray, threshold: float, iterations: int,
                     rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RANSAC plane, then total least squares on its inliers.

    Returns (unit normal, a point on the plane [m], inlier mask). Raises RimFitRejected('plane_fit_failed').
    """
    n = len(points)
    tri = _sample_triplets(n, iterations, rng)
    if len(tri) == 0:
        raise RimFitRejected('plane_fit_failed', 'not enough points for plane hypotheses', points=n)
    p0, p1, p2 = points[tri[:, 0]], points[tri[:, 1]], points[tri[:, 2]]
    normals = np.cross(p1 - p0, p2 - p0)
    norms = np.linalg.norm(normals, axis=1)
    good = norms > 1e-9
    if not np.any(good):
        raise RimFitRejected('plane_fit_failed', 'all plane hypotheses degenerate', points=n)
    normals = normals[good] / norms[good, None]
    offsets = np.einsum('ij,ij->i', normals, p0[good])
    dist = np.abs(points @ normals.T - offsets)          # N x H
    scores = (dist < threshold).sum(axis=0)
    best = int(np.argmax(scores))
    inliers = dist[:, best] < threshold
    if inliers.sum() < 3:
        raise RimFitRejected('plane_fit_failed', 'no plane supported by 3 points', points=n)
    # Total least squares refit on the inliers.
    sel = points[inliers]
    centroid = sel.mean(axis=0)
    _, _, vt = np.linalg.svd(sel - centroid, full_matrices=False)
    normal = vt[2]
    inliers = np.abs((points - centroid) @ normal) < threshold
    return normal, centroid, inliers


def fit_circle2d_ransac(xy: np.ndarray, band: float, radius_min: float, radius_max: float,
                        iterations: int, rng: np.random.Generator) -> tuple[np.ndarray, float, np.ndarray]:
    """RANSAC circle in 2D from 3-point circumcircles with radius in [radius_min, radius_max] [m].

    Returns (centre (2,), radius, inlier mask of points with |dist - R| < band). Raises
    RimFitRejected('circle_fit_failed').
    """
    tri = _sample_triplets(len(xy), iterations, rng)
    if len(tri) == 0:
        raise RimFitRejected('circle_fit_failed', 'not enough points for circle hypotheses', points=len(xy))
    a, b, c = xy[tri[:, 0]], xy[tri[:, 1]], xy[tri[:, 2]]
    d = 2.0 * (a[:, 0] * (b[:, 1] - c[:, 1]) + b[:, 0] * (c[:, 1] - a[:, 1]) + c[:, 0] * (a[:, 1] - b[:, 1]))
    ok = np.abs(d) > 1e-12
    a, b, c, d = a[ok], b[ok], c[ok], d[ok]
    sa, sb, sc = (a * a).sum(1), (b * b).sum(1), (c * c).sum(1)
    ux = (sa * (b[:, 1] - c[:, 1]) + sb * (c[:, 1] - a[:, 1]) + sc * (a[:, 1] - b[:, 1])) / d
    uy = (sa * (c[:, 0] - b[:, 0]) + sb * (a[:, 0] - c[:, 0]) + sc * (b[:, 0] - a[:, 0])) / d
    centres = np.column_stack((ux, uy))
    radii = np.linalg.norm(a - centres, axis=1)
    ok = (radii >= radius_min) & (radii <= radius_max)
    if not np.any(ok):
        raise RimFitRejected('radius_out_of_range', 'no circle hypothesis within the radius range',
                             radius_min=radius_min, radius_max=radius_max)
    centres, radii = centres[ok], radii[ok]
    # |dist - R| < band  <=>  (R - band)^2 < dist^2 < (R + band)^2: no square roots on the N x H array.
    d2 = ((xy[:, None, :] - centres[None, :, :]) ** 2).sum(axis=2)          # N x H
    lo = np.maximum(radii - band, 0.0) ** 2
    hi = (radii + band) ** 2
    scores = ((d2 > lo) & (d2 < hi)).sum(axis=0)
    best = int(np.argmax(scores))
    dist = np.sqrt(((xy - centres[best]) ** 2).sum(axis=1))
    return centres[best], float(radii[best]), np.abs(dist - radii[best]) < band


def torus_residuals(points: np.ndarray, center: np.ndarray, axis: np.ndarray, radius: float,
                    tube_radius: float) -> np.ndarray:
    """Signed distances [m] of points to the torus surface (positive outside the tube)."""
    return _torus_terms(points, center, axis, radius, tube_radius, visible=False)[0]


def _torus_terms(points: np.ndarray, center: np.ndarray, axis: np.ndarray, radius: float, tube_radius: float,
                 visible: bool, ray: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
    """Residuals [m] and what their Jacobian needs.

    Each point is described in the tube cross-section through it: x = (rho - R, h). visible=False: the
    residual is the distance to the tube circle, |x| - r. visible=True: it is measured along the camera ray
    (projected into the cross-section, unit w, from the camera away) to the VISIBLE tube surface,
    a + sqrt(r^2 - b^2) with a = x.w, b = x.w_perp: depth noise acts along the ray, so this residual is
    linear in it, where the plain distance folds noise that goes behind the tube centre line (that bias
    pulls the fit toward the camera). Beyond the silhouette (|b| >= r) the distance to the silhouette point,
    signed by a, keeps it continuous. ``ray``: the points' unit camera rays (:func:`unit_rays`), if known.
    Returns (res, g1, g2, h, rho, q, v_hat) with g = d res / d x.
    """
    q = points - center
    h = q @ axis
    v = q - h[:, None] * axis
    rho = np.maximum(np.sqrt(np.einsum('ij,ij->i', v, v)), 1e-9)
    v_hat = v / rho[:, None]
    x1, x2 = rho - radius, h
    s = np.maximum(np.hypot(x1, x2), 1e-9)
    res, g1, g2 = s - tube_radius, x1 / s, x2 / s
    if visible:
        ray = unit_rays(points) if ray is None else ray
        w1, w2 = np.einsum('ij,ij->i', ray, v_hat), ray @ axis
        wn = np.hypot(w1, w2)
        # Rays nearly tangent to the rim have no usable cross-section direction: keep the distance there.
        use = wn > 0.3
        w1, w2 = w1 / np.maximum(wn, 1e-9), w2 / np.maximum(wn, 1e-9)
        a = x1 * w1 + x2 * w2
        b = -x1 * w2 + x2 * w1
        inside = np.abs(b) < tube_radius
        root = np.sqrt(np.maximum(tube_radius ** 2 - b ** 2, 0.0))
        # d(root)/db is unbounded at the silhouette: limit it so grazing points cannot dominate a step.
        db = -b / np.maximum(root, 0.3 * tube_radius + 1e-6)
        e = np.abs(b) - tube_radius
        out_d = np.maximum(np.hypot(a, e), 1e-9)
        sgn = np.where(a >= 0.0, 1.0, -1.0)
        res_v = np.where(inside, a + root, sgn * out_d)
        ga = np.where(inside, 1.0, sgn * a / out_d)            # d res / d a
        gb = np.where(inside, db, sgn * e * np.sign(b) / out_d)  # d res / d b
        gv1 = ga * w1 - gb * w2
        gv2 = ga * w2 + gb * w1
        res, g1, g2 = np.where(use, res_v, res), np.where(use, gv1, g1), np.where(use, gv2, g2)
    return res, g1, g2, h, rho, q, v_hat


def unit_rays(points: np.ndarray) -> np.ndarray:
    """Unit vectors from the camera to Nx3 camera-frame points [m]."""
    return points / np.linalg.norm(points, axis=1, keepdims=True)


def refine_torus(points: np.ndarray, center: np.ndarray, axis: np.ndarray, radius: float,
                 params: RimFitParams, loss: str = 'huber', visible: bool = False,
                 iterations: int = 0) -> tuple[np.ndarray, np.ndarray, float, float]:
    """IRLS Gauss-Newton of the torus model over (centre, axis direction, R).

    loss 'huber' (convex, for the first pass from the RANSAC guess) or 'tukey' (redescending: points beyond
    tukey_k robust scales get zero weight, e.g. the spokes where they join the rim); visible: residual model
    (see ``_torus_terms``); iterations: cap (0 = params.refine_iterations). The axis is updated on its tangent
    plane (2 parameters), so it stays a unit vector.
    Returns (centre, axis, radius, robust scale [m]).
    """
    r_t = params.tube_radius
    center, axis = center.astype(float).copy(), axis / np.linalg.norm(axis)
    scale = params.min_scale
    ray = unit_rays(points) if visible else None      # the points do not move: their rays once per fit
    for _ in range(iterations or params.refine_iterations):
        d, g1, g2, h, rho, q, v_hat = _torus_terms(points, center, axis, radius, r_t, visible, ray)
        scale = max(params.min_scale, 1.4826 * float(np.median(np.abs(d - np.median(d)))))
        if loss == 'huber':
            k = params.huber_k * scale
            w = np.where(np.abs(d) <= k, 1.0, k / np.maximum(np.abs(d), 1e-12))
        else:
            w = np.clip(1.0 - (d / (params.tukey_k * scale)) ** 2, 0.0, None) ** 2
        e1, e2 = orthonormal_basis(axis)
        # Chain rule through x = (rho - R, h):
        #   d rho/d centre = -v_hat, d h/d centre = -n; tilting n by a_k along e_k:
        #   d h/d a_k = q.e_k, d rho/d a_k = -h (q.e_k) / rho; d rho/d R = -1.
        jac = np.empty((len(points), 6))
        jac[:, :3] = -(g1[:, None] * v_hat + g2[:, None] * axis)
        tilt = g2 - g1 * h / rho
        jac[:, 3] = tilt * (q @ e1)
        jac[:, 4] = tilt * (q @ e2)
        jac[:, 5] = -g1
        jw = jac * w[:, None]
        hess = jac.T @ jw + 1e-9 * np.eye(6)
        step = -np.linalg.solve(hess, jw.T @ d)
        # Trust region: a step longer than max_step * R (centre, radius) or max_step rad (axis) is scaled
        # down; an ill-conditioned normal matrix (short or straight-looking arc) otherwise jumps far away.
        big = max(np.linalg.norm(step[:3]) / radius, abs(step[5]) / radius, np.hypot(step[3], step[4]))
        if big > params.max_step:
            step *= params.max_step / big
        center = center + step[:3]
        axis = axis + step[3] * e1 + step[4] * e2
        axis /= np.linalg.norm(axis)
        # R stays positive and near the accepted range (the caller rejects it if it ends outside).
        radius = float(np.clip(radius + step[5], 0.5 * params.radius_min, 1.5 * params.radius_max))
        if np.linalg.norm(step[:3]) < 1e-5 and abs(step[5]) < 1e-5 and np.hypot(step[3], step[4]) < 1e-5:
            break
    return center, axis, radius, scale


def arc_coverage2d(xy: np.ndarray, center: np.ndarray, bins: int = 36) -> float:
    """Fraction of ``bins`` equal sectors around the 2D ``center`` [m] holding at least one of ``xy`` [0..1]."""
    if len(xy) == 0:
        return 0.0
    ang = np.arctan2(xy[:, 1] - center[1], xy[:, 0] - center[0])
    idx = ((ang + np.pi) / (2.0 * np.pi) * bins).astype(int) % bins
    return float(np.unique(idx).size) / bins


def angular_coverage(points: np.ndarray, center: np.ndarray, axis: np.ndarray, bins: int = 36) -> float:
    """Fraction of ``bins`` equal sectors around ``axis`` that hold at least one of ``points`` [0..1]."""
    if len(points) == 0:
        return 0.0
    e1, e2 = orthonormal_basis(axis)
    q = points - center
    ang = np.arctan2(q @ e2, q @ e1)
    idx = ((ang + np.pi) / (2.0 * np.pi) * bins).astype(int) % bins
    return float(np.unique(idx).size) / bins


def fit_rim(points: np.ndarray, params: RimFitParams, rng: np.random.Generator) -> RimFit:
    """Fit the rim torus to Nx3 camera-frame points [m]: plane RANSAC -> circle RANSAC -> robust torus LS.

    Raises RimFitRejected with reason 'plane_fit_failed', 'circle_fit_failed', 'radius_out_of_range' or
    'low_angular_coverage' (the RANSAC circle's arc is shorter than ``min_arc_coverage``).
    Acceptance tests on the result (residual, inliers, coverage) are the caller's (the detector's).
    """
    r_t = params.tube_radius
    if len(points) < 10:
        raise RimFitRejected('too_few_points', 'fewer than 10 points', points=len(points))
    # The visible tube surface spans up to r_t around the rim plane: widen the band by it.
    # Hypotheses are scored on a subsample: a few hundred points rank them as well as thousands.
    sub = points if len(points) <= params.ransac_points else points[
        rng.choice(len(points), params.ransac_points, replace=False)]
    normal, origin, plane_in = fit_plane_ransac(sub, r_t + params.plane_threshold, params.plane_iterations, rng)
    if normal @ origin > 0.0:       # sign the normal toward the camera (the origin of the optical frame)
        normal = -normal
    e1, e2 = orthonormal_basis(normal)
    sel = sub[plane_in]
    xy = np.column_stack(((sel - origin) @ e1, (sel - origin) @ e2))
    c2, radius, circle_in = fit_circle2d_ransac(xy, r_t + params.circle_threshold, params.radius_min,
                                                params.radius_max, params.circle_iterations, rng)
    # The observed arc, before any least squares: too short an arc is rejected here, honestly, instead of
    # letting an unconstrained refinement produce a meaningless radius.
    arc = arc_coverage2d(xy[circle_in], c2)
    if arc < params.min_arc_coverage:
        raise RimFitRejected('low_angular_coverage', f'observed arc covers {100 * arc:.0f} % of the rim '
                             f'(RANSAC circle R={radius:.3f} m), need {100 * params.min_arc_coverage:.0f} %',
                             coverage=arc, radius=radius)
    # The plane runs through the visible (front) tube surface, about (pi/4) r_t in front of the centre line.
    center0 = origin + c2[0] * e1 + c2[1] * e2 - normal * (np.pi / 4.0) * r_t
    # Refine on the points near the initial torus only (spokes and background far from the rim are left out).
    d0 = torus_residuals(points, center0, normal, radius, r_t)
    gate = np.abs(d0) < (r_t + params.circle_threshold + params.plane_threshold)
    if gate.sum() < 10:
        raise RimFitRejected('circle_fit_failed', 'too few points near the RANSAC circle', near=int(gate.sum()))
    # The convex first pass only has to bring the RANSAC guess into the redescending pass's basin.
    center, axis, radius, _ = refine_torus(points[gate], center0, normal, radius, params, 'huber',
                                           iterations=min(4, params.refine_iterations))
    center, axis, radius, _ = refine_torus(points[gate], center, axis, radius, params, 'tukey',
                                           params.visible_residual)
    if axis @ center > 0.0:
        axis = -axis
    if not (params.radius_min <= radius <= params.radius_max):
        raise RimFitRejected('radius_out_of_range', f'refined radius {radius:.3f} m outside '
                             f'[{params.radius_min:.3f}, {params.radius_max:.3f}]', radius=radius)
    d = _torus_terms(points, center, axis, radius, r_t, params.visible_residual)[0]
    inliers = np.abs(d) < params.inlier_threshold
    n_in = int(inliers.sum())
    rms = float(np.sqrt(np.mean(d[inliers] ** 2))) if n_in else float('inf')
    # A wheel is mostly hole: just inside the rim only the spokes are red, in a few sectors. A red disc or
    # plate fills every sector there (and can otherwise fit a torus as well as a rim does, in noisy depth).
    q = points - center
    h = q @ axis
    rho = np.sqrt(np.maximum(np.einsum('ij,ij->i', q, q) - h * h, 0.0))
    inner = radius - r_t - params.lateral_tolerance
    ring = ((rho < inner) & (rho > inner - max(0.01, 0.25 * radius))
            & (np.abs(h) < r_t + params.plane_threshold))
    return RimFit(center=center, axis=axis, radius=radius, rms=rms, inlier_count=n_in,
                  point_count=len(points), angular_coverage=angular_coverage(points[inliers], center, axis),
                  hole_occupancy=angular_coverage(points[ring], center, axis))
