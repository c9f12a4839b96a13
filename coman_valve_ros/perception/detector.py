"""Valve detector: one registered RGB-D frame -> the valve rim (centre, axis, radius) in the torso frame, or a
reason why not (pure OpenCV + numpy; the paper's perception module, Sec. II-C / III-A).

Steps: red segmentation -> connected components (largest first, and their union when an occluder splits the
rim; components touching the image border are partial views: rejected only with ``allow_partial_views``
false) -> back-project their valid depth pixels ->
robust rim fit (``rim_fit.fit_rim``; an observed arc shorter than ``min_angular_coverage`` is rejected before
the least squares) -> acceptance tests (radius range, RMS residual, inlier count and fraction, angular
coverage of the inliers around the axis, range; colour check: the fitted rim must land on red pixels where
it is not hidden by something nearer, ``rim_support``) -> transform into ``torso`` with the camera pose from
the robot model.

Partial views are the normal case at the manipulation stance (the rim leaves the image at the bottom, the
hands may hide part of it): they are fitted when the observed arc covers at least ``min_angular_coverage``
of the rim, and their quality (hence the tracker's confidence) is multiplied by that coverage (at most
``PARTIAL_VIEW_MAX_COVERAGE``), so a partial view never reports as high a confidence as a full one.

Thresholds that depend on the depth noise scale with the expected noise at the candidate's median depth,
sigma(z) = depth_noise_a + depth_noise_b z^2 [m] (structured-light sensors degrade quadratically with range).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from coman_valve_ros.perception.geometry import (PinholeCamera, orthonormal_basis, transform_points,
                                                 valve_frame_rotation)
from coman_valve_ros.perception.rim_fit import RimFit, RimFitParams, RimFitRejected, RimModelParams, fit_rim
from coman_valve_ros.perception.segmentation import MASK_SOURCES, SegmentationParams, find_candidates, valve_mask
from coman_valve_ros.perception.spokes import SpokeParams, spoke_angles

# Reasons a frame yields no valve (``Detection.reason``); 'ok' when it does.
REASONS = ('ok', 'bad_input', 'no_red_pixels', 'no_candidate', 'partial_view', 'too_few_points',
           'plane_fit_failed', 'circle_fit_failed', 'radius_out_of_range', 'residual_too_high',
           'too_few_inliers', 'filled_shape', 'low_angular_coverage', 'out_of_range', 'rim_not_in_image')

# Coverage credited to a partial view at most (quality factor): it never reports as high as a full view.
PARTIAL_VIEW_MAX_COVERAGE = 0.9


@dataclass(frozen=True)
class DetectorParams(RimModelParams, SegmentationParams):
    """All detector parameters, flat (a ROS node declares one parameter per field): the colour and component
    fields of :class:`SegmentationParams` (hue_low_max ... border_margin_px), the valve model and fit effort of
    :class:`RimModelParams` (tube_radius ... visible_residual), each declared once there, and

    sensor: min_range, max_range [m], depth_noise_a [m], depth_noise_b [1/m]; fit: max_points [-],
    band_noise_factor [-] (RANSAC bands = factor*sigma + band_floor), band_floor [m]; acceptance: max_residual
    [m] + residual_noise_factor [-] * sigma, min_inliers [-], min_inlier_fraction [0..1], min_angular_coverage
    [0..1], allow_partial_views (fit rims that touch the image border too; then only min_angular_coverage
    limits how much of the rim must be seen), max_hole_occupancy [0..1] (sectors just inside the rim holding
    red points: a wheel has only its spokes there); min_rim_support [0..1]: share of the fitted rim's centre
    line (where it projects into the image) that must land on red pixels (the colour check of the depth fit:
    it also covers rim parts without depth, e.g. nearer than min_range); spoke_count: spokes of the wheel whose
    directions are estimated (:mod:`coman_valve_ros.perception.spokes`; 0 = none) [-]; seed: RANSAC random
    seed [-].
    """

    min_range: float = 0.4
    max_range: float = 4.0
    depth_noise_a: float = 0.001
    depth_noise_b: float = 0.0015
    max_points: int = 1500
    band_noise_factor: float = 3.0
    band_floor: float = 0.002
    max_residual: float = 0.003
    residual_noise_factor: float = 1.5
    min_inliers: int = 120
    min_inlier_fraction: float = 0.5
    min_angular_coverage: float = 0.5
    allow_partial_views: bool = True
    min_rim_support: float = 0.7
    max_hole_occupancy: float = 0.5
    spoke_count: int = 3
    seed: int = 0

    def inconsistency(self) -> str:
        """'' or why these parameters contradict each other (the per-field ranges are the node's)."""
        if self.radius_min >= self.radius_max:
            return f'radius_min {self.radius_min} must be < radius_max {self.radius_max}'
        if self.min_range >= self.max_range:
            return f'min_range {self.min_range} must be < max_range {self.max_range}'
        if self.hue_low_max >= self.hue_high_min:
            return 'hue_low_max must be < hue_high_min'
        if self.mask_source not in MASK_SOURCES:
            return f'mask_source {self.mask_source!r} is not one of {", ".join(MASK_SOURCES)}'
        return ''

    def segmentation(self) -> SegmentationParams:
        """The colour/component part."""
        return SegmentationParams(**_values_of(self, SegmentationParams))

    def depth_sigma(self, z: float) -> float:
        """Expected depth noise [m] at range z [m]."""
        return self.depth_noise_a + self.depth_noise_b * z * z

    def rim_fit(self, z: float, focal: float) -> RimFitParams:
        """The rim-fit part, with bands scaled for the noise at median depth z [m] (focal length [px])."""
        sigma = self.depth_sigma(z)
        band = self.band_noise_factor * sigma + self.band_floor
        return RimFitParams(**_values_of(self, RimModelParams), plane_threshold=band, circle_threshold=band,
                            inlier_threshold=band, lateral_tolerance=sigma + 2.0 * z / focal,
                            min_arc_coverage=self.min_angular_coverage)


def _values_of(params: DetectorParams, part: type) -> dict[str, Any]:
    """``params``' values of the fields of dataclass ``part`` (one of its bases)."""
    return {f.name: getattr(params, f.name) for f in fields(part)}


@dataclass
class ValveEstimate:
    """A detected valve: centre [m] and unit axis (out of the face, toward the robot) in ``torso``, radius [m]."""

    center: np.ndarray
    axis: np.ndarray
    radius: float
    rms: float                 # RMS torus residual of the inliers [m]
    inlier_count: int          # [-]
    point_count: int           # depth points fitted [-]
    angular_coverage: float    # [0..1]
    range: float               # distance camera -> centre [m]
    partial_view: bool = False  # the red component touched the image border
    rim_support: float = 1.0   # share of the fitted rim (in the image) on red pixels [0..1]
    quality: float = 1.0       # fit quality [0..1]: residual margin x inlier share x angular coverage
    center_camera: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(3))
    axis_camera: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(3))
    spoke_angles: tuple[float, ...] = ()   # spoke directions about the axis from rotation()'s x [rad]; () = unseen

    def rotation(self) -> np.ndarray:
        """Valve frame in torso: z = axis, x horizontal where possible (see geometry.valve_frame_rotation)."""
        return valve_frame_rotation(self.axis)


