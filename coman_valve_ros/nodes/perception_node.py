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

The pairing rules are :mod:`coman_valve_ros.perception.pairing`, the image decoding
:mod:`coman_valve_ros.perception.ros_image`, the diagnostic :mod:`coman_valve_ros.perception.diagnostics`.
Idle cost: joint_states (500 Hz) are taken as bytes and only the newest is decoded, once per processed frame;
the overlay is drawn only while someone subscribes to it.

It never reads the simulator's privileged topics: only pixels, depth, intrinsics and the robot model.
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import CameraInfo, Image, JointState

from tf2_msgs.msg import TFMessage

from coman_valve_msgs.msg import ValveData
from coman_valve_ros import names
from coman_valve_ros.nodes.common import declare_specs, prefer_sim_time, run_node, spec_values
from coman_valve_ros.nodes.frames import valve_estimate_tf
from coman_valve_ros.nodes.qos import TF_STREAM
from coman_valve_ros.params import ParamSpec, build, from_field
from coman_valve_ros.perception import (DetectorParams, PinholeCamera, TrackerParams, ValveDetector,
                                        ValveTracker)
from coman_valve_ros.perception.camera_pose import CameraPoseSource
from coman_valve_ros.perception.diagnostics import RejectionReport
from coman_valve_ros.perception.geometry import CameraModelError, rotation_to_quaternion, transform_points
from coman_valve_ros.perception.overlay import draw_overlay
from coman_valve_ros.perception.pairing import FramePairer
from coman_valve_ros.perception.ros_image import image_to_depth, image_to_rgb, rgb_image_fields, stamp_ns


def _detector(field_name: str, description: str, unit: str = '',
              bounds: tuple[float, float] | None = None) -> ParamSpec:
    return from_field(DetectorParams, field_name, description, unit, range=bounds)


