"""What the mission runner watches only to report: the ground-truth valve angle, the impedance state and the wrist
forces while a Rotate runs. Nothing drives the mission from these."""
from __future__ import annotations

from typing import Any

from coman_valve_ros import names
from coman_valve_ros.interfaces import ArmPhase


class Observer:
    """Subscriptions the runner uses to report (wrenches, impedance state, ground truth). Sim time comes from
    the node's own clock (``use_sim_time``: its TimeSource already takes /clock; a second /clock subscription
    would cost another callback per tick)."""

    def __init__(self, node: Any) -> None:
        from geometry_msgs.msg import WrenchStamped

        from coman_valve_msgs.msg import ImpedanceState, ValveGroundTruth

        self._clock = node.get_clock()
        self.valve_angle: float | None = None
        self.phase = ''
        self.k_x_d: list[float] = []
        self.peak_y = {'left': 0.0, 'right': 0.0}
        self.peak_z = {'left': 0.0, 'right': 0.0}
        self.rotating = False
        # Ground truth: reporting only (how far the valve really turned).
        node.create_subscription(ValveGroundTruth, names.GROUND_TRUTH_VALVE, self._on_valve_truth, 10)
        node.create_subscription(ImpedanceState, names.IMPEDANCE_STATE, self._on_impedance, 10)
        self._node, self._wrench_type = node, WrenchStamped
        self._wrench_subs: list[Any] = []

    @property
    def sim_time(self) -> float:
        """[s] the latest /clock (0 before the first)."""
        return self._clock.now().nanoseconds * 1e-9

    def _on_valve_truth(self, msg: Any) -> None:
        self.valve_angle = msg.angle if msg.present else None

    def _on_impedance(self, msg: Any) -> None:
        self.phase = msg.phase
        self.rotating = msg.phase == ArmPhase.ROTATE
        if self.rotating:
            self.k_x_d.append(msg.k_x_d)
        self._listen_to_wrenches(self.rotating)

    def _listen_to_wrenches(self, on: bool) -> None:
        """The wrist wrenches (two streams at the control rate) are taken only while a Rotate runs, the only
        time their peaks are reported: the rest of the mission they would cost the loop's publisher a delivery
        per tick each."""
        if on and not self._wrench_subs:
            self._wrench_subs = [self._node.create_subscription(
                self._wrench_type, names.WRIST_WRENCH[arm], lambda msg, arm=arm: self._on_wrench(arm, msg), 10)
                for arm in ('left', 'right')]
        elif not on and self._wrench_subs:
            for sub in self._wrench_subs:
                self._node.destroy_subscription(sub)
            self._wrench_subs = []

    def _on_wrench(self, arm: str, msg: Any) -> None:
        # The F/T frames are aligned with the hand frames (sim/README.md), so y/z are the constrained axes.
        if self.rotating:
            self.peak_y[arm] = max(self.peak_y[arm], abs(msg.wrench.force.y))
            self.peak_z[arm] = max(self.peak_z[arm], abs(msg.wrench.force.z))