@dataclass
class Detection:
    """Result of one frame: ``estimate`` or None, and ``reason`` ('ok' or one of REASONS) with detail."""

    estimate: ValveEstimate | None
    reason: str
    detail: str = ''
    red_pixels: int = 0
    candidates: int = 0
    elapsed: float = 0.0       # processing time [s]


class ValveDetector:
    """Finds the valve rim in registered rgb8 + 32FC1 depth frames (see module docstring)."""

    def __init__(self, params: DetectorParams | None = None) -> None:
        self.params = params or DetectorParams()

    def detect(self, rgb: np.ndarray, depth: np.ndarray, camera: PinholeCamera,
               t_torso_camera: np.ndarray) -> Detection:
        """Detect the valve in one frame pair.

        rgb: HxWx3 uint8; depth: HxW float [m] (NaN = no return), registered to rgb; camera: their
        intrinsics; t_torso_camera: 4x4 pose of the optical frame in ``torso`` [m].
        """
        t0 = time.perf_counter()
        det = self._detect(rgb, depth, camera, np.asarray(t_torso_camera, dtype=float))
        det.elapsed = time.perf_counter() - t0
        return det

    def _detect(self, rgb: np.ndarray, depth: np.ndarray, camera: PinholeCamera,
                t_torso_camera: np.ndarray) -> Detection:
        p = self.params
        if (rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8 or depth.shape != rgb.shape[:2]
                or depth.shape != (camera.height, camera.width)):
            return Detection(None, 'bad_input', f'rgb {rgb.shape} {rgb.dtype}, depth {depth.shape}, '
                             f'camera {camera.width}x{camera.height}')
        if t_torso_camera.shape != (4, 4) or not np.all(np.isfinite(t_torso_camera)):
            return Detection(None, 'bad_input', 'camera pose is not a finite 4x4 transform')
        mask = valve_mask(rgb, depth, min(camera.fx, camera.fy), p.segmentation(), p.max_range)
        red = int(np.count_nonzero(mask))
        if red == 0:
            return Detection(None, 'no_red_pixels', 'no red pixels in the image' if p.mask_source == 'colour' else
                             f'no candidate pixels ({p.mask_source})')
        cands = find_candidates(mask, p.segmentation())
        if not cands:
            return Detection(None, 'no_candidate', f'{red} red pixels but no component >= {p.min_area_px} px',
                             red_pixels=red)
        first: Detection | None = None
        best: Detection | None = None
        for cand in cands:
            det = self._fit_candidate(cand.u, cand.v, cand.touches_border, depth, camera, t_torso_camera, mask)
            det.red_pixels, det.candidates = red, len(cands)
            if det.estimate is not None:
                best = det
                break
            first = first or det
        if len(cands) > 1 and (best is None or best.estimate.angular_coverage < 0.95):
            # Something in front of the rim (a hand, a forearm) cuts it into several components: fit their
            # union too (RANSAC leaves out what is not on one rim) and keep the better-supported fit.
            u = np.concatenate([c.u for c in cands])
            v = np.concatenate([c.v for c in cands])
            det = self._fit_candidate(u, v, any(c.touches_border for c in cands), depth, camera, t_torso_camera,
                                      mask)
            det.red_pixels, det.candidates = red, len(cands)
            if det.estimate is not None and (best is None or det.estimate.quality > best.estimate.quality):
                best = det
        return best or first

    def _fit_candidate(self, u: np.ndarray, v: np.ndarray, touches_border: bool, depth: np.ndarray,
                       camera: PinholeCamera, t_torso_camera: np.ndarray, mask: np.ndarray) -> Detection:
        p = self.params
        if touches_border and not p.allow_partial_views:
            return Detection(None, 'partial_view', 'red component touches the image border')
        z = depth[v, u].astype(float)
        ok = np.isfinite(z) & (z >= p.min_range) & (z <= p.max_range)
        if ok.sum() < max(10, p.min_inliers):
            return Detection(None, 'too_few_points',
                             f'{int(ok.sum())} valid depth pixels in range [{p.min_range}, {p.max_range}] m')
        u, v, z = u[ok], v[ok], z[ok]
        rng = np.random.default_rng(p.seed)
        if len(z) > p.max_points:
            keep = rng.choice(len(z), p.max_points, replace=False)
            u, v, z = u[keep], v[keep], z[keep]
        points = camera.backproject(u.astype(float), v.astype(float), z)
        z_med = float(np.median(z))
        fit_params = p.rim_fit(z_med, min(camera.fx, camera.fy))
        try:
            fit = fit_rim(points, fit_params, rng)
        except RimFitRejected as exc:
            return Detection(None, exc.reason, exc.detail)
        max_rms = p.max_residual + p.residual_noise_factor * p.depth_sigma(z_med)
        if p.mask_source != 'colour':
            max_rms = min(max_rms, p.thin_max_residual)     # without the colour check, a tighter fit is required
        reason = self._reject(fit, max_rms)
        support = rim_support(fit, camera, mask, depth, p.tube_radius + 3.0 * p.depth_sigma(z_med) + 0.005)
        if reason is None and p.mask_source != 'colour':
            fill = interior_fill(fit, camera, depth, 0.5 * p.thin_rise)
            if fill > p.max_hole_occupancy:
                reason = ('filled_shape', f'{100 * fill:.0f} % of the depth between hub and rim lies in the rim\'s '
                          f'plane (> {100 * p.max_hole_occupancy:.0f} %): a disc, a plate or a box, not a wheel')
        if reason is None:
            if support < p.min_rim_support:
                reason = ('rim_not_in_image', f'{100 * support:.0f} % of the fitted rim (in the image) lies on red '
                          f'pixels, need {100 * p.min_rim_support:.0f} %')
        if reason is not None:
            return Detection(None, *reason)
        # Spokes are legitimately not rim inliers (~15-30 % of the red points): full marks from 70 % inliers.
        # A rim cut by the border counts as at most 90 % covered, even when its inliers reach every sector.
        coverage = min(fit.angular_coverage, PARTIAL_VIEW_MAX_COVERAGE) if touches_border else fit.angular_coverage
        quality = (1.0 - 0.5 * fit.rms / max_rms) * min(1.0, fit.inlier_fraction / 0.7) * coverage
        rot = t_torso_camera[:3, :3]
        center, axis = transform_points(t_torso_camera, fit.center[None])[0], rot @ fit.axis
        spokes, _ = spoke_angles(transform_points(t_torso_camera, points), center, valve_frame_rotation(axis),
                                 fit.radius, SpokeParams(count=p.spoke_count))
        est = ValveEstimate(center=center, axis=axis,
                            radius=fit.radius, rms=fit.rms, inlier_count=fit.inlier_count,
                            point_count=fit.point_count, angular_coverage=fit.angular_coverage,
                            range=float(np.linalg.norm(fit.center)), center_camera=fit.center,
                            axis_camera=fit.axis, quality=float(np.clip(quality, 0.0, 1.0)),
                            partial_view=touches_border, rim_support=support, spoke_angles=spokes)
        return Detection(est, 'ok', f'R={fit.radius:.3f} m at {est.range:.2f} m, rms {1e3 * fit.rms:.1f} mm')

    def _reject(self, fit: RimFit, max_rms: float) -> tuple[str, str] | None:
        """Acceptance tests of a fit; (reason, detail) or None when accepted."""
        p = self.params
        rng_m = float(np.linalg.norm(fit.center))
        if not (p.min_range <= rng_m <= p.max_range):
            return 'out_of_range', f'valve at {rng_m:.2f} m, outside [{p.min_range}, {p.max_range}] m'
        if fit.rms > max_rms:
            return 'residual_too_high', f'rms {1e3 * fit.rms:.1f} mm > {1e3 * max_rms:.1f} mm'
        if fit.inlier_count < p.min_inliers or fit.inlier_fraction < p.min_inlier_fraction:
            return 'too_few_inliers', (f'{fit.inlier_count} inliers ({100 * fit.inlier_fraction:.0f} %), need '
                                       f'{p.min_inliers} and {100 * p.min_inlier_fraction:.0f} %')
        if fit.hole_occupancy > p.max_hole_occupancy:
            return 'filled_shape', (f'red points in {100 * fit.hole_occupancy:.0f} % of the sectors just inside '
                                    f'the rim (> {100 * p.max_hole_occupancy:.0f} %): a disc or plate, not a wheel')
        if fit.angular_coverage < p.min_angular_coverage:
            return 'low_angular_coverage', (f'rim seen over {100 * fit.angular_coverage:.0f} % of its '
                                            f'circumference, need {100 * p.min_angular_coverage:.0f} %')
        return None


