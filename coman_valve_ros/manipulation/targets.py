"""manipulation_node's outgoing messages (pure, no rclpy): ArmTargets as bytes, one CDR template per phase
(transport/cdr.py) patched per tick, and the fields of ManipulationState.

The compliant hold streams one constant set-point: its hand poses (forward kinematics) and its message are
built once per set-point, and each tick only re-stamps the bytes.
"""
from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from coman_valve_ros import names
from coman_valve_ros.core.rotations import matrix_to_quaternion
from coman_valve_ros.interfaces import ArmPhase
from coman_valve_ros.manipulation.state_machine import Answer, State, ValveTurnStateMachine
from coman_valve_ros.transport import cdr

#: the header stamp (int32 sec, uint32 nanosec) right after the 4-byte CDR encapsulation header
_STAMP = struct.Struct('<iI')
_STAMP_OFFSET = 4


def pose7(T: np.ndarray) -> list[float]:
    """A 4x4 homogeneous matrix [m] as geometry_msgs/Pose's 7 numbers (position, orientation x y z w)."""
    return [*T[:3, 3].tolist(), *matrix_to_quaternion(T[:3, :3])]


class ArmTargetsWriter:
    """Serialized ArmTargets (torso frame) for the arm joints ``joint_names``; ``hand_poses(q) -> (left, right)``
    (4x4, torso) is the forward kinematics of a hold set-point ``q`` [14] [rad]."""

    def __init__(self, joint_names: Sequence[str],
                 hand_poses: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]) -> None:
        self._names = list(joint_names)
        self._hand_poses = hand_poses
        self._encoders: dict[ArmPhase, cdr.Encoder] = {}
        self._hold: tuple[np.ndarray, bytearray] | None = None    # (set-point, its message)

    def _encoder(self, phase: ArmPhase) -> cdr.Encoder:
        enc = self._encoders.get(phase)
        if enc is None:
            n = len(self._names)
            enc = self._encoders[phase] = cdr.Encoder(cdr.ARM_TARGETS, names.FRAME_TORSO,
                                                      {'position': n, 'velocity': n}, phase=phase.value,
                                                      joint_names=self._names)
        return enc

    def motion(self, phase: ArmPhase, sec: int, nanosec: int, q_d: np.ndarray, qd_d: np.ndarray,
               left: np.ndarray, right: np.ndarray, reset: bool) -> bytes:
        """A motion's set-point: joints ``q_d`` [rad] / ``qd_d`` [rad/s], hand poses ``left``/``right`` (4x4),
        ``reset`` = ArmTargets.reset_stiffness_adaptation, stamped (``sec``, ``nanosec``)."""
        return self._encoder(phase).encode(sec, nanosec, position=q_d, velocity=qd_d, left_hand=pose7(left),
                                           right_hand=pose7(right), reset_stiffness_adaptation=bool(reset))

    def hold(self, sec: int, nanosec: int, q: np.ndarray) -> bytes:
        """The compliant hold at ``q`` [14] [rad] (zero velocity), stamped (``sec``, ``nanosec``). The message is
        built again only for another set-point object (a hold set-point is replaced, never changed in place)."""
        if self._hold is None or self._hold[0] is not q:
            left, right = self._hand_poses(q)
            self._hold = (q, bytearray(self.motion(ArmPhase.HOLD, 0, 0, q, np.zeros_like(q), left, right, False)))
        buf = self._hold[1]
        _STAMP.pack_into(buf, _STAMP_OFFSET, sec, nanosec)
        return bytes(buf)


def fill_state(msg: Any, sm: ValveTurnStateMachine, last: Answer, last_id: int, received: int,
               turned_measured: float, valve_valid: bool, valve_msg: Any,
               grasp: dict[str, tuple[np.ndarray, np.ndarray]] | None = None) -> None:
    """Fill a ManipulationState ``msg`` (all but its stamp): the state machine, the last answer (and its
    ``last_id`` command_id), the ``received`` command count, the measured turn [rad], the valve data and the
    planned ``grasp`` (arm -> (position [3] [m], rotation [3, 3]) in torso; None: none planned)."""
    msg.state, msg.enabled = sm.state.value, sm.enabled
    msg.last_command, msg.last_command_accepted = last.command, last.accepted
    msg.reason = last.reason or (sm.fault_reason if sm.state == State.FAULT else '')
    msg.last_command_id, msg.commands_received = last_id, received
    msg.rotate_angle = float(sm.rotate_angle)
    msg.angle_turned = float(sm.angle_turned + (sm.rotate_progress if sm.state == State.ROTATING else 0.0))
    msg.angle_turned_measured = float(turned_measured)
    msg.rotate_progress, msg.cycles = float(sm.rotate_progress), int(sm.cycles)
    msg.valve_data_valid, msg.valve = valve_valid, valve_msg
    pose_type = type(msg.valve.center)     # geometry_msgs/Pose, without importing ROS here
    msg.grasp_poses = [] if grasp is None else [_pose(pose_type(), *grasp[arm]) for arm in ('left', 'right')]


def _pose(pose: Any, p: np.ndarray, R: np.ndarray) -> Any:
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in p)
    q = pose.orientation
    q.x, q.y, q.z, q.w = matrix_to_quaternion(R)
    return pose
