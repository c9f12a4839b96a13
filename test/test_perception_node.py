"""perception_node over DDS with synthetic RGB-D frames (no simulator): pairing, output frame, no-valve, stale."""
from __future__ import annotations

import numpy as np
import yaml
from builtin_interfaces.msg import Time
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image

from coman_valve_msgs.msg import ValveData
from coman_valve_ros import names
from coman_valve_ros.nodes.perception_node import PARAMETERS, PerceptionNode
from coman_valve_ros.perception import DetectorParams, PinholeCamera
from coman_valve_ros.perception.camera_pose import CameraPoseSource
from coman_valve_ros.perception.geometry import quaternion_to_rotation
from coman_valve_ros.testing.synthetic import Scene, SceneValve, render

CAM = PinholeCamera.from_fov(640, 480, 58.0, 45.0)


def frame_msgs(rgb: np.ndarray, depth: np.ndarray, sec: int, nanosec: int = 0) -> tuple[Image, Image, CameraInfo]:
    stamp = Time(sec=sec, nanosec=nanosec)
    col, dep, info = Image(), Image(), CameraInfo()
    for m in (col, dep, info):
        m.header.stamp, m.header.frame_id = stamp, names.FRAME_CAMERA
    col.height, col.width, col.encoding, col.step, col.data = 480, 640, 'rgb8', 640 * 3, rgb.tobytes()
    dep.height, dep.width, dep.encoding, dep.step = 480, 640, '32FC1', 640 * 4
    dep.data = depth.astype('<f4').tobytes()
    info.height, info.width, info.k = 480, 640, CAM.k.ravel().tolist()
    return col, dep, info


def start(ros, **params):
    overrides = [Parameter(k, value=v) for k, v in params.items()]
    node = ros.add(PerceptionNode(context=ros.context, parameter_overrides=overrides))
    pub_node = ros.make_node('frames')
    pubs = [pub_node.create_publisher(t, n, qos_profile_sensor_data)
            for t, n in ((Image, names.CAMERA_COLOR), (Image, names.CAMERA_DEPTH), (CameraInfo, names.CAMERA_INFO))]
    got = ros.collect(ValveData, names.VALVE_DATA)
    overlays = ros.collect(Image, names.PERCEPTION_OVERLAY, qos_profile_sensor_data)
    ros.wait_until(lambda: all(p.get_subscription_count() > 0 for p in pubs), 5.0, 'perception subscriptions')
    info = frame_msgs(np.zeros((480, 640, 3), np.uint8), np.zeros((480, 640), np.float32), 0)[2]

    def info_received() -> bool:
        pubs[2].publish(info)
        return node._camera is not None

    ros.wait_until(info_received, 5.0, 'camera_info at the node')
    return node, pub_node, pubs, got, overlays


def publish_until(ros, pubs, msgs, done, what, attempts=4):
    """Publish a frame triple (depth first: pairing must not depend on order) until ``done()``.

    Camera topics are best effort: on a loaded machine a 1 MB frame can be dropped, so it is re-sent
    (same stamps) when nothing happened within 1.5 s."""
    for attempt in range(attempts):
        pubs[2].publish(msgs[2])
        pubs[1].publish(msgs[1])
        pubs[0].publish(msgs[0])
        try:
            ros.wait_until(done, 1.5, what)
            return
        except AssertionError:
            if attempt == attempts - 1:
                raise


def send(ros, pubs, msgs, got, count):
    n0 = len(got)
    publish_until(ros, pubs, msgs, lambda: len(got) >= n0 + count, 'ValveData')


