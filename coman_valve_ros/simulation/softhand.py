"""Pisa/IIT SoftHand emulation: one synergy input, elastic fingers, and a bounded grasp constraint.

Synergy: the commanded closure c in [0, 1] drives the motor state sigma through a first-order lag
(time constant ``time_constant``) with a rate limit. Each finger joint is pulled toward
q_open + sigma (q_closed - q_open) by an elastic torque (spring + damper) saturated at the grip torque
(grip force [N] x finger lever [m]): fingers stop on contact and press with bounded torque, which is
how the adaptive synergy molds around the rim.

Grasp emulation (the SoftHand's molding grasp is not simulated by contacts alone): a PyBullet
JOINT_POINT2POINT constraint hand <-> valve wheel, created ONLY when all of these hold
  * sigma >= grasp_threshold (the hand is closed),
  * the rim tube's centre line passes within ``capture_distance`` of the palm centre (hand frame origin),
  * that rim point lies between the fingers (|y_hand| <= finger gap half-width, |z_hand| <= finger reach),
  * the rim tangent is roughly along the hand x axis (|t . x_hand| >= ``min_alignment``).
The constraint attaches the two bodies at the rim point as it is at creation (no snap), its force is
bounded by the grip force (PyBullet maxForce, per constraint row), it transmits forces but no torques
(the hand may roll about the tube, like a real power grasp with slip), and it is removed when sigma
drops below ``release_threshold`` or when the attachment points drift apart by more than
``break_distance`` (the grasp slipped). While it exists, finger-rim contacts are disabled (the constraint
is the molded grasp; the palm still collides).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.rotations import quaternion_to_matrix
from .valve import nearest_rim_point

# Finger joint suffixes in the URDF (prefix L/R) and their open/closed angles [rad].
FINGER_JOINT_SUFFIXES = ('FingerMainProx', 'FingerMainDist', 'FingerThumbProx', 'FingerThumbDist')
Q_OPEN = np.array([-0.45, 0.0, -0.45, 0.0])
Q_CLOSED = np.array([1.45, 1.5, 1.45, 1.5])
FINGER_GAP_HALF = 0.024      # [m] |y| of a tube between the open finger bases (knuckles at +-0.03)
FINGER_REACH = 0.035         # [m] |z| window around the palm centre covered by the closed fingers


@dataclass
class HandParams:
    time_constant: float = 0.15        # [s] synergy first-order lag
    max_rate: float = 3.0              # [1/s] synergy rate limit
    default_grip_force: float = 40.0   # [N]
    max_grip_force: float = 100.0      # [N] requests above are clamped
    finger_lever: float = 0.02         # [m] grip force -> finger joint torque bound
    elastic_span: float = 0.5          # [rad] finger deflection at which the grip torque bound is reached
    finger_damping: float = 0.02       # [Nm s/rad]
    grasp_threshold: float = 0.6       # sigma to create the grasp
    release_threshold: float = 0.4     # sigma to remove it (hysteresis)
    capture_distance: float = 0.02     # [m]
    break_distance: float = 0.04       # [m]
    min_alignment: float = 0.7         # |cos| between rim tangent and hand x


def hand_command_problem(left: float, right: float, max_grip_force: float) -> str:
    """'' or why a SoftHandCommand is refused: closures [0..1] outside [0, 1] or not finite, a grip force bound
    [N] not finite."""
    closures = (left, right)
    if not all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in closures) or not math.isfinite(max_grip_force):
        return f'closures {closures} must be in [0, 1] and max_grip_force finite ({max_grip_force})'
    return ''


class SoftHand:
    """One hand. ``pb`` is the pybullet module, ``cid`` the physics client."""

    def __init__(self, pb, cid: int, robot: int, side: str, hand_link: int, finger_joints: list[int],
                 params: HandParams) -> None:
        self.pb, self.cid, self.robot, self.side = pb, cid, robot, side
        self.hand_link = hand_link
        self.finger_joints = finger_joints
        self.finger_links = finger_joints          # PyBullet: link index == index of its parent joint
        self._valve_body = -1
        self.params = params
        self.sigma = 0.0
        self.sigma_rate = 0.0
        self.command = 0.0
        self.grip_force = params.default_grip_force
        self.constraint: int | None = None
        self._attach: tuple[np.ndarray, np.ndarray] | None = None   # local points (hand COM, wheel COM)

    def set_command(self, closure: float, max_force: float) -> None:
        """Closure set-point in [0, 1]; ``max_force`` [N] <= 0 keeps the default."""
        self.command = float(min(max(closure, 0.0), 1.0))
        f = self.params.default_grip_force if max_force <= 0.0 else float(max_force)
        self.grip_force = min(f, self.params.max_grip_force)
        if self.constraint is not None:
            self.pb.changeConstraint(self.constraint, maxForce=self.grip_force, physicsClientId=self.cid)

    def update(self, dt: float) -> None:
        """Advance the synergy motor by ``dt`` [s] and drive the fingers."""
        p = self.params
        rate = (self.command - self.sigma) / p.time_constant
        rate = max(-p.max_rate, min(p.max_rate, rate))
        self.sigma = min(1.0, max(0.0, self.sigma + rate * dt))
        self.sigma_rate = rate

    def finger_targets(self) -> np.ndarray:
        """Finger joint targets [rad] for the current synergy state."""
        return Q_OPEN + self.sigma * (Q_CLOSED - Q_OPEN)

    def finger_torque(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Elastic coupling synergy -> fingers [Nm]: tau = k (q_t - q) - d qd, |tau| <= grip torque.

        k reaches the bound at ``elastic_span`` rad of deflection, so a finger blocked by the rim
        presses with at most grip_force x finger_lever."""
        p = self.params
        tau_max = self.grip_force * p.finger_lever
        k = tau_max / p.elastic_span
        tau = k * (self.finger_targets() - q) - p.finger_damping * qd
        return np.minimum(np.maximum(tau, -tau_max), tau_max)

    def reset_fingers(self, pb_reset) -> None:
        """Put the finger joints at their targets (``pb_reset(joint_index, q)``)."""
        for j, q in zip(self.finger_joints, self.finger_targets()):
            pb_reset(j, float(q))

    # -- grasp emulation ----------------------------------------------------------------------
    def hand_pose(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(link origin, link rotation, COM position, COM rotation) of the hand in world."""
        ls = self.pb.getLinkState(self.robot, self.hand_link, computeForwardKinematics=True,
                                  physicsClientId=self.cid)
        return (np.array(ls[4]), quaternion_to_matrix(*ls[5]), np.array(ls[0]), quaternion_to_matrix(*ls[1]))

    def check_grasp(self, valve) -> str | None:
        """Create/remove the grasp constraint; returns a log line when something changed."""
        p = self.params
        if self.constraint is not None:
            if valve is None:
                self._remove()
                return f'{self.side} grasp removed: valve gone'
            if self.sigma < p.release_threshold:
                self._remove()
                return f'{self.side} hand released the rim (synergy {self.sigma:.2f})'
            _, _, hc, hr = self.hand_pose()
            wc, wr = valve.wheel_com_pose()
            gap = float(np.linalg.norm((hc + hr @ self._attach[0]) - (wc + wr @ self._attach[1])))
            if gap > p.break_distance:
                self._remove()
                return f'{self.side} grasp slipped: attachment points {gap * 100:.1f} cm apart'
            return None
        if valve is None or self.sigma < p.grasp_threshold:
            return None
        o, r, hc, hr = self.hand_pose()
        p_hub = valve.rotation.T @ (o - valve.position)
        c_hub, t_hub, dist = nearest_rim_point(p_hub, valve.params.radius)
        if dist > p.capture_distance:
            return None
        c_w = valve.position + valve.rotation @ c_hub
        t_w = valve.rotation @ t_hub
        c_hand = r.T @ (c_w - o)
        if abs(c_hand[1]) > FINGER_GAP_HALF or abs(c_hand[2]) > FINGER_REACH:
            return None
        if abs(float(t_w @ r[:, 0])) < p.min_alignment:
            return None
        wc, wr = valve.wheel_com_pose()
        local_hand = hr.T @ (c_w - hc)
        local_wheel = wr.T @ (c_w - wc)
        self.constraint = self.pb.createConstraint(
            self.robot, self.hand_link, valve.body, 0, self.pb.JOINT_POINT2POINT, [0, 0, 0],
            local_hand.tolist(), local_wheel.tolist(), physicsClientId=self.cid)
        self.pb.changeConstraint(self.constraint, maxForce=self.grip_force, physicsClientId=self.cid)
        self._attach = (local_hand, local_wheel)
        self._valve_body = valve.body
        self._finger_collisions(False)
        return (f'{self.side} hand grasped the rim (tube {dist * 1000:.1f} mm from the palm centre, '
                f'max force {self.grip_force:.0f} N)')

    def _finger_collisions(self, enable: bool) -> None:
        # While the constraint emulates the molded grasp, finger-rim contacts are off: otherwise the
        # closed fingers would squeeze the tube against the constraint and show up as large internal
        # forces at the wrist F/T sensor. Open hands (no constraint) collide with the valve normally.
        for link in self.finger_links:
            self.pb.setCollisionFilterPair(self.robot, self._valve_body, link, 0, int(enable),
                                           physicsClientId=self.cid)

    def _remove(self) -> None:
        if self.constraint is not None:
            try:
                self.pb.removeConstraint(self.constraint, physicsClientId=self.cid)
                self._finger_collisions(True)
            except Exception:  # noqa: BLE001 - world was already reset
                pass
        self.constraint = None
        self._attach = None

    def forget(self) -> None:
        """Drop the constraint handle without touching PyBullet (after resetSimulation)."""
        self.constraint = None
        self._attach = None

    @property
    def grasped(self) -> bool:
        return self.constraint is not None

    def finger_closure(self, q_fingers: np.ndarray) -> float:
        """Measured closure of the fingers [0..1] (mean over the 4 joints)."""
        return float(np.clip(np.mean((q_fingers - Q_OPEN) / (Q_CLOSED - Q_OPEN)), 0.0, 1.0))


__all__ = ['SoftHand', 'HandParams', 'FINGER_JOINT_SUFFIXES', 'Q_OPEN', 'Q_CLOSED']
