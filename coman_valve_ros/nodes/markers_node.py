"""markers_node: the task as RViz and Foxglove draw it, on /coman/markers (visualization_msgs/MarkerArray).

A viewer's node, like recorder_node: no robot node reads its output. ``publish_rate`` times per second (sim time)
it draws what is current, each kind in its own namespace:

* ``valve_estimate``: the last confirmed ValveData (for ``valve_hold``) as a torus (rim radius,
  ``valve_tube_radius``) with its spokes, in torso; green when freshly detected, blue when carried over by
  walking_node's odometry (detections 0);
* ``ground_truth``: the simulator's valve (world frame), grey; only with ``show_ground_truth`` (sim only);
* ``grasp_points``: manipulation_node's planned grasp points on the rim (ManipulationState.grasp_poses);
* ``hand_targets``: the hands' desired poses (ArmTargets) as x/y/z axes (red/green/blue);
* ``wrist_wrench``: the force each wrist F/T sensor measures, as an arrow in its sensor frame;
* ``stiffness_desired`` / ``stiffness_realized``: the translational stiffness ellipsoids at each hand
  (ImpedanceState, paper Figs. 8-9): axes along K's eigenvectors, diameters ``stiffness_scale`` x eigenvalue.
  A stiffness given in torso (Reach, Disengage) is turned into the hand frame with /tf.

A marker that no longer applies (valve lost, no wrench for 1 s sim) is deleted, once. An unchanged marker is sent
again only every ``RESEND_PERIOD`` (a viewer keeps it until replaced); the torus meshes are built once per size.
Inputs of the high-rate streams are read as the newest sample at each tick (:class:`LatestMessage`), not one
callback per message.
"""
from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np
from builtin_interfaces.msg import Duration
from coman_valve_msgs.msg import ArmTargets, ImpedanceState, ManipulationState, ValveData, ValveGroundTruth
from geometry_msgs.msg import Point, Pose, WrenchStamped
from rclpy.node import Node
from std_msgs.msg import ColorRGBA
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import Marker, MarkerArray

from coman_valve_ros import names
from coman_valve_ros.core.rotations import quaternion_to_matrix
from coman_valve_ros.nodes.frames import pose_matrix, pose_msg
from coman_valve_ros.nodes.common import LatestMessage, declare_specs, prefer_sim_time, run_node
from coman_valve_ros.nodes.qos import COMMANDS, ESTIMATES, LATEST, STATES, TF_LATCHED, TF_STREAM
from coman_valve_ros.params import ParamSpec
from coman_valve_ros.robot_state.tf_buffer import TfBuffer, TfLookupError
from coman_valve_ros.visualization.geometry import (MarkerGeometryError, force_arrow, spoke_segments,
                                                    stiffness_ellipsoid, torus_triangles, translational_block)

PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec('publish_rate', 10.0, 'MarkerArray rate (sim time)', 'Hz sim', (0.5, 100.0), read_only=True),
    ParamSpec('show_ground_truth', True, "draw the simulator's valve too (namespace ground_truth; sim only)"),
    ParamSpec('valve_tube_radius', 0.012, 'rim tube radius of the drawn valve estimate', 'm', (0.001, 0.05)),
    ParamSpec('stiffness_scale', 0.0005, 'ellipsoid diameter per unit of stiffness', 'm/(N/m)', (1e-6, 0.1)),
    ParamSpec('stiffness_max_diameter', 0.4, 'largest ellipsoid diameter drawn', 'm', (0.01, 5.0)),
    ParamSpec('force_scale', 0.01, 'wrench arrow length per newton', 'm/N', (1e-4, 1.0)),
    ParamSpec('force_max_length', 0.5, 'longest wrench arrow drawn', 'm', (0.01, 5.0)),
    ParamSpec('hand_axis_length', 0.06, 'length of the hand target axes', 'm', (0.005, 0.5)),
    ParamSpec('stale_after', 1.0, 'a stream silent this long is no longer drawn', 's sim', (0.05, 60.0)),
    ParamSpec('valve_hold', 5.0, 'the last confirmed valve estimate stays drawn this long', 's sim', (0.1, 600.0)),
    ParamSpec('tf_cache_time', 10.0, 'history of /tf kept for look-ups', 's sim', (0.5, 600.0), read_only=True),
)

