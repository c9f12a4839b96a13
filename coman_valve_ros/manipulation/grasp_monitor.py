"""Grasp supervision of valveTurnModule (pure, no rclpy): contact before the rim, the grip check, re-grasps.

During a Grasp's approach the wrist forces (hand frames) are compared with those at the approach start: a change
above ``approach_contact_force`` along hand y or z for :data:`CONTACT_TICKS` control ticks in a row means the
fingers hit something before the rim (a spoke). At the end of a Grasp both SoftHands must report a grip (the
synergy joint effort, 0 N when a hand closed on air). Either failure re-grasps further along the rim, at most
``max_regrasps`` times; then the Grasp fails with the reason. manipulation_node feeds the measurements and plans
the re-grasp this module asks for.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from coman_valve_ros.manipulation.motion import MotionConfig, MotionPlanner, PhaseMotion

#: control ticks in a row above the contact force before an approach counts as blocked (one noisy sample is not)
CONTACT_TICKS = 3
ARM_ORDER = ('left', 'right')


@dataclass(frozen=True)
class Contact:
    """An obstacle felt in the approach: the ``arm`` ('left' | 'right') whose wrench changed most, that change
    ``delta`` [6] in its hand frame (force [N], moment about the hand origin [Nm]), and ``reason`` in words."""

    arm: str
    delta: np.ndarray
    reason: str


@dataclass(frozen=True)
class Regrasp:
    """What a failed grasp leads to. ``attempt``: the re-grasp number (1 = the first); ``what``: ``'grasp
    approach blocked'`` or ``'grasp not holding'``; ``blocked``: the measured reason; ``contact``: the obstacle
    felt (None: the closed hands hold nothing); ``refused``: '' to re-grasp, else why the Grasp fails."""

    attempt: int
    what: str
    blocked: str
    contact: Contact | None
    refused: str = ''

    def unplannable(self, detail: str) -> str:
        """The reason the Grasp fails when no re-grasp can be planned (``detail``: the planner's error)."""
        return f'{self.what} ({self.blocked}); no reachable re-grasp: {detail}'

    def log_line(self, grasp_shift: float, direction: float, spokes: Sequence[float]) -> str:
        """The warning for a planned re-grasp: its new ``grasp_shift`` [rad], the obstacle side ``direction``
        (+1 / -1 / 0 about the valve axis) and the spokes remembered [rad]."""
        dw = self.contact.delta if self.contact is not None else np.zeros(6)
        felt = ', '.join(f'{math.degrees(a):.0f}' for a in spokes)
        return (f'{self.what} ({self.blocked}): re-grasp {self.attempt}, grasp shift '
                f'{math.degrees(grasp_shift):+.0f} deg (obstacle side {direction:+.0f}; dF_z {dw[2]:.1f} N, '
                f'dM_y {dw[4]:.2f} Nm; spokes felt at [{felt}] deg)')


class GraspMonitor:
    """Supervises one Grasp at a time (see the module docstring).

    ``config``: the :class:`MotionConfig` whose ``approach_contact_force`` [N] and ``max_regrasps`` apply;
    ``min_grip_force`` [N]: the grip both hands must report at the end of a Grasp (<= 0: no check). Both may be
    replaced at any time (the node keeps them equal to its parameters).
    """

    def __init__(self, config: MotionConfig, min_grip_force: float) -> None:
        self.config = config
        self.min_grip_force = float(min_grip_force)
        self.regrasps = 0                               # re-grasps of the current Grasp
        self._base: np.ndarray | None = None            # [2, 6] hand-frame wrenches at the approach start
        self._ticks = 0                                 # ticks in a row above the contact force
        self._contact: Contact | None = None            # the last obstacle felt

    def start(self) -> None:
        """A new Grasp (or any other motion): no re-grasp yet, the contact check restarts."""
        self.regrasps = 0
        self._contact = None
        self.reset_contact()

    def reset_contact(self) -> None:
        """The contact check restarts from the next sample (outside the approach, or a new approach)."""
        self._base, self._ticks = None, 0

    def approach_blocked(self, wrenches: np.ndarray | None) -> str:
        """One control tick in the approach with the hand-frame wrenches ``wrenches`` [2, 6] (0 = left; None
        while not both are measured): '' or why the approach is blocked (a force change above
        ``approach_contact_force`` along hand y or z for :data:`CONTACT_TICKS` ticks)."""
        if wrenches is None:
            return ''
        if self._base is None:
            self._base = wrenches
            return ''
        delta = wrenches - self._base
        d = np.abs(delta)[:, 1:3]
        if d.max() > self.config.approach_contact_force:
            self._ticks += 1
        else:
            self._ticks = 0
        if self._ticks < CONTACT_TICKS:
            return ''
        k, j = np.unravel_index(int(np.argmax(d)), d.shape)
        arm = ARM_ORDER[k]
        self._contact = Contact(arm, delta[k], f"{d[k, j]:.1f} N along {arm} hand {'yz'[j]} before the rim")
        return self._contact.reason

    def not_holding(self, grip: Mapping[str, float]) -> str:
        """At the end of a Grasp: '' when both SoftHands report a grip ``grip`` [N] (synergy effort) of at least
        ``min_grip_force``, else why not. NaN (no effort reported) counts as no grip."""
        need = self.min_grip_force
        if need <= 0.0:
            return ''
        weak = [f'{side} {grip[side]:.1f} N' for side in ARM_ORDER if not grip[side] >= need]
        return f"grip below {need:.1f} N ({', '.join(weak)}): the rim is not in the hand" if weak else ''

    def next_regrasp(self, blocked: str, felt: bool) -> Regrasp:
        """The grasp failed for ``blocked``: ``felt`` = the approach felt an obstacle (:meth:`approach_blocked`
        said so), else the closed hands hold nothing. Counts the re-grasp and says whether to make it."""
        contact = self._contact if felt else None
        self.reset_contact()
        self.regrasps += 1
        what = 'grasp approach blocked' if felt else 'grasp not holding'
        refused = ''
        if self.regrasps > self.config.max_regrasps:
            refused = f'{what} ({blocked}) after {self.regrasps - 1} re-grasps'
        return Regrasp(self.regrasps, what, blocked, contact, refused)


def plan_regrasp(planner: MotionPlanner, regrasp: Regrasp, q_meas: np.ndarray, rotate_angle: float,
                 closure: tuple[float, float]) -> tuple[PhaseMotion, float]:
    """The Grasp motion of ``regrasp`` from the measured arm ``q_meas`` [14] [rad] for a Rotate of
    ``rotate_angle`` [rad], the SoftHands at ``closure`` now, and the obstacle side it moved away from (+1 / -1
    about the valve axis; 0: none felt, or unclear). A felt obstacle is remembered as a spoke and avoided;
    without one the grasp moves against the turn. Raises
    :class:`~coman_valve_ros.manipulation.motion.MotionPlanningError` when no re-grasp is reachable."""
    if regrasp.contact is None:
        return planner.regrasp(q_meas, rotate_angle, regrasp.attempt, closure=closure), 0.0
    arm, dw = regrasp.contact.arm, regrasp.contact.delta
    direction = planner.regrasp_direction(arm, dw)
    return planner.regrasp(q_meas, rotate_angle, regrasp.attempt, direction, arm, dw, closure=closure), direction
