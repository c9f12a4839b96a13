"""perception_node: the valve's centre, axis and radius from the RGB-D camera, in ``torso`` (paper II-C, III-A).

Thin rclpy shell around :mod:`coman_valve_ros.perception`:

* subscribes colour (rgb8/bgr8), registered depth (32FC1 [m] or 16UC1 [mm]) and camera_info (sensor-data
  QoS, best effort), pairs colour and depth by identical stamp (within ``sync_tolerance``), drops pairs older
  than ``max_frame_age`` on the node clock (sim time), and reads ``/coman/joint_states`` for the model pose
  of the camera (``CameraPoseSource``; rigid on the torso in our URDF);
* per pair: ``ValveDetector.detect`` -> ``ValveTracker.update`` -> publishes ``ValveData`` on
  ``/coman/valve/data`` (frame ``torso``, stamp = capture time) and the overlay image on
  ``/coman/perception/overlay``. With ``publish_empty`` an evaluated frame without a track still
  publishes a ValveData with confidence 0 and confirmed false, so consumers see "no valve" rather than
  silence. Frames that cannot be evaluated (no camera_info yet, wrong frame_id, stale, bad encoding)
  publish nothing;
* a throttled diagnostic (every ``diagnostics_period`` s of wall time) says why nothing is confirmed:
  the counts of the rejection reasons since the last report and the last detail.

It never reads the simulator's privileged topics: only pixels, depth, intrinsics and the robot model.
"""
from __future__ import annotations

import time
from collections import Counter
from dataclasses import fields
from typing import Any

import numpy as np
import rclpy
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType,
                                SetParametersResult)
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image, JointState

from coman_valve_msgs.msg import ValveData
from coman_valve_ros.nodes.common import prefer_sim_time, spin_events
from coman_valve_ros import names
from coman_valve_ros.perception import (DetectorParams, PinholeCamera, TrackerParams, ValveDetector,
                                        ValveTracker)
from coman_valve_ros.perception.camera_pose import CameraPoseSource
from coman_valve_ros.perception.geometry import CameraModelError, rotation_to_quaternion, transform_points
from coman_valve_ros.perception.overlay import draw_overlay