SIDES = ('left', 'right')
RESEND_PERIOD = 1.0          # [s sim] an unchanged marker is sent again this often (viewers that join late)
_GREEN, _BLUE, _GREY = (0.1, 0.8, 0.2, 0.8), (0.2, 0.5, 1.0, 0.8), (0.6, 0.6, 0.6, 0.35)
_DESIRED, _REALIZED = (0.2, 0.6, 1.0, 0.35), (1.0, 0.45, 0.1, 0.35)
_GRASP, _WRENCH = (1.0, 0.9, 0.1, 1.0), (1.0, 0.2, 0.6, 1.0)
_AXES = ((1.0, 0.1, 0.1, 1.0), (0.1, 1.0, 0.1, 1.0), (0.2, 0.3, 1.0, 1.0))


def _secs(stamp: Any) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def _points(xyz: Iterable[Iterable[float]]) -> list[Point]:
    return [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in xyz]




def _marker(ns: str, mid: int, kind: int, frame: str, stamp: Any, rgba: tuple[float, ...],
            scale: Iterable[float] = (1.0, 1.0, 1.0), pose: Pose | None = None) -> Marker:
    m = Marker(ns=ns, id=mid, type=kind, action=Marker.ADD, pose=pose or Pose(), lifetime=Duration())
    m.header.frame_id, m.header.stamp = frame, stamp
    m.scale.x, m.scale.y, m.scale.z = (float(v) for v in scale)
    m.color = ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
    if pose is None:
        m.pose.orientation.w = 1.0
    return m


