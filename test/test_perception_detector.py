"""Valve detector on synthetic RGB-D frames with known pose (no simulator, no ROS)."""
from __future__ import annotations

import numpy as np
import pytest

from coman_valve_ros.perception import REASONS, DetectorParams, PinholeCamera, ValveDetector, valve_frame_rotation
from coman_valve_ros.perception.geometry import quaternion_to_rotation, rotation_to_quaternion
from coman_valve_ros.perception.segmentation import SegmentationParams, red_mask
from coman_valve_ros.testing.synthetic import Scene, SceneNoise, SceneValve, render

CAM = PinholeCamera.from_fov(640, 480, 58.0, 45.0)


def axis_from(yaw_deg: float, tilt_deg: float) -> np.ndarray:
    """Valve axis in the optical frame pointing back at the camera, turned by yaw (about y) and tilt (about x)."""
    y, t = np.radians(yaw_deg), np.radians(tilt_deg)
    return np.array([np.sin(y) * np.cos(t), np.sin(t), -np.cos(y) * np.cos(t)])


def torso_from_camera() -> np.ndarray:
    """A camera 1.28 m up, pitched 35 deg down, like the robot's (optical: z forward, x right, y down)."""
    r_opt = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    c, s = np.cos(np.radians(35.0)), np.sin(np.radians(35.0))
    t = np.eye(4)
    t[:3, :3] = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]) @ r_opt
    t[:3, 3] = (-0.03, 0.0, 0.597)
    return t


POSES = [  # centre in camera [m], yaw, tilt [deg], R [m]
    ((0.0, 0.05, 1.2), 0.0, 0.0, 0.15),
    ((0.15, -0.05, 1.6), 30.0, -40.0, 0.12),
    ((-0.2, 0.1, 2.0), -20.0, -30.0, 0.08),
    ((0.05, 0.0, 0.9), 10.0, -50.0, 0.25),
]


@pytest.mark.parametrize('center, yaw, tilt, radius', POSES)
def test_detects_valve_within_tolerance(center, yaw, tilt, radius):
    c, ax = np.array(center), axis_from(yaw, tilt)
    rgb, depth = render(CAM, Scene([SceneValve(c, ax, radius, spokes=4)], wall_depth=c[2] + 0.4), seed=3)
    t = torso_from_camera()
    det = ValveDetector().detect(rgb, depth, CAM, t)
    assert det.reason == 'ok', det.detail
    est = det.estimate
    c_torso = t[:3, :3] @ c + t[:3, 3]
    assert np.linalg.norm(est.center - c_torso) < 0.005
    assert np.degrees(np.arccos(np.clip(est.axis @ (t[:3, :3] @ ax), -1, 1))) < 2.0   # signed: toward camera
    assert abs(est.radius - radius) < 0.003
    assert np.allclose(est.center_camera, c, atol=0.005)
    assert est.angular_coverage > 0.9 and 0.0 < est.quality <= 1.0


def test_tube_model_removes_front_surface_bias():
    """The depth camera sees the tube's front: a bare circle (tube radius 0) lands in front of the rim."""
    c, ax = np.array([0.0, 0.0, 1.0]), axis_from(0.0, 0.0)
    rgb, depth = render(CAM, Scene([SceneValve(c, ax, 0.15, tube_radius=0.012)]), SceneNoise(depth_a=0.0005,
                                                                                              depth_b=0.0),
                        seed=1)
    with_tube = ValveDetector().detect(rgb, depth, CAM, np.eye(4)).estimate
    # A bare circle needs bands as wide as the tube and no hole test (its "hole" starts inside the tube).
    bare_params = DetectorParams(tube_radius=0.0, band_floor=0.02, max_residual=0.02, max_hole_occupancy=1.0,
                                 visible_residual=False)
    bare = ValveDetector(bare_params).detect(rgb, depth, CAM, np.eye(4)).estimate
    assert np.linalg.norm(with_tube.center - c) < 0.002
    assert abs((with_tube.center - c) @ ax) < 0.001
    offset = (bare.center - c) @ ax          # toward the camera is +axis
    assert offset > 0.003