# Detector parameters keep their DetectorParams names and defaults: name -> (description, (min, max) or None).
DETECTOR_PARAMS: dict[str, tuple[str, tuple[float, float] | None]] = {
    'hue_low_max': ('red hue range 1 is [0, hue_low_max] (OpenCV hue 0..179)', (0, 90)),
    'hue_high_min': ('red hue range 2 is [hue_high_min, 179]', (90, 179)),
    'sat_min': ('minimum HSV saturation of valve pixels [0..255]', (0, 255)),
    'val_min': ('minimum HSV value of valve pixels [0..255]', (0, 255)),
    'open_px': ('morphological opening kernel of the red mask [px] (0 = none)', (0, 15)),
    'min_area_px': ('smallest red component considered [px]', (1, 100000)),
    'max_candidates': ('largest red components tried per frame [-]', (1, 20)),
    'border_margin_px': ('a component this close to the image border is a partial view [px]', (0, 100)),
    'tube_radius': ('rim tube radius of the valve model [m]', (0.0, 0.05)),
    'radius_min': ('smallest accepted rim radius [m]', (0.01, 1.0)),
    'radius_max': ('largest accepted rim radius [m]', (0.01, 1.0)),
    'min_range': ('nearest accepted depth and valve range [m]', (0.0, 10.0)),
    'max_range': ('farthest accepted depth and valve range [m]', (0.1, 20.0)),
    'depth_noise_a': ('expected depth noise sigma = a + b z^2: a [m]', (0.0, 0.1)),
    'depth_noise_b': ('expected depth noise sigma = a + b z^2: b [1/m]', (0.0, 0.1)),
    'max_points': ('depth points fitted per candidate (random subsample) [-]', (50, 100000)),
    'plane_iterations': ('RANSAC plane hypotheses [-]', (1, 5000)),
    'circle_iterations': ('RANSAC circle hypotheses [-]', (1, 5000)),
    'refine_iterations': ('Gauss-Newton iterations per robust pass [-]', (1, 100)),
    'visible_residual': ('residual along the camera ray to the visible tube surface (else distance)',
                         None),
    'band_noise_factor': ('RANSAC/inlier band = factor * sigma(z) + band_floor [-]', (0.0, 20.0)),
    'band_floor': ('RANSAC/inlier band floor [m]', (0.0, 0.1)),
    'max_residual': ('accepted RMS residual = max_residual + residual_noise_factor * sigma [m]',
                     (0.0, 0.1)),
    'residual_noise_factor': ('see max_residual [-]', (0.0, 20.0)),
    'min_inliers': ('fewest rim inliers of an accepted fit [-]', (3, 100000)),
    'min_inlier_fraction': ('smallest inlier share of the fitted red points [0..1]', (0.0, 1.0)),
    'min_angular_coverage': ('smallest share of 10-deg rim sectors holding inliers (also of the RANSAC arc, '
                             'before the least squares) [0..1]', (0.0, 1.0)),
    'allow_partial_views': ('fit rims touching the image border too (then min_angular_coverage decides; '
                            'their confidence is scaled by the coverage)', None),
    'min_rim_support': ('share of the fitted rim (where it projects into the image) that must lie on red '
                        'pixels [0..1]', (0.0, 1.0)),
    'max_hole_occupancy': ('largest share of sectors just inside the rim holding red points [0..1]',
                           (0.0, 1.0)),
    'spoke_count': ('spokes of the wheel whose directions are estimated (ValveData.spoke_angles; 0 = none) [-]',
                    (0, 12)),
    'seed': ('RANSAC random seed (same frame -> same result) [-]', (0, 2 ** 31 - 1)),
}
TRACKER_PARAMS: dict[str, tuple[Any, str, tuple[float, float] | None]] = {
    'confirm_detections': (3, 'consistent detections before a valve is confirmed [-]', (1, 1000)),
    'position_tolerance': (0.03, 'consistency gate on the centre [m]', (0.0, 1.0)),
    'axis_tolerance_deg': (8.0, 'consistency gate on the axis [deg]', (0.0, 90.0)),
    'radius_tolerance': (0.015, 'consistency gate on the radius [m]', (0.0, 0.5)),
    'filter_alpha': (0.5, 'weight of a new detection in the smoothed estimate [0..1]', (0.01, 1.0)),
    'max_missed_frames': (3, 'frames without a consistent detection before the track is dropped', (0, 1000)),
}
NODE_PARAMS: dict[str, tuple[Any, str, tuple[float, float] | None]] = {
    'sync_tolerance': (0.001, 'max stamp difference of a colour/depth pair [s]', (0.0, 1.0)),
    'max_frame_age': (0.5, 'frames older than this on the node clock are dropped [s]', (0.0, 60.0)),
    'diagnostics_period': (2.0, 'wall-time period of the why-no-valve diagnostic [s]', (0.1, 3600.0)),
    'publish_overlay': (True, 'publish the overlay image', None),
    'publish_empty': (True, 'publish confidence-0 ValveData when there is no track', None),
    'camera_frame': (names.FRAME_CAMERA, 'expected frame_id of the images (the optical frame)', None),
    'urdf_path': ('', 'robot URDF for the camera pose; empty = the simulation model', None),
}
READ_ONLY = {'urdf_path'}
#: a frame this much older than the last pair processed means time went back (not a late frame) [ns]
TIME_BACK_NS = 1_000_000_000