class MarkersNode(Node):
    """Valve, grasp, hand targets, wrenches and stiffness ellipsoids -> /coman/markers (see module doc)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('markers_node', **kwargs)
        prefer_sim_time(self)
        self.values = declare_specs(self, PARAMETERS)
        self.tf = TfBuffer(cache_time=float(self.values['tf_cache_time']))
        self._valve: ValveData | None = None
        self._manipulation: ManipulationState | None = None
        self._latest: dict[str, Any] = {}           # stream -> its newest message
        self._shown: set[tuple[str, int]] = set()    # markers drawn at the last tick
        self._sent: dict[tuple[str, int], tuple[Any, float]] = {}   # (ns, id) -> (content key, when sent [s sim])
        self._meshes: dict[tuple[float, float], list[Point]] = {}
        self.create_subscription(ValveData, names.VALVE_DATA, self._on_valve, ESTIMATES)
        self.create_subscription(ManipulationState, names.MANIPULATION_STATE, self._on_manipulation, STATES)
        self.create_subscription(TFMessage, names.TF, lambda m: self._on_tf(m, False), TF_STREAM)
        self.create_subscription(TFMessage, names.TF_STATIC, lambda m: self._on_tf(m, True), TF_LATCHED)
        self._readers = {
            'targets': LatestMessage(self, ArmTargets, names.ARM_TARGETS, LATEST),
            'impedance': LatestMessage(self, ImpedanceState, names.IMPEDANCE_STATE, LATEST),
            'ground_truth': LatestMessage(self, ValveGroundTruth, names.GROUND_TRUTH_VALVE, LATEST),
            **{f'wrench_{s}': LatestMessage(self, WrenchStamped, names.WRIST_WRENCH[s], LATEST) for s in SIDES}}
        self._pub = self.create_publisher(MarkerArray, names.MARKERS, COMMANDS)
        self.create_timer(1.0 / float(self.values['publish_rate']), self._tick)
        self.add_on_set_parameters_callback(self._on_set)
        self.get_logger().info(f'markers_node up: {names.MARKERS} at {self.values["publish_rate"]:g} Hz (sim)')

    def _on_set(self, params: list[Any]) -> Any:
        from rcl_interfaces.msg import SetParametersResult
        for p in params:
            self.values[p.name] = p.value
        return SetParametersResult(successful=True)

    def _on_valve(self, msg: ValveData) -> None:
        # perception's unconfirmed frames (close up: nothing seen) do not hide walking's carried estimate
        if msg.confirmed:
            self._valve = msg

    def _on_manipulation(self, msg: ManipulationState) -> None:
        self._manipulation = msg

    def _on_tf(self, msg: TFMessage, static: bool) -> None:
        for t in msg.transforms:
            try:
                self.tf.add_message(t, static)
            except ValueError as exc:
                self.get_logger().warning(f'/tf{"_static" if static else ""}: {exc}', throttle_duration_sec=10.0)

    def _fresh(self, key: str, now: float) -> Any:
        """The newest message of stream ``key`` if it is at most ``stale_after`` old (sim time), else None."""
        msg = self._readers[key].take()
        if msg is not None:
            self._latest[key] = msg
        msg = self._latest.get(key)
        if msg is None or now - _secs(msg.header.stamp) > float(self.values['stale_after']):
            return None
        return msg

    def _tick(self) -> None:
        stamp = self.get_clock().now().to_msg()
        now = _secs(stamp)
        markers: list[Marker] = []
        for build in (self._valve_markers, self._ground_truth_markers, self._grasp_markers, self._target_markers,
                      self._wrench_markers, self._stiffness_markers):
            try:
                markers += build(now)
            except MarkerGeometryError as exc:
                self.get_logger().warning(f'{build.__name__[1:]}: not drawn: {exc}', throttle_duration_sec=10.0)
        keys = {(m.ns, m.id) for m in markers}
        markers = self._due(markers, now)
        for ns, mid in sorted(self._shown - keys):
            gone = Marker(ns=ns, id=mid, action=Marker.DELETE)
            gone.header.stamp = stamp
            markers.append(gone)
            self._sent.pop((ns, mid), None)
        self._shown = keys
        if markers:
            self._pub.publish(MarkerArray(markers=markers))

    def _torus(self, radius: float) -> list[Point]:
        """The torus mesh of a rim ``radius`` [m], built once per size (1152 points: ~3 ms to build)."""
        key = (round(float(radius), 4), float(self.values['valve_tube_radius']))
        if key not in self._meshes:
            if len(self._meshes) > 8:
                self._meshes.clear()
            self._meshes[key] = _points(torus_triangles(key[0], key[1], n_major=24, n_minor=8))
        return self._meshes[key]

    def _due(self, markers: list[Marker], now: float) -> list[Marker]:
        """The markers to send: those whose content changed since they were last sent, and the others every
        ``RESEND_PERIOD`` (a viewer keeps a marker until it is replaced; late joiners get it within that)."""
        out = []
        for m in markers:
            p, o, c = m.pose.position, m.pose.orientation, m.color
            key = (m.type, m.header.frame_id, round(p.x, 4), round(p.y, 4), round(p.z, 4), round(o.x, 4),
                   round(o.y, 4), round(o.z, 4), round(o.w, 4), round(m.scale.x, 4), round(m.scale.y, 4),
                   round(m.scale.z, 4), c.r, c.g, c.b, c.a, id(m.points) if len(m.points) > 100 else
                   tuple((round(q.x, 4), round(q.y, 4), round(q.z, 4)) for q in m.points))
            last = self._sent.get((m.ns, m.id))
            if last is None or last[0] != key or now - last[1] >= RESEND_PERIOD:
                self._sent[(m.ns, m.id)] = (key, now)
                out.append(m)
        return out

    def _valve_markers(self, now: float) -> list[Marker]:
        v = self._valve
        if v is None or now - _secs(v.header.stamp) > float(self.values['valve_hold']):
            return []
        rgba = _BLUE if v.detections == 0 else _GREEN
        torus = _marker('valve_estimate', 0, Marker.TRIANGLE_LIST, v.header.frame_id, v.header.stamp, rgba,
                        pose=v.center)
        torus.points = self._torus(v.radius)
        out = [torus]
        if len(v.spoke_angles):
            spokes = _marker('valve_estimate', 1, Marker.LINE_LIST, v.header.frame_id, v.header.stamp, rgba,
                             (0.008, 0.0, 0.0), pose=v.center)
            spokes.points = _points(spoke_segments(v.radius, list(v.spoke_angles)))
            out.append(spokes)
        return out

    def _ground_truth_markers(self, now: float) -> list[Marker]:
        gt = self._fresh('ground_truth', now)
        if gt is None or not gt.present or not self.values['show_ground_truth']:
            return []
        T = pose_matrix(gt.pose)
        R_turn = quaternion_to_matrix(0.0, 0.0, np.sin(gt.angle / 2.0), np.cos(gt.angle / 2.0))
        T[:3, :3] = T[:3, :3] @ R_turn        # the wheel as turned (its spokes move with it)
        torus = _marker('ground_truth', 0, Marker.TRIANGLE_LIST, gt.header.frame_id or names.FRAME_WORLD,
                        gt.header.stamp, _GREY, pose=pose_msg(T))
        torus.points = self._torus(gt.radius)
        return [torus]

    def _grasp_markers(self, now: float) -> list[Marker]:
        m = self._manipulation
        if m is None or not m.grasp_poses:
            return []
        d = 2.5 * float(self.values['valve_tube_radius'])
        spheres = _marker('grasp_points', 0, Marker.SPHERE_LIST, names.FRAME_TORSO, m.header.stamp, _GRASP,
                          (d, d, d))
        spheres.points = [Point(x=p.position.x, y=p.position.y, z=p.position.z) for p in m.grasp_poses]
        return [spheres]

    def _target_markers(self, now: float) -> list[Marker]:
        t = self._fresh('targets', now)
        if t is None:
            return []
        axes = _marker('hand_targets', 0, Marker.LINE_LIST, t.header.frame_id or names.FRAME_TORSO,
                       t.header.stamp, _AXES[0], (0.006, 0.0, 0.0))
        length = float(self.values['hand_axis_length'])
        for pose in (t.left_hand, t.right_hand):
            T = pose_matrix(pose)
            for k in range(3):
                axes.points += _points([T[:3, 3], T[:3, 3] + length * T[:3, k]])
                axes.colors += [ColorRGBA(r=_AXES[k][0], g=_AXES[k][1], b=_AXES[k][2], a=1.0)] * 2
        return [axes]

    def _wrench_markers(self, now: float) -> list[Marker]:
        out = []
        for i, side in enumerate(SIDES):
            w = self._fresh(f'wrench_{side}', now)
            if w is None:
                continue
            f = w.wrench.force
            ends = force_arrow(np.array([f.x, f.y, f.z]), float(self.values['force_scale']),
                               float(self.values['force_max_length']))
            if ends is None:
                continue
            arrow = _marker('wrist_wrench', i, Marker.ARROW, w.header.frame_id, w.header.stamp, _WRENCH,
                            (0.01, 0.02, 0.03))
            arrow.points = _points(ends)
            out.append(arrow)
        return out

    def _stiffness_markers(self, now: float) -> list[Marker]:
        st = self._fresh('impedance', now)
        if st is None:
            return []
        out = []
        scale, largest = float(self.values['stiffness_scale']), float(self.values['stiffness_max_diameter'])
        for i, side in enumerate(SIDES):
            arm, hand = getattr(st, side), names.FRAME_LEFT_HAND if side == 'left' else names.FRAME_RIGHT_HAND
            R = np.eye(3)                                   # arm.frame_id -> hand
            if arm.frame_id != hand:
                try:
                    R = self.tf.lookup(hand, arm.frame_id)[:3, :3]
                except TfLookupError:
                    continue                                # no /tf yet: nothing drawn for this arm
            for ns, K6, rgba in (('stiffness_desired', arm.desired_stiffness, _DESIRED),
                                 ('stiffness_realized', arm.realized_stiffness, _REALIZED)):
                try:        # one arm's bad matrix must not hide the other's ellipsoids
                    e = stiffness_ellipsoid(R @ translational_block(K6) @ R.T, scale, largest)
                except MarkerGeometryError as exc:
                    self.get_logger().warning(f'{ns} {side}: not drawn: {exc}', throttle_duration_sec=10.0)
                    continue
                if e.indefinite:
                    self.get_logger().warning(f'{ns} {side}: eigenvalues {np.round(e.eigenvalues, 1).tolist()} N/m '
                                              'include a negative one (drawn at the smallest size)',
                                              throttle_duration_sec=10.0)
                pose = Pose()
                q = pose.orientation
                q.x, q.y, q.z, q.w = e.quaternion
                out.append(_marker(ns, i, Marker.SPHERE, hand, st.header.stamp, rgba, e.scale, pose))
        return out

    def destroy_node(self) -> None:
        for reader in self._readers.values():
            reader.destroy()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    run_node(MarkersNode, args)


if __name__ == '__main__':
    main()
