"""markers_node over ROS: each input drawn in its namespace and frame (valve torus and spokes, grasp points, wrench
arrow, stiffness ellipsoids in the hand frame, a torso-frame stiffness turned with /tf), a stale stream deleted,
a carried estimate not hidden by perception's unconfirmed frames, and a NaN stiffness refused without stopping
the rest."""
from __future__ import annotations

import math

import numpy as np
from coman_valve_msgs.msg import ImpedanceState, ManipulationState, ValveData
from geometry_msgs.msg import Pose, TransformStamped, WrenchStamped
from rclpy.parameter import Parameter
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import Marker, MarkerArray

from coman_valve_ros import names
from coman_valve_ros.core.rotations import quaternion_to_matrix
from coman_valve_ros.nodes.markers_node import MarkersNode
from coman_valve_ros.nodes.qos import COMMANDS, ESTIMATES, LATCHED, TF_LATCHED, TF_STREAM


class Bench:
    def __init__(self, ros, **params) -> None:
        self.ros = ros
        self.node = ros.add(MarkersNode(context=ros.context, parameter_overrides=[
            Parameter('use_sim_time', value=False), Parameter('publish_rate', value=20.0),
            *(Parameter(k, value=v) for k, v in params.items())]))
        self.h = ros.make_node('markers_bench')
        self.arrays = ros.collect(MarkerArray, names.MARKERS, COMMANDS)
        pub = self.h.create_publisher
        self.valve = pub(ValveData, names.VALVE_DATA, ESTIMATES)
        self.state = pub(ManipulationState, names.MANIPULATION_STATE, LATCHED)
        self.wrench = pub(WrenchStamped, names.WRIST_WRENCH['left'], 10)
        self.impedance = pub(ImpedanceState, names.IMPEDANCE_STATE, 10)
        self.tf_static = pub(TFMessage, names.TF_STATIC, TF_LATCHED)
        self.tf = pub(TFMessage, names.TF, TF_STREAM)

    def stamp(self):
        return self.h.get_clock().now().to_msg()

    def latest(self) -> dict[tuple[str, int], Marker]:
        """The markers as a viewer holds them now: every array applied in order (ADD replaces, DELETE removes)."""
        shown: dict[tuple[str, int], Marker] = {}
        for array in self.arrays:
            for m in array.markers:
                if m.action == Marker.DELETE:
                    shown.pop((m.ns, m.id), None)
                else:
                    shown[(m.ns, m.id)] = m
        return shown

    def wait_for(self, key: tuple[str, int], what: str, present: bool = True, timeout: float = 5.0) -> Marker | None:
        self.ros.wait_until(lambda: (key in self.latest()) == present, timeout, what)
        return self.latest().get(key)


def _valve(stamp, confirmed=True, detections=5) -> ValveData:
    v = ValveData(radius=0.15, confirmed=confirmed, detections=detections, spoke_angles=[0.3, 0.3 + 2 * math.pi / 3])
    v.header.stamp, v.header.frame_id = stamp, names.FRAME_TORSO
    v.center.position.x, v.center.position.z, v.center.orientation.w = 0.4, 0.1, 1.0
    return v


def _K(diag) -> list[float]:
    K = np.zeros((6, 6))
    K[:3, :3] = np.diag(diag)
    K[3:, 3:] = np.eye(3) * 5.0
    return K.ravel().tolist()


def _axes(m: Marker) -> np.ndarray:
    """The ellipsoid as the matrix V diag(diameters) V^T, in its frame."""
    o = m.pose.orientation
    V = quaternion_to_matrix(o.x, o.y, o.z, o.w)
    return V @ np.diag([m.scale.x, m.scale.y, m.scale.z]) @ V.T


