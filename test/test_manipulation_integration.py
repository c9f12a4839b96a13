"""End to end in one process: sim_node (lockstep) + impedance_planner_node + manipulation_node turn the valve.

The robot is placed in front of the valve with ResetWorld. The VALVE DATA IS PUBLISHED BY THIS TEST from the
simulator's ground truth, transformed into the torso frame (perception is tested elsewhere; here it would only
cost time). The acceptance measure is the ground-truth valve angle, which no robot node reads.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.parameter import Parameter

from coman_valve_ros.testing.manipulation_rig import SIM_TIME_BUDGET, Rig


def test_turns_valve_90_deg_rejects_wrong_commands_and_stop_halts_rotate(ros):
    rig = Rig(ros)
    assert rig.state.state == 'disabled' and not rig.state.enabled
    st = rig.command('reach')
    assert not st.last_command_accepted and 'start' in st.reason
    rig.switch('start')
    assert rig.state.state == 'idle'
    st = rig.command('reach')
    assert not st.last_command_accepted and 'valve data' in st.reason
    rig.publish_valve_from_ground_truth()
    ros.wait_until(lambda: rig.state.valve_data_valid, 10.0, 'valve data accepted')
    st = rig.command('rotate')
    assert not st.last_command_accepted and "not allowed in state 'idle'" in st.reason

    a0 = rig.angle()
    assert rig.state.grasp_poses == []                       # none planned yet
    rig.run('reach', 'reached', angle=math.pi / 2)
    # The planned grasp points (markers_node draws them) lie on the rim: left, then right.
    v = rig.state.valve
    c = np.array([v.center.position.x, v.center.position.y, v.center.position.z])
    pts = [np.array([p.position.x, p.position.y, p.position.z]) for p in rig.state.grasp_poses]
    assert len(pts) == 2 and pts[0][1] > pts[1][1]
    assert all(abs(np.linalg.norm(p - c) - v.radius) < 0.01 for p in pts)
    st = rig.command('release')
    assert not st.last_command_accepted and 'release' in st.reason
    rig.run('grasp', 'grasped')
    # In contact: valve data is ignored (the state keeps the estimate the grasp started with).
    rig.publish_valve_from_ground_truth()
    rig.run('rotate', 'rotated', angle=math.pi / 2)
    rig.run('release', 'released')
    rig.run('disengage', 'disengaged')
    turned = math.degrees(rig.angle() - a0)
    print(f'valve turned {turned:.1f} deg (commanded 90)')
    assert abs(turned - 90.0) <= 5.0, turned
    assert rig.state.cycles == 1
    assert rig.state.angle_turned == pytest.approx(math.pi / 2)

    # Fig. 6: the next cycle starts with a new reach; stop during its rotate halts the valve. This one turns
    # back (-90 deg): with the spokes now at 180/300/60 deg, grasp points 30 deg past 3/9 o'clock stay clear
    # of them, and the arc is the first one's mirror image (reachable).
    rig.manip.set_parameters([Parameter('arc_centering', value=1.0 / 3.0)])
    rig.publish_valve_from_ground_truth()
    ros.wait_until(lambda: rig.state.valve_data_valid, 5.0, 'valve data')
    rig.run('reach', 'reached', angle=-math.pi / 2)
    rig.run('grasp', 'grasped')
    st = rig.command('rotate', -math.pi / 2)
    assert st.last_command_accepted, st.reason
    ros.wait_until(lambda: rig.state.rotate_progress < -math.radians(20.0), SIM_TIME_BUDGET, 'rotate under way')
    rig.switch('stop')
    assert rig.state.state == 'disabled' and rig.state.last_command_accepted
    a_stop = rig.angle()

    def sim_t() -> float:
        stamp = rig.gt[-1].header.stamp
        return stamp.sec + stamp.nanosec * 1e-9

    t_stop = sim_t()
    # "Halts": the compliant hold brakes the wheel within a second and then it stays at rest.
    # (The braking overshoot varies with the tick at which the stop lands: 2.6-3.4 deg measured.)
    ros.wait_until(lambda: sim_t() >= t_stop + 1.0, 60.0, '1 s of sim after stop')
    a_braked = rig.angle()
    ros.wait_until(lambda: sim_t() >= t_stop + 2.0, 60.0, '2 s of sim after stop')
    print(f'after stop the valve moved {math.degrees(rig.angle() - a_stop):.2f} deg '
          f'({math.degrees(rig.angle() - a_braked):.3f} deg after the first 1 s); it had turned '
          f'{math.degrees(a_stop - a0) - 90.0:.1f} deg of the -90')
    assert abs(math.degrees(rig.angle() - a_braked)) < 0.3, 'valve kept turning after stop'
    assert abs(math.degrees(rig.angle() - a_stop)) < 5.0, 'stop did not brake the valve'
    turned_back = 90.0 - math.degrees(rig.angle() - a0)         # of the -90 deg Rotate the stop cut short [deg]
    assert turned_back < 80.0, f'the stop did not cut the -90 deg Rotate short ({turned_back:.1f} deg turned back)'
    st = rig.command('rotate')
    assert not st.last_command_accepted and 'disabled' in st.reason