def _circle_pixels(fit: RimFit, scales: tuple[float, ...], samples: int, camera: PinholeCamera,
                   shape: tuple[int, int], margin_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Points [N, 3] (camera frame) on circles of ``scales`` x the fitted radius in the fitted plane, ``samples``
    per circle, and their pixels [N, 2] (u, v), keeping those in front of the camera that land at least
    ``margin_px`` inside an image of ``shape`` (h, w)."""
    e1, e2 = orthonormal_basis(fit.axis)
    t = np.linspace(0.0, 2.0 * np.pi, samples, endpoint=False)
    ring = np.cos(t)[:, None] * e1 + np.sin(t)[:, None] * e2
    pts = np.concatenate([fit.center + s * fit.radius * ring for s in scales])
    pts = pts[pts[:, 2] > 0.05]
    if not len(pts):
        return pts, np.zeros((0, 2), int)
    uv = np.round(camera.project(pts)).astype(int)
    h, w = shape
    m = margin_px
    inside = (uv[:, 0] >= m) & (uv[:, 0] < w - m) & (uv[:, 1] >= m) & (uv[:, 1] < h - m)
    return pts[inside], uv[inside]


def interior_fill(fit: RimFit, camera: PinholeCamera, depth: np.ndarray, band: float, samples: int = 48) -> float:
    """Depth check of a wheel: share [0..1] of points between hub and rim (rings at 0.45 and 0.7 of the radius,
    in the fitted plane) whose measured depth lies within ``band`` [m] of that plane, among those that project
    into the image with a return. A wheel shows what is behind it there (the wall, the floor: farther), save
    for its spokes; a disc (a gauge's dial), a plate or the frame of a box's edges fill it."""
    pts, uv = _circle_pixels(fit, (0.45, 0.7), samples, camera, depth.shape, 0)
    d = depth[uv[:, 1], uv[:, 0]]
    ok = np.isfinite(d)
    if ok.sum() < 10:
        return 0.0
    # along each pixel's ray, the plane's depth: z_plane = z_pt (the sample lies on the plane at that pixel)
    return float((np.abs(d[ok] - pts[ok, 2]) < band).mean())


def rim_support(fit: RimFit, camera: PinholeCamera, mask: np.ndarray, depth: np.ndarray, margin: float,
                samples: int = 72) -> float:
    """Colour check of a depth fit: share [0..1] of ``samples`` points on the fitted rim's centre line (camera
    frame) that land on the red ``mask`` (one pixel of slack), among those that project into the image and are
    not hidden: a non-red pixel whose depth is more than ``margin`` [m] nearer than the rim point is an
    occluder in front (a hand), not evidence against the fit. 0 when fewer than 10 points are left."""
    pts, uv = _circle_pixels(fit, (1.0,), samples, camera, mask.shape, 1)   # 1 px in: the slack below
    u, v, z = uv[:, 0], uv[:, 1], pts[:, 2]
    hit = np.zeros(len(u), bool)
    for du in (-1, 0, 1):
        for dv in (-1, 0, 1):
            hit |= mask[v + dv, u + du] > 0
    d = depth[v, u]
    hidden = ~hit & np.isfinite(d) & (d < z - margin)
    seen = ~hidden
    if seen.sum() < 10:
        return 0.0
    return float(hit[seen].mean())
