"""Dead reckoning of the valve pose after an approach that finished on odometry.

Close up the valve is below the camera's view, so perception confirms nothing at the stance. The last confirmed
estimate received while the robot stood still (where the odometry at reception is the odometry at capture) is
then carried over by the leg odometry into the current torso frame and republished, for manipulation_node,
until the robot walks again or perception confirms the valve itself.

Pure (no rclpy): ``walking_node`` feeds it the estimates, the odometry and the torso pose, and publishes the
valve poses it returns.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from collections.abc import Callable
from typing import Any

import numpy as np

from coman_valve_ros.walking.approach import ValveObservation
from coman_valve_ros.walking.se2 import Pose2D


@dataclass(frozen=True)
class DeadReckoningConfig:
    """rate [Hz]: how often the carried estimate is republished; confidence_factor [-]: its confidence relative
    to the estimate it was carried from (it is an older, indirect measurement)."""

    rate: float = 2.0
    confidence_factor: float = 0.8


@dataclass(frozen=True)
class StandingEstimate:
    """A confirmed valve estimate received while the robot stood still.

    observation: the valve in torso and the torso in base at capture; odom: the odometry then [m, m, rad];
    message: the estimate as received (its radius, confidence, spokes, ... go into the republished one).
    """

    observation: ValveObservation
    odom: Pose2D
    message: Any


class ValveDeadReckoning:
    """The source estimate, the valve pose carried in the odometry frame, and when to republish it."""

    def __init__(self) -> None:
        self.source: StandingEstimate | None = None
        self.valve_in_odom: np.ndarray | None = None    # (4, 4) while carrying, else None
        self._last_sent = -math.inf                     # [s]

    @property
    def carrying(self) -> bool:
        return self.valve_in_odom is not None

    def observed_standing(self, observation: ValveObservation, odom: Pose2D, message: Any) -> None:
        """A confirmed estimate received standing still: the source of a later dead reckoning. A fresh perception
        estimate supersedes the carried one."""
        self.source = StandingEstimate(observation, odom, message)
        self.valve_in_odom = None

    def start(self) -> bool:
        """Carry the source over from now on (the approach finished on odometry); False when there is none."""
        if self.source is None:
            return False
        observation = self.source.observation
        self.valve_in_odom = self.source.odom.as_matrix() @ observation.T_base_torso @ observation.valve_torso.matrix()
        self._last_sent = -math.inf
        return True

    def forget(self) -> None:
        """Drop the source and the carried pose (they belong to an old timeline)."""
        self.source = None
        self.valve_in_odom = None
        self._last_sent = -math.inf

    def due(self, now: float, walking: bool, rate: float, odom: Pose2D,
            torso_in_base: Callable[[], np.ndarray]) -> np.ndarray | None:
        """The carried valve pose in the current torso frame (4, 4) when one is due at ``rate`` [Hz] at ``now``
        [s], else None. ``odom``: the odometry now [m, m, rad]; ``torso_in_base()``: the torso pose in base
        (4, 4), asked only when an estimate is due; walking ends the carrying (the robot leaves the stance)."""
        if self.valve_in_odom is None or self.source is None:
            return None
        if walking:
            self.valve_in_odom = None
            return None
        if now - self._last_sent < 1.0 / rate:
            return None
        self._last_sent = now
        T_odom_torso = odom.as_matrix() @ torso_in_base()
        return np.linalg.solve(T_odom_torso, self.valve_in_odom)