#: the detector's parameters: one per DetectorParams field, same name and default
DETECTOR_PARAMETERS: tuple[ParamSpec, ...] = (
    _detector('hue_low_max', 'red hue range 1 is [0, hue_low_max] (OpenCV hue 0..179)', bounds=(0, 90)),
    _detector('hue_high_min', 'red hue range 2 is [hue_high_min, 179]', bounds=(90, 179)),
    _detector('sat_min', 'minimum HSV saturation of valve pixels [0..255]', bounds=(0, 255)),
    _detector('val_min', 'minimum HSV value of valve pixels [0..255]', bounds=(0, 255)),
    _detector('open_px', 'morphological opening kernel of the red mask (0 = none)', 'px', (0, 15)),
    _detector('min_area_px', 'smallest red component considered', 'px', (1, 100000)),
    _detector('max_candidates', 'largest red components tried per frame', bounds=(1, 20)),
    _detector('border_margin_px', 'a component this close to the image border is a partial view', 'px', (0, 100)),
    from_field(DetectorParams, 'mask_source', "candidate pixels: 'colour' (red), 'depth' (thin structures standing "
               "in front of their surroundings: any paint) or 'both'", choices=('colour', 'depth', 'both')),
    _detector('thin_width', "depth mask: widest structure taken as thin, at thin_range", 'm', (0.005, 0.5)),
    _detector('thin_range', 'depth mask: the range its square element is sized for', 'm', (0.1, 5.0)),
    _detector('thin_rise', 'depth mask: how far a thin structure stands in front of its surroundings', 'm',
              (0.005, 1.0)),
    _detector('thin_max_candidates', 'depth mask: largest thin components tried per frame', bounds=(1, 50)),
    _detector('thin_max_residual', 'depth mask: RMS cap of an accepted fit (no colour check to back it)', 'm',
              (0.001, 0.1)),
    _detector('tube_radius', 'rim tube radius of the valve model', 'm', (0.0, 0.05)),
    _detector('radius_min', 'smallest accepted rim radius', 'm', (0.01, 1.0)),
    _detector('radius_max', 'largest accepted rim radius', 'm', (0.01, 1.0)),
    _detector('min_range', 'nearest accepted depth and valve range', 'm', (0.0, 10.0)),
    _detector('max_range', 'farthest accepted depth and valve range', 'm', (0.1, 20.0)),
    _detector('depth_noise_a', 'expected depth noise sigma = a + b z^2: a', 'm', (0.0, 0.1)),
    _detector('depth_noise_b', 'expected depth noise sigma = a + b z^2: b', '1/m', (0.0, 0.1)),
    _detector('max_points', 'depth points fitted per candidate (random subsample)', bounds=(50, 100000)),
    _detector('plane_iterations', 'RANSAC plane hypotheses', bounds=(1, 5000)),
    _detector('circle_iterations', 'RANSAC circle hypotheses', bounds=(1, 5000)),
    _detector('refine_iterations', 'Gauss-Newton iterations per robust pass', bounds=(1, 100)),
    _detector('visible_residual', 'residual along the camera ray to the visible tube surface (else distance)'),
    _detector('band_noise_factor', 'RANSAC/inlier band = factor * sigma(z) + band_floor', bounds=(0.0, 20.0)),
    _detector('band_floor', 'RANSAC/inlier band floor', 'm', (0.0, 0.1)),
    _detector('max_residual', 'accepted RMS residual = max_residual + residual_noise_factor * sigma', 'm',
              (0.0, 0.1)),
    _detector('residual_noise_factor', 'see max_residual', bounds=(0.0, 20.0)),
    _detector('min_inliers', 'fewest rim inliers of an accepted fit', bounds=(3, 100000)),
    _detector('min_inlier_fraction', 'smallest inlier share of the fitted red points [0..1]', bounds=(0.0, 1.0)),
    _detector('min_angular_coverage', 'smallest share of 10-deg rim sectors holding inliers (also of the RANSAC '
              'arc, before the least squares) [0..1]', bounds=(0.0, 1.0)),
    _detector('allow_partial_views', 'fit rims touching the image border too (then min_angular_coverage '
              'decides; their confidence is scaled by the coverage)'),
    _detector('min_rim_support', 'share of the fitted rim (where it projects into the image) that must lie on '
              'red pixels [0..1]', bounds=(0.0, 1.0)),
    _detector('max_hole_occupancy', 'largest share of sectors just inside the rim holding red points [0..1]',
              bounds=(0.0, 1.0)),
    _detector('spoke_count', 'spokes of the wheel whose directions are estimated (ValveData.spoke_angles; '
              '0 = none)', bounds=(0, 12)),
    _detector('seed', 'RANSAC random seed (same frame -> same result)', bounds=(0, 2 ** 31 - 1)),
)
#: the tracker's parameters (TrackerParams fields; some under longer names)
TRACKER_PARAMETERS: tuple[ParamSpec, ...] = (
    from_field(TrackerParams, 'confirm_detections', 'consistent detections before a valve is confirmed',
               range=(1, 1000)),
    from_field(TrackerParams, 'position_tolerance', 'consistency gate on the centre', 'm', range=(0.0, 1.0)),
    from_field(TrackerParams, 'axis_tolerance_deg', 'consistency gate on the axis', 'deg', range=(0.0, 90.0)),
    from_field(TrackerParams, 'radius_tolerance', 'consistency gate on the radius', 'm', range=(0.0, 0.5)),
    from_field(TrackerParams, 'alpha', 'weight of a new detection in the smoothed estimate [0..1]',
               name='filter_alpha', range=(0.01, 1.0)),
    from_field(TrackerParams, 'max_missed', 'frames without a consistent detection before the track is dropped',
               name='max_missed_frames', range=(0, 1000)),
)
#: the node's own parameters
NODE_PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec('sync_tolerance', 0.001, 'max stamp difference of a colour/depth pair', 's', (0.0, 1.0)),
    ParamSpec('max_frame_age', 0.5, 'frames older than this on the node clock are dropped', 's', (0.0, 60.0)),
    ParamSpec('diagnostics_period', 2.0, 'wall-time period of the why-no-valve diagnostic', 's', (0.1, 3600.0)),
    ParamSpec('publish_overlay', True, 'publish the overlay image'),
    ParamSpec('publish_empty', True, 'publish confidence-0 ValveData when there is no track'),
    ParamSpec('camera_frame', names.FRAME_CAMERA, 'expected frame_id of the images (the optical frame)'),
    ParamSpec('urdf_path', '', 'robot URDF for the camera pose; empty = the simulation model', read_only=True),
)
PARAMETERS: tuple[ParamSpec, ...] = DETECTOR_PARAMETERS + TRACKER_PARAMETERS + NODE_PARAMETERS


def build_params(values: dict[str, Any]) -> tuple[DetectorParams, TrackerParams]:
    """Detector and tracker parameters from ``{parameter name: value}``; ValueError if inconsistent."""
    detector = build(DetectorParams, values, DETECTOR_PARAMETERS)
    problem = detector.inconsistency()
    if problem:
        raise ValueError(problem)
    return detector, build(TrackerParams, values, TRACKER_PARAMETERS)