def test_valve_confirmed_in_torso_frame(ros):
    c_cam, ax_cam = np.array([0.05, 0.1, 1.3]), np.array([0.2, -0.5, -0.85])
    ax_cam /= np.linalg.norm(ax_cam)
    rgb, depth = render(CAM, Scene([SceneValve(c_cam, ax_cam, 0.15, spokes=3)], wall_depth=1.8), seed=2)
    node, _, pubs, got, overlays = start(ros, confirm_detections=3)
    for k in range(3):
        send(ros, pubs, frame_msgs(rgb, depth, 10 + k), got, 1)
    assert [m.confirmed for m in got] == [False, False, True], node.why.last_detail
    assert got[0].confidence <= 0.5 < got[2].confidence
    msg = got[-1]
    t = CameraPoseSource().pose()
    c_t = t[:3, :3] @ c_cam + t[:3, 3]
    ax_t = t[:3, :3] @ ax_cam
    p = msg.center.position
    assert msg.header.frame_id == names.FRAME_TORSO and msg.header.stamp.sec == 12
    assert np.linalg.norm(np.array([p.x, p.y, p.z]) - c_t) < 0.005
    o = msg.center.orientation
    rot = quaternion_to_rotation([o.x, o.y, o.z, o.w])
    assert np.degrees(np.arccos(np.clip(rot[:, 2] @ ax_t, -1, 1))) < 2.0
    assert abs(rot[2, 0]) < 1e-6                       # x horizontal in torso
    assert abs(msg.radius - 0.15) < 0.003 and msg.inlier_count > 100 and msg.detections == 3
    ros.wait_until(lambda: len(overlays) >= 3, 5.0, 'overlay images')
    ov = np.frombuffer(overlays[-1].data, np.uint8).reshape(480, 640, 3)
    assert overlays[-1].encoding == 'rgb8' and np.any(ov != rgb)     # something was drawn


def test_no_valve_publishes_zero_confidence_and_says_why(ros, capfd):
    rgb, depth = render(CAM, Scene([], wall_depth=2.0), seed=0)
    node, _, pubs, got, _ = start(ros, diagnostics_period=0.1)
    for k in range(3):
        send(ros, pubs, frame_msgs(rgb, depth, 5 + k), got, 1)
        ros.spin_for(0.12)
    assert all(m.confidence == 0.0 and not m.confirmed for m in got)
    assert node.last_detection.reason == 'no_red_pixels'
    err = capfd.readouterr().err
    assert 'not confirmed because: no_red_pixels' in err and '0 confirmed' in err


def test_unpaired_and_stale_frames_are_dropped(ros):
    c_cam = np.array([0.0, 0.0, 1.2])
    rgb, depth = render(CAM, Scene([SceneValve(c_cam, np.array([0.0, 0.0, -1.0]), 0.15)]), seed=0)
    node, pub_node, pubs, got, _ = start(ros, max_frame_age=0.5)
    col, _, info = frame_msgs(rgb, depth, 3)
    _, dep, _ = frame_msgs(rgb, depth, 3, nanosec=50_000_000)       # 50 ms apart: not a pair
    pubs[2].publish(info)
    pubs[0].publish(col)
    pubs[1].publish(dep)
    ros.spin_for(0.5)
    assert got == []
    # Sim time 20 s: a frame stamped 3 s is stale.
    clock = pub_node.create_publisher(Clock, names.CLOCK, 10)
    ros.wait_until(lambda: clock.get_subscription_count() > 0, 5.0, '/clock subscription')
    clock.publish(Clock(clock=Time(sec=20)))
    ros.wait_until(lambda: node.get_clock().now().nanoseconds >= 20_000_000_000, 5.0, 'sim time')
    publish_until(ros, pubs, frame_msgs(rgb, depth, 3), lambda: node.why.last_detail.startswith('stale_frame'),
                  'stale frame noticed')
    assert got == [] and node.last_detection is None          # nothing published, nothing evaluated
    send(ros, pubs, frame_msgs(rgb, depth, 20), got, 1)
    assert node.last_detection.reason == 'ok'