def test_orientation_z_is_axis_x_horizontal():
    t = torso_from_camera()
    for axis in (np.array([-1.0, 0.0, 0.0]), np.array([-0.8, 0.3, 0.2])):
        rot = valve_frame_rotation(axis / np.linalg.norm(axis))
        assert np.allclose(rot @ rot.T, np.eye(3), atol=1e-12) and np.linalg.det(rot) > 0.999
        assert np.allclose(rot[:, 2], axis / np.linalg.norm(axis))
        assert abs(rot[2, 0]) < 1e-12                       # x horizontal in torso
        assert np.allclose(quaternion_to_rotation(rotation_to_quaternion(rot)), rot, atol=1e-9)
    # A valve facing the robot: x to the robot's right, y up.
    rot = valve_frame_rotation(np.array([-1.0, 0.0, 0.0]))
    assert np.allclose(rot[:, 0], [0, -1, 0]) and np.allclose(rot[:, 1], [0, 0, 1])
    assert t.shape == (4, 4)


def test_both_red_hue_ranges_segmented():
    img = np.zeros((20, 30, 3), np.uint8)
    img[:, :10] = (200, 30, 30)        # hue ~0
    img[:, 10:20] = (200, 30, 75)      # hue ~173 (wraps below 180)
    img[:, 20:] = (60, 60, 62)         # grey hub
    mask = red_mask(img, SegmentationParams(open_px=0))
    assert mask[:, :20].all() and not mask[:, 20:].any()


def test_no_valve_reports_why():
    rgb, depth = render(CAM, Scene([], wall_depth=2.0), seed=0)
    det = ValveDetector().detect(rgb, depth, CAM, np.eye(4))
    assert det.estimate is None and det.reason == 'no_red_pixels'


def test_partial_view_fitted_with_lower_confidence_short_arc_and_opt_out_rejected():
    # Centre near the right border: part of the rim is outside the image.
    c = np.array([0.55, 0.0, 1.2])
    scene = Scene([SceneValve(c, axis_from(0, 0), 0.15)], wall_depth=1.6)
    rgb, depth = render(CAM, scene, seed=0)
    # Default: the visible arc (> min_angular_coverage) alone gives the circle, at a lower quality.
    det = ValveDetector().detect(rgb, depth, CAM, np.eye(4))
    assert det.reason == 'ok', det.detail
    est = det.estimate
    assert est.partial_view
    assert np.linalg.norm(est.center - c) < 0.005 and abs(est.radius - 0.15) < 0.003
    assert 0.5 <= est.angular_coverage < 0.95
    c_full = np.array([0.0, 0.0, 1.2])
    full_rgb, full_depth = render(CAM, Scene([SceneValve(c_full, axis_from(0, 0), 0.15)], wall_depth=1.6), seed=0)
    full = ValveDetector().detect(full_rgb, full_depth, CAM, np.eye(4)).estimate
    assert not full.partial_view and full.angular_coverage > 0.95
    assert est.quality < 0.9 * full.quality           # a partial view never reports as high as a full one
    # Opt-out: rims touching the border are not fitted at all.
    det = ValveDetector(DetectorParams(allow_partial_views=False)).detect(rgb, depth, CAM, np.eye(4))
    assert det.estimate is None and det.reason == 'partial_view'
    # An arc too short to constrain the circle (about a quarter of the rim in view) is rejected, not fitted.
    c_short = np.array([0.76, 0.0, 1.2])     # image border at x = 0.665 m
    rgb, depth = render(CAM, Scene([SceneValve(c_short, axis_from(0, 0), 0.15)], wall_depth=1.6), seed=0)
    det = ValveDetector().detect(rgb, depth, CAM, np.eye(4))
    assert det.estimate is None and det.reason == 'low_angular_coverage', det.detail


def test_red_patch_is_not_a_valve():
    scene = Scene([], wall_depth=1.8, red_patches=[(np.array([0.0, 0.0, 1.5]), np.array([0.2, 0.0, -1.0]), 0.1)])
    rgb, depth = render(CAM, scene, seed=0)
    det = ValveDetector().detect(rgb, depth, CAM, np.eye(4))
    assert det.estimate is None and det.reason in ('too_few_inliers', 'filled_shape', 'low_angular_coverage',
                                                   'circle_fit_failed',
                                                   'radius_out_of_range', 'residual_too_high')