def image_to_rgb(msg: Image) -> np.ndarray:
    """sensor_msgs/Image rgb8 or bgr8 -> HxWx3 uint8 RGB (raises ValueError otherwise)."""
    if msg.encoding not in ('rgb8', 'bgr8'):
        raise ValueError(f'colour encoding {msg.encoding!r} (need rgb8 or bgr8)')
    buf = np.frombuffer(msg.data, np.uint8)
    if msg.step < 3 * msg.width or buf.size < msg.step * msg.height:
        raise ValueError(f'colour image {msg.width}x{msg.height} step {msg.step} with {buf.size} bytes')
    img = buf[:msg.step * msg.height].reshape(msg.height, msg.step)[:, :3 * msg.width]
    img = img.reshape(msg.height, msg.width, 3)
    return img[:, :, ::-1].copy() if msg.encoding == 'bgr8' else img


def image_to_depth(msg: Image) -> np.ndarray:
    """sensor_msgs/Image 32FC1 [m] or 16UC1 [mm] -> HxW float32 [m], NaN = no return."""
    if msg.encoding == '32FC1':
        dtype, scale = np.dtype('>f4' if msg.is_bigendian else '<f4'), 1.0
    elif msg.encoding == '16UC1':
        dtype, scale = np.dtype('>u2' if msg.is_bigendian else '<u2'), 1e-3
    else:
        raise ValueError(f'depth encoding {msg.encoding!r} (need 32FC1 or 16UC1)')
    buf = np.frombuffer(msg.data, np.uint8)
    if msg.step < dtype.itemsize * msg.width or buf.size < msg.step * msg.height:
        raise ValueError(f'depth image {msg.width}x{msg.height} step {msg.step} with {buf.size} bytes')
    rows = buf[:msg.step * msg.height].reshape(msg.height, msg.step)[:, :dtype.itemsize * msg.width]
    depth = np.ascontiguousarray(rows).view(dtype).reshape(msg.height, msg.width).astype(np.float32)
    if msg.encoding == '16UC1':
        depth = np.where(depth > 0, depth * scale, np.nan).astype(np.float32)
    return depth


def stamp_ns(msg: Any) -> int:
    """Header stamp [ns]."""
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