def test_frames_that_cannot_be_evaluated_leave_the_track_alone(ros):
    """A depth image in another frame, or a pair whose sizes disagree with each other or with camera_info, is
    no news about the valve: nothing published, the tracker not touched (one such frame de-confirmed a
    confirmed track); the diagnostic says why."""
    c_cam = np.array([0.0, 0.0, 1.2])
    rgb, depth = render(CAM, Scene([SceneValve(c_cam, np.array([0.0, 0.0, -1.0]), 0.15)]), seed=0)
    node, _, pubs, got, _ = start(ros, confirm_detections=2)
    for k in range(2):
        send(ros, pubs, frame_msgs(rgb, depth, 10 + k), got, 1)
    assert got[-1].confirmed
    col, dep, info = frame_msgs(rgb, depth, 12)
    dep.header.frame_id = 'somewhere_else'
    publish_until(ros, pubs, (col, dep, info), lambda: node.why.last_detail.startswith('wrong_frame'), 'wrong frame')
    assert 'depth image frame_id' in node.why.last_detail
    small = frame_msgs(rgb[:240, :320].copy(), depth[:240, :320].copy(), 13)
    for m in small[:2]:
        m.height, m.width, m.step = 240, 320, m.step // 2
    publish_until(ros, pubs, (small[0], small[1], info), lambda: node.why.last_detail.startswith('bad_input'),
                  'size mismatch noticed')
    n = len(got)
    ros.spin_for(0.2)
    assert len(got) == n and node.tracker.state().confirmed
    send(ros, pubs, frame_msgs(rgb, depth, 14), got, 1)
    assert got[-1].confirmed and got[-1].detections == 3


def test_a_late_pair_is_dropped_and_time_going_back_restarts_pairing_and_tracking(ros):
    """An older pair arriving after a newer one would publish an older estimate after it: dropped. A stamp far
    before the last pair (a restarted sim): the old timeline's unpaired frames and track are forgotten, and the
    new frames pair again (they were evicted by the old ones before)."""
    c_cam = np.array([0.0, 0.0, 1.2])
    rgb, depth = render(CAM, Scene([SceneValve(c_cam, np.array([0.0, 0.0, -1.0]), 0.15)]), seed=0)
    node, _, pubs, got, _ = start(ros, confirm_detections=2)
    send(ros, pubs, frame_msgs(rgb, depth, 30), got, 1)
    publish_until(ros, pubs, frame_msgs(rgb, depth, 29), lambda: node.why.last_detail.startswith('out_of_order'),
                  'late pair noticed')
    assert got[-1].header.stamp.sec == 30
    # old-timeline leftovers that never found a partner
    for k in range(4):
        pubs[0].publish(frame_msgs(rgb, depth, 31 + k)[0])
    ros.spin_for(0.3)
    send(ros, pubs, frame_msgs(rgb, depth, 3), got, 1)           # the sim restarted: 3 s
    assert got[-1].header.stamp.sec == 3 and got[-1].detections == 1 and not got[-1].confirmed
    assert node.why.reasons['time_went_back'] == 1
    send(ros, pubs, frame_msgs(rgb, depth, 4), got, 1)
    assert got[-1].confirmed


def test_bad_parameters_rejected(ros):
    node, *_ = start(ros)
    res = node.set_parameters([Parameter('radius_min', value=0.5)])       # > radius_max
    assert not res[0].successful
    assert node.set_parameters([Parameter('radius_max', value=0.4)])[0].successful
    assert node.detector.params.radius_max == 0.4


def test_yaml_matches_declared_defaults():
    with open('config/perception.yaml') as f:
        values = yaml.safe_load(f)['perception_node']['ros__parameters']
    defaults = DetectorParams()
    for spec in PARAMETERS:
        assert values[spec.name] == spec.default, spec.name
        if spec.field is not None and spec.field[0] is DetectorParams:
            assert spec.default == getattr(defaults, spec.name), spec.name
    assert set(values) == {'use_sim_time', *(spec.name for spec in PARAMETERS)}
