"""impedance_planner_node's outputs serialized from templates (transport/cdr.py), like the sim's 1 kHz streams.

JointImpedanceCommand goes out once per joint_states; ImpedanceState (3 x 2 x 36 doubles) as a typed message
cost ~300 us to build and convert, a spike every ``state_rate`` period. Templates are built once (per phase,
mapping and hand frames for the state) and their numbers patched per message.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from coman_valve_ros import names
from coman_valve_ros.core.impedance import ImpedanceCycle
from coman_valve_ros.core.kinematics import ARMS
from coman_valve_ros.manipulation.impedance_loop import ARM_JOINTS, JointCommand
from coman_valve_ros.transport import cdr


class CommandEncoder:
    """Serialized ``coman_valve_msgs/JointImpedanceCommand`` for the 14 arm joints of :data:`ARM_JOINTS`."""

    def __init__(self) -> None:
        joints = list(ARM_JOINTS)
        fields = ('position', 'velocity', 'stiffness', 'damping', 'effort')
        self._full = cdr.Encoder(cdr.JOINT_IMPEDANCE_COMMAND, '', dict.fromkeys(fields, len(joints)), name=joints)
        self._keep = cdr.Encoder(cdr.JOINT_IMPEDANCE_COMMAND, '', dict.fromkeys(fields, 0), name=joints)
        self._zeros = np.zeros(len(joints))

    def command(self, cmd: JointCommand, sec: int, nanosec: int) -> bytes:
        """``cmd`` (q_d [rad], qd_d [rad/s], K [Nm/rad], D [Nm s/rad]; no feed-forward effort), stamped
        (sec [s], nanosec [ns])."""
        return self._full.encode(sec, nanosec, position=cmd.q_d, velocity=cmd.qd_d, stiffness=cmd.K, damping=cmd.D,
                                 effort=self._zeros)

    def keepalive(self, sec: int, nanosec: int) -> bytes:
        """Arm joint names with empty arrays: "keep position, stiffness, damping" (the simulator's own hold), a
        valid answer that advances lockstep without commanding anything."""
        return self._keep.encode(sec, nanosec)


class ImpedanceStateEncoder:
    """Serialized ``coman_valve_msgs/ImpedanceState`` of one planning cycle."""

    def __init__(self) -> None:
        self._arm_names = {a: list(names.ARM_JOINTS[a]) for a in ARMS}
        self._templates: dict[tuple[str, ...], cdr.Encoder] = {}

    def _template(self, cyc: ImpedanceCycle) -> cdr.Encoder:
        key = (cyc.phase, cyc.mapping, *cyc.frames)
        enc = self._templates.get(key)
        if enc is None:
            text: dict[str, Any] = {'phase': cyc.phase, 'mapping': cyc.mapping}
            lengths = {}
            for k, arm in enumerate(ARMS):
                text[f'{arm}.frame_id'], text[f'{arm}.joint_names'] = cyc.frames[k], self._arm_names[arm]
                lengths[f'{arm}.joint_stiffness'] = lengths[f'{arm}.joint_damping'] = 7
            enc = self._templates[key] = cdr.Encoder(cdr.IMPEDANCE_STATE, '', lengths, **text)
        return enc

    def encode(self, cmd: JointCommand, sec: int, nanosec: int) -> bytes:
        """The state of the cycle that planned ``cmd`` (its ``cycle`` must be set), stamped (sec [s], nanosec [ns])."""
        cyc: ImpedanceCycle = cmd.cycle  # type: ignore[assignment]
        numbers: dict[str, Any] = {'e_x': float(cyc.e_x), 'k_x_d': float(cyc.k_x), 'adapting': bool(cyc.adapting)}
        for k, arm in enumerate(ARMS):
            numbers[f'{arm}.desired_stiffness'] = cyc.K_desired[k]       # 6x6, written row-major
            numbers[f'{arm}.realized_stiffness'] = cyc.K_realized[k]
            numbers[f'{arm}.desired_damping'] = cyc.D_desired[k]
            numbers[f'{arm}.joint_stiffness'] = cmd.K[7 * k:7 * k + 7]
            numbers[f'{arm}.joint_damping'] = cmd.D[7 * k:7 * k + 7]
            numbers[f'{arm}.tracking_error_x'] = abs(float(cyc.x_error[k]))
            numbers[f'{arm}.stiffness_fit_error'] = float(cyc.fit_error[k])
        return self._template(cyc).encode(sec, nanosec, **numbers)