def test_every_input_is_drawn_in_its_namespace_and_frame(ros) -> None:
    b = Bench(ros, stiffness_scale=0.001, force_scale=0.01)
    ros.wait_until(lambda: b.valve.get_subscription_count() and b.impedance.get_subscription_count(), 10.0,
                   'markers_node subscribed')
    b.valve.publish(_valve(b.stamp()))
    torus = b.wait_for(('valve_estimate', 0), 'the valve torus')
    assert torus.type == Marker.TRIANGLE_LIST and torus.header.frame_id == names.FRAME_TORSO
    assert torus.pose.position.x == 0.4 and len(torus.points) % 3 == 0
    P = np.array([[p.x, p.y, p.z] for p in torus.points])
    assert np.allclose(np.hypot(np.hypot(P[:, 0], P[:, 1]) - 0.15, P[:, 2]), 0.012)       # the rim, in valve frame
    assert len(b.latest()[('valve_estimate', 1)].points) == 4                                  # two spokes
    state = ManipulationState()
    state.header.stamp = b.stamp()
    state.grasp_poses = [Pose(), Pose()]
    state.grasp_poses[0].position.y, state.grasp_poses[1].position.y = 0.15, -0.15
    b.state.publish(state)
    grasp = b.wait_for(('grasp_points', 0), 'grasp points')
    assert grasp.type == Marker.SPHERE_LIST and [p.y for p in grasp.points] == [0.15, -0.15]
    w = WrenchStamped()
    w.header.stamp, w.header.frame_id = b.stamp(), 'left_ft_sensor'
    w.wrench.force.z = 10.0
    b.wrench.publish(w)
    arrow = b.wait_for(('wrist_wrench', 0), 'the wrist force arrow')
    assert arrow.header.frame_id == 'left_ft_sensor' and arrow.points[1].z == 0.1
    # Stiffness: left given in its hand frame; right in torso, turned into right_hand with /tf.
    st = ImpedanceState()
    st.header.stamp = b.stamp()
    st.left.frame_id, st.right.frame_id = names.FRAME_LEFT_HAND, names.FRAME_TORSO
    st.left.desired_stiffness, st.left.realized_stiffness = _K([100, 200, 300]), _K([1000, 2000, 3000])
    st.right.desired_stiffness = st.right.realized_stiffness = _K([100, 200, 400])
    b.impedance.publish(st)
    left = b.wait_for(('stiffness_desired', 0), 'the left desired ellipsoid')
    assert left.header.frame_id == names.FRAME_LEFT_HAND and left.type == Marker.SPHERE
    assert np.allclose(_axes(left), np.diag([0.1, 0.2, 0.3]), atol=1e-9)
    realized = b.latest()[('stiffness_realized', 0)]
    assert np.allclose(_axes(realized), 0.4 * np.eye(3))         # 1-3 m clipped at stiffness_max_diameter
    assert ('stiffness_desired', 1) not in b.latest()            # no /tf yet: the torso-frame arm is not drawn
    tf = TransformStamped()
    tf.header.stamp, tf.header.frame_id, tf.child_frame_id = b.stamp(), names.FRAME_TORSO, names.FRAME_RIGHT_HAND
    tf.transform.rotation.z, tf.transform.rotation.w = math.sin(math.pi / 4), math.cos(math.pi / 4)  # hand x = torso y
    b.tf_static.publish(TFMessage(transforms=[tf]))
    st.header.stamp = b.stamp()
    b.impedance.publish(st)
    right = b.wait_for(('stiffness_desired', 1), 'the right ellipsoid, once /tf knows the hand')
    assert right.header.frame_id == names.FRAME_RIGHT_HAND
    assert np.allclose(_axes(right), np.diag([0.2, 0.1, 0.4]), atol=1e-9)   # torso y (200 N/m) is hand x


def test_stale_streams_are_deleted_and_a_carried_valve_stays(ros) -> None:
    b = Bench(ros, stale_after=0.3, valve_hold=1.0)
    ros.wait_until(lambda: b.wrench.get_subscription_count() and b.valve.get_subscription_count(), 10.0,
                   'markers_node subscribed')
    w = WrenchStamped()
    w.header.stamp, w.header.frame_id = b.stamp(), 'left_ft_sensor'
    w.wrench.force.x = 5.0
    b.wrench.publish(w)
    b.wait_for(('wrist_wrench', 0), 'the arrow')
    b.wait_for(('wrist_wrench', 0), 'the arrow deleted once the wrench is stale', present=False, timeout=3.0)
    b.valve.publish(_valve(b.stamp(), detections=0))                 # walking's carried estimate
    carried = b.wait_for(('valve_estimate', 0), 'the carried valve')
    assert carried.color.b > carried.color.g                          # drawn as carried (blue), not detected
    for _ in range(3):                                               # perception close up: nothing confirmed
        b.valve.publish(_valve(b.stamp(), confirmed=False, detections=0))
        ros.spin_for(0.1)
    assert ('valve_estimate', 0) in b.latest()
    b.wait_for(('valve_estimate', 0), 'the valve deleted after valve_hold', present=False, timeout=3.0)


def test_a_nan_stiffness_is_refused_and_the_rest_still_drawn(ros) -> None:
    """A NaN in the left arm's matrix: its ellipsoids are not drawn; the right arm's and the valve still are."""
    b = Bench(ros)
    ros.wait_until(lambda: b.impedance.get_subscription_count() and b.valve.get_subscription_count(), 10.0,
                   'markers_node subscribed')
    st = ImpedanceState()
    st.header.stamp = b.stamp()
    st.left.frame_id, st.right.frame_id = names.FRAME_LEFT_HAND, names.FRAME_RIGHT_HAND
    st.left.desired_stiffness = st.left.realized_stiffness = _K([float('nan'), 1.0, 1.0])
    st.right.desired_stiffness = st.right.realized_stiffness = _K([100, 100, 100])
    b.impedance.publish(st)
    b.valve.publish(_valve(b.stamp()))
    b.wait_for(('valve_estimate', 0), 'the valve, despite the bad stiffness')
    b.wait_for(('stiffness_desired', 1), "the right arm's ellipsoid, despite the left arm's NaN")
    ros.spin_for(0.3)
    assert ('stiffness_desired', 0) not in b.latest() and ('stiffness_realized', 0) not in b.latest()
