"""sim_node's topics out: the publishers, the template encoders of the fast streams, and the messages.

The 1 kHz streams (joint_states, wrenches, IMU, /clock) are published as bytes from templates
(transport/cdr.py: rclpy's message conversion was the largest cost of a tick); the wire format is the same.
The camera, ground truth, step status, watchdog and diagnostics are ordinary messages. QoS: see nodes/qos.py;
the camera is BEST_EFFORT (subscribe with qos_profile_sensor_data).
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion, WrenchStamped
from rclpy.qos import qos_profile_sensor_data
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import CameraInfo, Image, Imu, JointState
from std_msgs.msg import Header, String

from tf2_msgs.msg import TFMessage

from coman_valve_msgs.msg import BaseStepStatus, ValveGroundTruth
from coman_valve_ros import names
from coman_valve_ros.nodes.frames import pose_transform
from coman_valve_ros.nodes.qos import LATCHED, STREAM_OUT, TF_STREAM
from coman_valve_ros.simulation.camera import camera_info_fields, image_fields
from coman_valve_ros.transport import cdr

SIDES = ('left', 'right')


def pose_msg(position: Any, quaternion: Any) -> Pose:
    """A Pose of a position [m] and a quaternion (x, y, z, w)."""
    x, y, z = (float(v) for v in position)
    qx, qy, qz, qw = (float(v) for v in quaternion)
    return Pose(position=Point(x=x, y=y, z=z), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw))


class SimOutputs:
    """Every topic sim_node publishes, created on ``node``; ``joint_names``: the joint_states names."""

    def __init__(self, node: Any, joint_names: Sequence[str], diagnostics: bool) -> None:
        n = len(joint_names)
        self._js_enc = cdr.Encoder(cdr.JOINT_STATE, '', {'position': n, 'velocity': n, 'effort': n},
                                   name=list(joint_names))
        self._wrench_enc = {side: cdr.Encoder(cdr.WRENCH_STAMPED, f'{side}_ft_sensor') for side in SIDES}
        self._imu_enc = cdr.Encoder(cdr.IMU, names.FRAME_BASE)
        pub = node.create_publisher
        self.joint_states = pub(JointState, names.JOINT_STATES, STREAM_OUT)
        self._clock = pub(ClockMsg, names.CLOCK, STREAM_OUT)
        self._wrench = {s: pub(WrenchStamped, names.WRIST_WRENCH[s], STREAM_OUT) for s in SIDES}
        self._imu = pub(Imu, names.IMU, STREAM_OUT)
        self._rgb = pub(Image, names.CAMERA_COLOR, qos_profile_sensor_data)
        self._depth = pub(Image, names.CAMERA_DEPTH, qos_profile_sensor_data)
        self._info = pub(CameraInfo, names.CAMERA_INFO, qos_profile_sensor_data)
        self._status = pub(BaseStepStatus, names.BASE_STEP_STATUS, STREAM_OUT)
        self._gt_valve = pub(ValveGroundTruth, names.GROUND_TRUTH_VALVE, STREAM_OUT)
        self._gt_base = pub(PoseStamped, names.GROUND_TRUTH_BASE, STREAM_OUT)
        # world -> base on /tf too (sim only: the ground truth; the robot's own frames start at base)
        self._tf = pub(TFMessage, names.TF, TF_STREAM)
        # Latched: a supervisor joining late still sees whether the robot is in the watchdog hold.
        self._watchdog = pub(String, names.SIM_WATCHDOG, LATCHED)
        # Latched: a controller learns whether its answer to every tick is awaited (lockstep) or not (paced).
        self._clock_mode = pub(String, names.SIM_CLOCK_MODE, LATCHED)
        self._diag = pub(DiagnosticArray, names.DIAGNOSTICS, 10) if diagnostics else None

    # ------------------------------------------------------------------------ every tick (bytes)
    def clock(self, sec: int, nsec: int) -> None:
        self._clock.publish(cdr.encode_clock(sec, nsec))

    def joint_state(self, sec: int, nsec: int, sample: Any) -> None:
        self.joint_states.publish(self._js_enc.encode(sec, nsec, position=sample.position, velocity=sample.velocity,
                                                      effort=sample.effort))

    def wrenches(self, sec: int, nsec: int, world: Any) -> None:
        for side in SIDES:
            self._wrench[side].publish(self._wrench_enc[side].encode(sec, nsec, wrench=world.wrench(side)))

    def imu(self, sec: int, nsec: int, sample: Any) -> None:
        self._imu.publish(self._imu_enc.encode(sec, nsec, orientation=sample.orientation,
                                               angular_velocity=sample.angular_velocity,
                                               linear_acceleration=sample.linear_acceleration))

    # ------------------------------------------------------------------------------- messages
    def ground_truth(self, stamp: TimeMsg, world: Any) -> None:
        header = Header(stamp=stamp, frame_id=names.FRAME_WORLD)
        base = world.base_pose()
        self._gt_base.publish(PoseStamped(header=header, pose=pose_msg(*base)))
        self._tf.publish(TFMessage(transforms=[pose_transform(names.FRAME_WORLD, names.FRAME_BASE, *base, stamp)]))
        valve = world.valve
        if valve is None:
            self._gt_valve.publish(ValveGroundTruth(header=header, present=False))
            return
        p = valve.params
        self._gt_valve.publish(ValveGroundTruth(
            header=header, present=True, pose=pose_msg(valve.position, valve.quaternion()), radius=float(p.radius),
            angle=float(valve.angle), velocity=float(valve.velocity), friction_torque=float(p.friction_torque),
            spring_stiffness=float(p.spring_stiffness), viscous_damping=float(p.viscous_damping)))

    def camera(self, stamp: TimeMsg, frame: Any) -> None:
        header = Header(stamp=stamp, frame_id=names.FRAME_CAMERA)
        color, depth = image_fields(frame.rgb, frame.depth, frame.intrinsics)
        self._rgb.publish(Image(header=header, **color))
        self._depth.publish(Image(header=header, **depth))
        self._info.publish(CameraInfo(header=header, **camera_info_fields(frame.intrinsics)))

    def status(self, stamp: TimeMsg, step_id: int, status: int, reason: str,
               done: tuple[float, float, float]) -> None:
        forward, lateral, rotate = (float(x) for x in done)
        self._status.publish(BaseStepStatus(header=Header(stamp=stamp), step_id=int(step_id), status=int(status),
                                            reason=reason, forward_done=forward, lateral_done=lateral,
                                            rotate_done=rotate))

    def watchdog(self, text: str) -> None:
        self._watchdog.publish(String(data=text))

    def clock_mode(self, mode: str) -> None:
        self._clock_mode.publish(String(data=mode))

    def diagnostics(self, stamp: TimeMsg, healthy: bool, text: str, stats: dict, rejected: int) -> None:
        status = DiagnosticStatus(name='sim_node: controller link', hardware_id='coman_sim', message=text,
                                  level=DiagnosticStatus.OK if healthy else DiagnosticStatus.WARN)
        status.values = [KeyValue(key=k, value=f'{v:.6g}') for k, v in stats.items()]
        status.values.append(KeyValue(key='rejected_commands', value=str(rejected)))
        self._diag.publish(DiagnosticArray(header=Header(stamp=stamp), status=[status]))
