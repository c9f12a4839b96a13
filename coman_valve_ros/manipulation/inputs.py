"""What manipulation_node reads from its inputs (pure, no rclpy): the arm and SoftHands in a joint_states, the
valve in a ValveData, and the control instants on the joint_states timeline.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from coman_valve_ros import names
from coman_valve_ros.core.errors import all_finite
from coman_valve_ros.manipulation.motion import MotionPlanner, ValveEstimate, valve_estimate


class ArmJointReader:
    """The measured arm ``q`` [14] [rad] (``joint_names`` order) and each SoftHand's ``grip`` [N] (its synergy
    joint effort; NaN when none is reported) from joint_states messages. The name map is built once per name
    order (a sender keeps one)."""

    def __init__(self, joint_names: Sequence[str]) -> None:
        self.joint_names = tuple(joint_names)
        self.q: np.ndarray | None = None             # last finite measurement [rad]
        self.grip = {'left': math.nan, 'right': math.nan}
        self._names: tuple[str, ...] = ()            # the joint_states name order of the maps below
        self._index: np.ndarray | None = None        # arm joints' positions in it (None: one is missing)
        self._synergy: dict[str, int] = {}           # SoftHand synergy joints' positions in it

    def read(self, joint_names: Sequence[str], position: np.ndarray, effort: np.ndarray) -> tuple[bool, str]:
        """Take one message's names, positions [rad] and efforts. Returns (read, problem): not read = dropped
        (``problem`` says why); read with a problem: the arm joints were not finite, the arm keeps its last good
        value (the grips and the stamp still count)."""
        if len(position) != len(joint_names):
            return False, f'joint_states dropped: {len(joint_names)} names but {len(position)} positions'
        if joint_names != self._names:
            self._names = tuple(joint_names)
            pos_of = {n: i for i, n in enumerate(self._names)}
            self._index = (np.array([pos_of[n] for n in self.joint_names], dtype=np.intp)
                           if all(n in pos_of for n in self.joint_names) else None)
            self._synergy = {side: pos_of[jn] for side, jn in names.HAND_SYNERGY_JOINTS.items() if jn in pos_of}
        if self._index is None:
            return False, f'joint_states dropped: an arm joint is missing (has {list(joint_names)})'
        has_effort = len(effort) == len(position)
        for side, i in self._synergy.items():
            self.grip[side] = float(effort[i]) if has_effort else math.nan
        q = position[self._index]
        if not all_finite(q):
            return True, 'non-finite arm joint_states: the measured arm keeps its last good value'
        self.q = q
        return True, ''

def valve_from_data(msg: Any, max_radius: float) -> tuple[ValveEstimate | None, str]:
    """The valve of a ValveData ``msg`` (torso frame), or (None, why it is not usable): another frame, not
    confirmed yet, invalid, or a radius above ``max_radius`` [m]."""
    if msg.header.frame_id not in ('', names.FRAME_TORSO):
        return None, f"frame {msg.header.frame_id!r} is not '{names.FRAME_TORSO}'"
    if not msg.confirmed:
        return None, 'estimate not confirmed yet'
    p, o = msg.center.position, msg.center.orientation
    try:
        valve = valve_estimate(np.array([p.x, p.y, p.z]), np.array([o.x, o.y, o.z, o.w]), float(msg.radius),
                               list(msg.spoke_angles))
    except ValueError as exc:
        return None, str(exc)
    if valve.radius > max_radius:
        return None, f'radius {valve.radius:.3f} m larger than max_valve_radius'
    return valve, ''


class ControlClock:
    """The control time of manipulation_node: the stamp ``t`` [s] of the latest joint_states (``stamp`` as (sec,
    nanosec), received at ``wall`` [s monotonic]), and the control instants every ``period`` [s] on that
    timeline: a sample whose stamp reaches the next one ticks. After a gap (robot paused, node late) the grid
    restarts at that stamp instead of firing a burst of catch-up ticks."""

    def __init__(self, period: float, pause: float) -> None:
        self.period = float(period)
        self.pause = float(pause)                   # a gap longer than this [s] pauses a running motion
        self.t: float | None = None
        self.stamp: tuple[int, int] | None = None
        self.wall = 0.0
        self._next = -math.inf                      # the next control instant [s]

    def advance(self, sec: int, nanosec: int, wall: float, running: bool) -> tuple[bool, float]:
        """Take a sample stamped (``sec``, ``nanosec``), received at ``wall`` [s monotonic], on the same timeline.
        Returns (whether it ticks, the time [s] a ``running`` motion's clock skips).

        A gap longer than ``pause`` is a pause of this node (it was planning, or starved) while the robot ran
        on: nothing moved the set-point meanwhile (the impedance planner held the last one), so the motion
        resumes where it was instead of leaping ahead by the gap. Shorter gaps are samples a busy node skipped
        (only the newest is kept): the motion keeps sim time."""
        t = sec + nanosec * 1e-9
        skip = 0.0
        if running and self.t is not None and t - self.t > self.pause:
            skip = t - self.t - self.period
        self.t, self.stamp, self.wall = t, (sec, nanosec), wall
        if t + 1e-6 < self._next:
            return False, skip
        nxt = self._next + self.period
        self._next = nxt if nxt > t + 1e-6 else t + self.period
        return True, skip

    def restart(self) -> None:
        """The next sample ticks whatever its stamp (after a time jump)."""
        self._next = -math.inf


class WristWrenches:
    """The latest finite wrist F/T wrench of each arm, in its sensor frame: ``sample[arm]`` [6] (force [N],
    moment [Nm])."""

    def __init__(self) -> None:
        self.sample: dict[str, np.ndarray] = {}

    def take(self, arm: str, force: Any, torque: Any) -> None:
        """A geometry_msgs/Wrench's ``force`` and ``torque`` of ``arm``; a non-finite one is dropped."""
        w = np.array([force.x, force.y, force.z, torque.x, torque.y, torque.z], dtype=float)
        if all_finite(w):
            self.sample[arm] = w

    def in_hands(self, planner: MotionPlanner, q_meas: np.ndarray | None) -> np.ndarray | None:
        """Both wrenches in the hand frames [2, 6] (0 = left) at the measured arm ``q_meas`` [14] [rad], None
        until the arm and both wrenches are measured."""
        if q_meas is None or len(self.sample) < 2:
            return None
        return planner.hand_wrenches(q_meas, self.sample)
