"""Dead reckoning of the valve (pure): the last estimate captured standing still, carried over by odometry."""
from __future__ import annotations

import numpy as np
import pytest

from coman_valve_ros.walking.approach import ValveObservation
from coman_valve_ros.walking.dead_reckoning import DeadReckoningConfig, ValveDeadReckoning
from coman_valve_ros.walking.se2 import Pose2D
from test_walking_placement import T_BT, facing_valve


def test_the_carried_valve_is_where_the_walk_put_it():
    """Captured at odometry pose A, the robot then walks D: the republished valve is the captured one seen from
    the moved torso, computed here the other way round (the valve in the old base, then in the moved one)."""
    valve = facing_valve([0.6, 0.1, 0.4], yaw=0.2)
    at_capture, walked = Pose2D(1.0, -0.5, 0.3), Pose2D(0.2, 0.05, -0.1)
    dead = ValveDeadReckoning()
    assert not dead.start()                                   # nothing captured yet
    dead.observed_standing(ValveObservation(3.0, valve, T_BT), at_capture, 'the source message')
    assert dead.source.message == 'the source message' and not dead.carrying
    assert dead.due(3.5, False, 2.0, at_capture, lambda: T_BT) is None    # not carrying before start()
    assert dead.start() and dead.carrying
    seen = dead.due(10.0, False, 2.0, at_capture @ walked, lambda: T_BT)
    expected = np.linalg.inv(T_BT) @ np.linalg.inv(walked.as_matrix()) @ T_BT @ valve.matrix()
    assert seen == pytest.approx(expected, abs=1e-12)
    standing_still = dead.due(20.0, False, 2.0, at_capture, lambda: T_BT)
    assert standing_still == pytest.approx(valve.matrix(), abs=1e-12)


def test_rate_walking_a_fresh_estimate_and_forget():
    dead = ValveDeadReckoning()
    dead.observed_standing(ValveObservation(0.0, facing_valve([0.6, 0.0, 0.4], 0.0), T_BT), Pose2D(), None)
    dead.start()
    rate = DeadReckoningConfig().rate
    assert dead.due(1.0, False, rate, Pose2D(), lambda: T_BT) is not None
    assert dead.due(1.0 + 0.9 / rate, False, rate, Pose2D(), lambda: T_BT) is None          # not due yet
    assert dead.due(1.0 + 1.0 / rate, False, rate, Pose2D(), lambda: T_BT) is not None
    assert dead.due(5.0, True, rate, Pose2D(), lambda: T_BT) is None and not dead.carrying   # walking ends it
    assert dead.due(9.0, False, rate, Pose2D(), lambda: T_BT) is None
    assert dead.start() and dead.carrying                     # the source is kept: a new approach may use it
    dead.observed_standing(ValveObservation(9.0, facing_valve([0.5, 0.0, 0.4], 0.0), T_BT), Pose2D(), None)
    assert not dead.carrying                                  # a fresh perception estimate supersedes it
    dead.forget()
    assert dead.source is None and not dead.start()