def test_out_of_range_and_missing_depth():
    c = np.array([0.0, 0.0, 1.5])
    rgb, depth = render(CAM, Scene([SceneValve(c, axis_from(0, 0), 0.15)]), seed=0)
    # No depth returns at all (e.g. sunlight): never a valve from colour alone.
    det = ValveDetector().detect(rgb, np.full_like(depth, np.nan), CAM, np.eye(4))
    assert det.estimate is None and det.reason == 'too_few_points'
    # Depth farther than the configured range.
    det = ValveDetector(DetectorParams(max_range=1.2)).detect(rgb, depth, CAM, np.eye(4))
    assert det.estimate is None and det.reason == 'too_few_points'


def test_heavy_noise_is_rejected_not_hallucinated():
    c = np.array([0.0, 0.0, 1.5])
    noise = SceneNoise(depth_a=0.06, depth_b=0.0)    # 6 cm noise: no rim shape left in the depth
    rgb, depth = render(CAM, Scene([SceneValve(c, axis_from(0, 0), 0.15)], wall_depth=2.0), noise, seed=0)
    det = ValveDetector().detect(rgb, depth, CAM, np.eye(4))
    assert det.estimate is None, det.detail
    assert det.reason in REASONS


def test_bad_input():
    rgb = np.zeros((480, 640, 3), np.uint8)
    det = ValveDetector().detect(rgb, np.zeros((240, 320), np.float32), CAM, np.eye(4))
    assert det.reason == 'bad_input'
    det = ValveDetector().detect(rgb, np.zeros((480, 640), np.float32), CAM, np.full((4, 4), np.nan))
    assert det.reason == 'bad_input'


def test_rim_split_by_an_occluder_is_fitted_from_all_its_pieces():
    # Two vertical arms in front of the valve (0.6 m): grey bands cut the rim into several red components.
    c = np.array([0.0, 0.05, 1.0])
    rgb, depth = render(CAM, Scene([SceneValve(c, axis_from(0, 0), 0.15, spokes=3)], wall_depth=1.4), seed=0)
    u = CAM.project(c[None])[0, 0]
    for u0 in (u - 80, u + 40):
        rgb[:, int(u0):int(u0) + 40] = (90, 90, 95)
        depth[:, int(u0):int(u0) + 40] = 0.6                 # the arm is in front of the valve
    det = ValveDetector().detect(rgb, depth, CAM, np.eye(4))
    assert det.reason == 'ok', det.detail
    assert det.candidates >= 2 and not det.estimate.partial_view
    assert np.linalg.norm(det.estimate.center - c) < 0.005 and abs(det.estimate.radius - 0.15) < 0.003
    # The pieces together cover more than any single one (the largest would be about a third of the rim).
    assert 0.5 < det.estimate.angular_coverage < 0.95



@pytest.mark.parametrize('tilt', [45.0, 56.0])
def test_rim_partly_nearer_than_min_range_is_not_a_smaller_rim(tilt):
    """Seen obliquely from 0.39 m (a camera pitched down close to the valve), the near half of the rim has no
    depth (< min_range 0.4 m): the far arc and the spokes fit a wrong torus (R 30 mm too small, centre 30-40
    mm off) that passes every depth test. The colour check of the fit (the fitted rim must lie on red pixels
    where it is not hidden) rejects it."""
    cam = PinholeCamera.from_fov(320, 240, 58.0, 45.0)
    c = np.array([0.0, 0.076, 0.39])
    rgb, depth = render(cam, Scene([SceneValve(c, axis_from(0, tilt), 0.10, spokes=3)], wall_depth=1.5), seed=1)
    depth[depth < 0.4] = np.nan                                 # the sensor's blind zone
    unchecked = ValveDetector(DetectorParams(min_rim_support=0.0)).detect(rgb, depth, cam, np.eye(4))
    assert unchecked.estimate is not None and abs(unchecked.estimate.radius - 0.10) > 0.02   # the trap is real
    det = ValveDetector().detect(rgb, depth, cam, np.eye(4))
    assert det.estimate is None and det.reason == 'rim_not_in_image', det.detail
