"""The sim's clock policy and small pure helpers of the node (no ROS): pacing, publication schedule, throttle,
camera message fields, link health, hand-command check, texts of the reset and the watchdog hold."""
from __future__ import annotations

import math

import numpy as np
import pytest

from coman_valve_ros.simulation.camera import CameraParams, camera_info_fields, image_fields, intrinsics
from coman_valve_ros.simulation.link_stats import link_health
from coman_valve_ros.simulation.pacing import MAX_LAG, PacedClock, Schedule, Throttle
from coman_valve_ros.simulation.softhand import hand_command_problem
from coman_valve_ros.simulation.valve import ValveParams
from coman_valve_ros.simulation.watchdog import CommandWatchdog
from coman_valve_ros.simulation.world import ResetOptions


def test_paced_clock_tracks_the_real_time_factor_and_restarts_when_behind():
    clock = PacedClock(wall=10.0, sim=2.0)
    assert clock.target(1.0, 10.1, 2.0, 0.002) == (pytest.approx(2.1), False)
    assert clock.target(2.0, 10.1, 2.0, 0.002) == (pytest.approx(2.2), False)
    assert clock.target(0.0, 10.1, 2.0, 0.002) == (math.inf, False)        # as fast as possible
    target, behind = clock.target(1.0, 10.0 + MAX_LAG + 0.1, 2.0, 0.002)
    assert behind and target == pytest.approx(2.002)
    assert (clock.wall_anchor, clock.sim_anchor) == (10.0 + MAX_LAG + 0.1, 2.0)   # paced from now on


def test_schedule_publishes_each_stream_at_its_rate():
    due = Schedule.of_rates({'clock': 0.0, 'imu': 250.0, 'cam': 10.0})
    ticks = [k * 0.002 for k in range(1, 501)]          # 1 s of 500 Hz ticks
    counts = {name: sum(due.due(name, t) for t in ticks) for name in ('clock', 'imu', 'cam')}
    assert counts == {'clock': 500, 'imu': 250, 'cam': 10}
    assert due.reached('cam', 1.1) and due.reached('cam', 1.1)               # looking does not take the slot
    assert due.next['cam'] == pytest.approx(1.002)
    due.set_period('cam', 0.01, 0.9)
    assert due.next['cam'] == pytest.approx(0.91)                             # a faster rate comes sooner
    due.set_period('cam', 1.0, 0.9)
    assert due.next['cam'] == pytest.approx(0.91) and due.period['cam'] == 1.0   # a slower one after it
    due.restart(3.0)
    assert all(due.due(name, 3.0) for name in ('clock', 'imu', 'cam'))


def test_throttle():
    throttle = Throttle()
    assert throttle.ready('a', 1.0, 0.0) and not throttle.ready('a', 1.0, 0.5) and throttle.ready('b', 1.0, 0.5)
    assert throttle.ready('a', 1.0, 1.0)


def test_camera_message_fields():
    k = intrinsics(CameraParams(width=32, height=24))
    rgb = np.zeros((24, 32, 3), np.uint8)
    depth = np.full((24, 32), 1.5, np.float32)
    color, z = image_fields(rgb, depth, k)
    assert (color['encoding'], color['step'], len(color['data'])) == ('rgb8', 96, 32 * 24 * 3)
    assert (z['encoding'], z['step'], z['is_bigendian']) == ('32FC1', 128, 0)
    assert np.frombuffer(z['data'], '<f4')[0] == 1.5
    info = camera_info_fields(k)
    assert info['k'][0] == k.fx and info['p'][6] == k.cy and info['d'] == [0.0] * 5 and len(info['r']) == 9


def test_link_health():
    assert link_health({'ticks_per_s': 500.0, 'fraction_answered': 1.0}) == (True, '500 ticks/s, 100% answered')
    assert link_health({'ticks_per_s': 500.0, 'fraction_answered': 0.5})[0] is False
    assert link_health({'ticks_per_s': 0.0, 'fraction_answered': 0.0})[0] is True      # nothing published


def test_hand_command_problem():
    assert hand_command_problem(0.0, 1.0, 0.0) == ''
    assert 'closures (1.5, 0.0)' in hand_command_problem(1.5, 0.0, 0.0)
    assert hand_command_problem(0.5, math.nan, 0.0) and hand_command_problem(0.5, 0.5, math.inf)


def test_texts():
    assert ResetOptions(robot_start=(1.0, 0.0, 0.0), valve=None, seed=3).describe() == \
        'no valve, robot at (1.0, 0.0, 0.0), seed 3'
    valve = ValveParams(position=(1.23456, 0.0, 0.85), radius=0.2)
    assert ResetOptions(valve=valve).describe().startswith('valve r=0.200 m (red) at (1.235, 0.0, 0.85)')
    assert ValveParams().dynamics_text() == 'valve friction 2 Nm, spring 0 Nm/rad, damping 0.05 Nm s/rad'
    wd = CommandWatchdog()
    wd.command_accepted(0.0)
    assert wd.check(1.0)
    assert wd.hold_description(14).startswith('WATCHDOG tripped at sim time 1.000 s: no joint impedance command')
    assert 'on 14 commanded joints' in wd.hold_description(14)