class PerceptionNode(Node):
    """Valve detection from RGB-D frames (see module doc)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('perception_node', **kwargs)
        prefer_sim_time(self)
        defaults = DetectorParams()
        for name, (description, bounds) in DETECTOR_PARAMS.items():
            self._declare(name, getattr(defaults, name), description, bounds)
        for table in (TRACKER_PARAMS, NODE_PARAMS):
            for name, (default, description, bounds) in table.items():
                self._declare(name, default, description, bounds)
        detector_params, tracker_params = self._build({})
        self.detector = ValveDetector(detector_params)
        self.tracker = ValveTracker(tracker_params)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._camera: PinholeCamera | None = None
        self._camera_frame_id = ''          # frame_id of the camera_info in use
        self._colour: dict[int, Image] = {}
        self._last_pair_ns: int | None = None    # stamp of the last pair processed (out of order, time back)
        self._depth: dict[int, Image] = {}
        self._reasons: Counter[str] = Counter()
        self._last_detail = ''
        self._last_report = time.monotonic()
        self._frames = 0
        self._published_confirmed = 0
        self.last_detection = None           # the latest Detection (for tests and tools)
        self._pose_source: CameraPoseSource | None = None
        self._joints: JointState | None = None
        self._pose_error = ''
        try:
            self._pose_source = CameraPoseSource(self.get_parameter('urdf_path').value or None)
        except Exception as exc:  # noqa: BLE001 - any model problem: keep running, report why
            self._pose_error = f'cannot load the camera pose from the robot model: {exc}'
            self.get_logger().error(self._pose_error)

        self.pub_valve = self.create_publisher(ValveData, names.VALVE_DATA, 10)
        self.pub_overlay = self.create_publisher(Image, names.PERCEPTION_OVERLAY, qos_profile_sensor_data)
        self.create_subscription(Image, names.CAMERA_COLOR, self._on_colour, qos_profile_sensor_data)
        self.create_subscription(Image, names.CAMERA_DEPTH, self._on_depth, qos_profile_sensor_data)
        self.create_subscription(CameraInfo, names.CAMERA_INFO, self._on_info, qos_profile_sensor_data)
        self.create_subscription(JointState, names.JOINT_STATES, self._on_joints, qos_profile_sensor_data)
        self.get_logger().info(f'perception_node: {names.CAMERA_COLOR} + {names.CAMERA_DEPTH} -> '
                               f'{names.VALVE_DATA} (confirm after {tracker_params.confirm_detections})')

    # --- parameters ---------------------------------------------------------------------------
    def _declare(self, name: str, default: Any, description: str, bounds: tuple[float, float] | None) -> None:
        kind = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
                float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}[type(default)]
        desc = ParameterDescriptor(description=description, type=kind, read_only=name in READ_ONLY)
        if bounds is not None and kind == ParameterType.PARAMETER_INTEGER:
            desc.integer_range = [IntegerRange(from_value=int(bounds[0]), to_value=int(bounds[1]), step=1)]
        elif bounds is not None:
            desc.floating_point_range = [FloatingPointRange(from_value=float(bounds[0]),
                                                            to_value=float(bounds[1]), step=0.0)]
        self.declare_parameter(name, default, desc)

    def _build(self, overrides: dict[str, Any]) -> tuple[DetectorParams, TrackerParams]:
        """Detector and tracker parameters from the node's values with ``overrides``; ValueError if inconsistent."""
        def value(n: str) -> Any:
            return overrides[n] if n in overrides else self.get_parameter(n).value

        defaults = DetectorParams()
        det = DetectorParams(**{f.name: (float(value(f.name)) if isinstance(getattr(defaults, f.name), float)
                                         else value(f.name)) for f in fields(DetectorParams)})
        if det.radius_min >= det.radius_max:
            raise ValueError(f'radius_min {det.radius_min} must be < radius_max {det.radius_max}')
        if det.min_range >= det.max_range:
            raise ValueError(f'min_range {det.min_range} must be < max_range {det.max_range}')
        if det.hue_low_max >= det.hue_high_min:
            raise ValueError('hue_low_max must be < hue_high_min')
        trk = TrackerParams(confirm_detections=int(value('confirm_detections')),
                            position_tolerance=float(value('position_tolerance')),
                            axis_tolerance=float(np.radians(value('axis_tolerance_deg'))),
                            radius_tolerance=float(value('radius_tolerance')),
                            alpha=float(value('filter_alpha')), max_missed=int(value('max_missed_frames')))
        return det, trk

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        overrides = {p.name: p.value for p in params}
        try:
            det, trk = self._build(overrides)
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.detector = ValveDetector(det)
        if trk != self.tracker.params:
            self.tracker = ValveTracker(trk)
        return SetParametersResult(successful=True)

    # --- inputs -------------------------------------------------------------------------------
    def _on_info(self, msg: CameraInfo) -> None:
        try:
            cam = PinholeCamera.from_k(msg.k, msg.width, msg.height)
        except CameraModelError as exc:
            self._note('bad_camera_info', str(exc))
            return
        if self._camera is None:
            if any(abs(d) > 1e-6 for d in msg.d):
                self.get_logger().warning('camera_info has distortion coefficients; images are used as '
                                          'rectified (no undistortion)')
            self.get_logger().info(f'camera: {cam.width}x{cam.height}, fx {cam.fx:.1f} fy {cam.fy:.1f} px')
        self._camera, self._camera_frame_id = cam, msg.header.frame_id

    def _on_joints(self, msg: JointState) -> None:
        # 500 Hz: only keep the latest; the model is evaluated once per processed frame.
        self._joints = msg

    def _camera_pose(self) -> np.ndarray:
        """T_torso_camera at the latest joint state (rigid in our URDF; kept general)."""
        msg, self._joints = self._joints, None
        if msg is not None and len(msg.name) == len(msg.position):
            try:
                self._pose_source.update(dict(zip(msg.name, msg.position)))
            except Exception as exc:  # noqa: BLE001 - NaN joint values: keep the last pose, report
                self._note('bad_joint_states', str(exc))
        return self._pose_source.pose()

    def _on_colour(self, msg: Image) -> None:
        self._pair(msg, self._colour, self._depth, colour_first=True)

    def _on_depth(self, msg: Image) -> None:
        self._pair(msg, self._depth, self._colour, colour_first=False)

    def _pair(self, msg: Image, mine: dict[int, Image], other: dict[int, Image], colour_first: bool) -> None:
        """Match by stamp; keep only a few unmatched frames (older ones can no longer pair: dropped)."""
        t = stamp_ns(msg)
        if self._last_pair_ns is not None and t < self._last_pair_ns - TIME_BACK_NS:
            # A restarted sim or a replayed bag: the frames kept from the old timeline would never pair (their
            # stamps stay ahead) and would evict the new ones, and the track belongs to the old world.
            self._note('time_went_back', f'frame stamped {(self._last_pair_ns - t) * 1e-9:.3f} s before the last '
                       'pair: pairing and tracking restarted')
            self._colour.clear()
            self._depth.clear()
            self._last_pair_ns = None
            self.tracker = ValveTracker(self.tracker.params)
        tol = int(self.get_parameter('sync_tolerance').value * 1e9)
        match = min(other, key=lambda k: abs(k - t), default=None)
        if match is not None and abs(match - t) <= tol:
            partner = other.pop(match)
            for k in [k for k in other if k < match]:
                del other[k]
            for k in [k for k in mine if k <= t]:
                del mine[k]
            colour, depth = (msg, partner) if colour_first else (partner, msg)
            pair_ns = stamp_ns(colour)
            if self._last_pair_ns is not None and pair_ns <= self._last_pair_ns:
                # a late pair older than one already processed: it would publish an older estimate after a newer
                self._note('out_of_order', f'pair stamped {(self._last_pair_ns - pair_ns) * 1e-9:.3f} s before the '
                           'last one processed')
                return
            self._last_pair_ns = pair_ns
            self.process(colour, depth)
            return
        mine[t] = msg
        while len(mine) > 4:
            del mine[min(mine)]

    # --- processing ---------------------------------------------------------------------------
    def process(self, colour: Image, depth: Image) -> None:
        """Detect, track, publish for one colour/depth pair."""
        self._frames += 1
        # A frame that cannot be evaluated carries no news about the valve: nothing is published for it
        # (the tracker is not touched either), only the diagnostic says why.
        reason = self._check_frame(colour, depth)
        if reason is not None:
            self._note(*reason)
            return
        try:
            rgb, dep = image_to_rgb(colour), image_to_depth(depth)
        except ValueError as exc:
            self._note('bad_image', str(exc))
            return
        t_torso_camera = self._camera_pose()
        det = self.detector.detect(rgb, dep, self._camera, t_torso_camera)
        self.last_detection = det
        if det.reason == 'bad_input':
            # sizes that disagree (colour vs depth vs camera_info) or no usable camera pose: no news about the
            # valve either, so no miss for the tracker (one such frame de-confirmed the track) and no publish
            self._note(det.reason, det.detail)
            return
        state = self.tracker.update(det.estimate)
        if det.estimate is None:
            self._note(det.reason, det.detail)
        elif not state.confirmed:
            self._note('not_confirmed_yet', f'{state.detections}/{self.tracker.params.confirm_detections} '
                                            'consistent detections')
        self._publish(colour, state, det, rgb, t_torso_camera)

    def _check_frame(self, colour: Image, depth: Image) -> tuple[str, str] | None:
        if self._pose_source is None:
            return 'no_camera_pose', self._pose_error
        if self._camera is None:
            return 'no_camera_info', f'nothing received on {names.CAMERA_INFO} yet'
        frame = self.get_parameter('camera_frame').value
        if frame:
            for what, image in (('colour', colour), ('depth', depth)):
                if image.header.frame_id != frame:
                    return 'wrong_frame', f'{what} image frame_id {image.header.frame_id!r}, expected {frame!r}'
            if self._camera_frame_id not in ('', frame):
                return 'wrong_frame', f'camera_info frame_id {self._camera_frame_id!r}, expected {frame!r}'
        now = self.get_clock().now().nanoseconds
        age = (now - stamp_ns(colour)) * 1e-9
        if now > 0 and age > self.get_parameter('max_frame_age').value:
            return 'stale_frame', f'frame is {age:.3f} s old'
        return None

    def _publish(self, colour: Image, state: Any, det: Any, rgb: np.ndarray,
                 t_torso_camera: np.ndarray) -> None:
        msg = ValveData()
        msg.header.stamp = colour.header.stamp
        msg.header.frame_id = names.FRAME_TORSO
        msg.center.orientation.w = 1.0
        est = state.estimate
        if est is not None:
            msg.center.position.x, msg.center.position.y, msg.center.position.z = (float(v) for v in est.center)
            qx, qy, qz, qw = rotation_to_quaternion(est.rotation())
            msg.center.orientation.x, msg.center.orientation.y = float(qx), float(qy)
            msg.center.orientation.z, msg.center.orientation.w = float(qz), float(qw)
            msg.radius = float(est.radius)
            msg.confidence = float(state.confidence)
            msg.confirmed = bool(state.confirmed)
            msg.inlier_count = int(est.inlier_count)
            msg.fit_residual = float(est.rms)
            msg.detections = int(state.detections)
            msg.spoke_angles = [float(a) for a in est.spoke_angles]
            self._published_confirmed += int(state.confirmed)
        if est is not None or self.get_parameter('publish_empty').value:
            self.pub_valve.publish(msg)
        if self.get_parameter('publish_overlay').value:
            self.pub_overlay.publish(self._overlay(colour, rgb, state, det, t_torso_camera))
        self._maybe_report()

    def _overlay(self, colour: Image, rgb: np.ndarray, state: Any, det: Any,
                 t_torso_camera: np.ndarray) -> Image:
        lines = []
        center = axis = None
        radius = 0.0
        if state.estimate is not None:
            # Draw the filtered estimate, mapped back into the camera frame.
            t_cam_torso = np.linalg.inv(t_torso_camera)
            est = state.estimate
            center = transform_points(t_cam_torso, est.center[None])[0]
            axis = t_cam_torso[:3, :3] @ est.axis
            radius = est.radius
            status = 'CONFIRMED' if state.confirmed else f'tracking {state.detections}'
            lines.append(f'valve {status}  conf {state.confidence:.2f}')
            lines.append(f'R {1e3 * est.radius:.0f} mm  range {est.range:.2f} m  rms {1e3 * est.rms:.1f} mm')
        if det.estimate is None:
            lines.append(f'frame: {det.reason}')
        lines.append(f'{1e3 * det.elapsed:.1f} ms')
        img = draw_overlay(rgb, self._camera, center, axis, radius, lines, confirmed=state.confirmed)
        out = Image()
        out.header = colour.header
        out.height, out.width = img.shape[:2]
        out.encoding = 'rgb8'
        out.step = 3 * out.width
        out.data = img.tobytes()
        return out

    # --- diagnostics --------------------------------------------------------------------------
    def _note(self, reason: str, detail: str) -> None:
        self._reasons[reason] += 1
        self._last_detail = f'{reason}: {detail}'
        self._maybe_report()

    def _maybe_report(self) -> None:
        now = time.monotonic()
        if now - self._last_report < self.get_parameter('diagnostics_period').value:
            return
        self._last_report = now
        if self._reasons:
            counts = ', '.join(f'{k} x{v}' for k, v in self._reasons.most_common())
            self.get_logger().warning(f'{self._frames} frames, {self._published_confirmed} confirmed valve '
                                      f'estimates; not confirmed because: {counts}; last: {self._last_detail}')
        self._reasons.clear()
        self._frames = self._published_confirmed = 0


def main(args: list[str] | None = None) -> None:
    rclpy.init(args=args)
    node = PerceptionNode()
    try:
        spin_events(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