class PerceptionNode(Node):
    """Valve detection from RGB-D frames (see module doc)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('perception_node', **kwargs)
        prefer_sim_time(self)
        detector_params, tracker_params = build_params(declare_specs(self, PARAMETERS))
        self.detector = ValveDetector(detector_params)
        self.tracker = ValveTracker(tracker_params)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._camera: PinholeCamera | None = None
        self._camera_frame_id = ''          # frame_id of the camera_info in use
        self.pairer = FramePairer()
        self.why = RejectionReport(time.monotonic())     # the why-no-valve diagnostic
        self.last_detection = None           # the latest Detection (for tests and tools)
        self._pose_source: CameraPoseSource | None = None
        self._joints: bytes | None = None    # the newest joint_states, serialised
        self._pose_error = ''
        try:
            self._pose_source = CameraPoseSource(self.get_parameter('urdf_path').value or None)
        except Exception as exc:  # noqa: BLE001 - any model problem: keep running, report why
            self._pose_error = f'cannot load the camera pose from the robot model: {exc}'
            self.get_logger().error(self._pose_error)

        self.pub_valve = self.create_publisher(ValveData, names.VALVE_DATA, 10)
        self.pub_tf = self.create_publisher(TFMessage, names.TF, TF_STREAM)   # torso -> valve_estimate
        self.pub_overlay = self.create_publisher(Image, names.PERCEPTION_OVERLAY, qos_profile_sensor_data)
        self.create_subscription(Image, names.CAMERA_COLOR, self._on_colour, qos_profile_sensor_data)
        self.create_subscription(Image, names.CAMERA_DEPTH, self._on_depth, qos_profile_sensor_data)
        self.create_subscription(CameraInfo, names.CAMERA_INFO, self._on_info, qos_profile_sensor_data)
        self.create_subscription(JointState, names.JOINT_STATES, self._on_joints, qos_profile_sensor_data,
                                 raw=True)
        self.get_logger().info(f'perception_node: {names.CAMERA_COLOR} + {names.CAMERA_DEPTH} -> '
                               f'{names.VALVE_DATA} (confirm after {tracker_params.confirm_detections})')

    # --- parameters ---------------------------------------------------------------------------
    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        values = spec_values(self, PARAMETERS)
        values.update({p.name: p.value for p in params})
        try:
            det, trk = build_params(values)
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

    def _on_joints(self, raw: bytes) -> None:
        # 500 Hz: only keep the newest, undecoded; it is decoded once per processed frame.
        self._joints = raw

    def _camera_pose(self) -> np.ndarray:
        """T_torso_camera at the latest joint state (rigid in our URDF; kept general)."""
        raw, self._joints = self._joints, None
        if raw is not None:
            try:
                msg = deserialize_message(raw, JointState)
                if len(msg.name) == len(msg.position):
                    self._pose_source.update(dict(zip(msg.name, msg.position)))
            except Exception as exc:  # noqa: BLE001 - NaN joint values, undecodable bytes: keep the last pose
                self._note('bad_joint_states', str(exc))
        return self._pose_source.pose()

    def _on_colour(self, msg: Image) -> None:
        self._offer(msg, is_colour=True)

    def _on_depth(self, msg: Image) -> None:
        self._offer(msg, is_colour=False)

    def _offer(self, msg: Image, is_colour: bool) -> None:
        tolerance = int(self.get_parameter('sync_tolerance').value * 1e9)
        offered = self.pairer.offer(msg, stamp_ns(msg), is_colour, tolerance)
        if offered.time_went_back:
            self._note('time_went_back', offered.time_went_back)
            self.tracker = ValveTracker(self.tracker.params)
        if offered.out_of_order:
            self._note('out_of_order', offered.out_of_order)
        if offered.pair is not None:
            self.process(*offered.pair)

    # --- processing ---------------------------------------------------------------------------
    def process(self, colour: Image, depth: Image) -> None:
        """Detect, track, publish for one colour/depth pair."""
        self.why.frames += 1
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
        est = state.estimate
        if est is not None or self.get_parameter('publish_empty').value:
            data = valve_data(colour, state)
            self.pub_valve.publish(data)
            if est is not None and state.confirmed:     # the frame consumers act on (ValveData.center)
                self.pub_tf.publish(valve_estimate_tf(data))
        self.why.confirmed += int(est is not None and state.confirmed)
        # Drawing and sending a frame nobody receives is the overlay's whole cost at idle.
        if self.get_parameter('publish_overlay').value and self.pub_overlay.get_subscription_count() > 0:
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
        out = Image(**rgb_image_fields(img))
        out.header = colour.header
        return out

    # --- diagnostics --------------------------------------------------------------------------
    def _note(self, reason: str, detail: str) -> None:
        self.why.note(reason, detail)
        self._maybe_report()

    def _maybe_report(self) -> None:
        text = self.why.due(time.monotonic(), self.get_parameter('diagnostics_period').value)
        if text:
            self.get_logger().warning(text)


def valve_data(colour: Image, state: Any) -> ValveData:
    """The ValveData of a tracker state (``torso``, stamped with the colour frame's capture time); confidence
    0 and not confirmed when there is no track."""
    msg = ValveData()
    msg.header.stamp = colour.header.stamp
    msg.header.frame_id = names.FRAME_TORSO
    msg.center.orientation.w = 1.0
    est = state.estimate
    if est is None:
        return msg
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
    return msg


def main(args: list[str] | None = None) -> None:
    run_node(PerceptionNode, args)
