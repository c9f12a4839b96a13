"""Fig. 6 repeated: two consecutive Reach-Grasp-Rotate-Release-Disengage cycles in the SAME direction (+60 deg each).

sim_node (lockstep) + impedance_planner_node + manipulation_node: coman_valve_ros/testing/manipulation_rig.py.
THE VALVE DATA IS GROUND TRUTH PUBLISHED BY THE TEST (see that module); the measure is the ground-truth valve
angle. The default wheel has 3 spokes: each cycle's approach may hit one (tactile re-grasp); the spoke memory
must let every cycle find a clear, reachable grasp. The full 360 deg: test/benchmarks/bench_manipulation_cycles.py.
"""
from __future__ import annotations

import math

from coman_valve_ros.testing.manipulation_rig import Rig

STEP = math.radians(60.0)


def test_two_consecutive_same_direction_cycles_turn_the_valve_120_deg(ros):
    rig = Rig(ros, friction=2.0)
    rig.switch('start')
    a0 = rig.angle()
    turned = []
    for cycle in range(2):
        a_c = rig.angle()
        rig.publish_valve_from_ground_truth()      # test-side ground truth; accepted while not in contact
        ros.wait_until(lambda: rig.state.valve_data_valid, 5.0, 'valve data')
        rig.run('reach', 'reached', angle=STEP)
        rig.run('grasp', 'grasped')
        rig.run('rotate', 'rotated', angle=STEP)
        rig.run('release', 'released')
        rig.run('disengage', 'disengaged')
        turned.append(math.degrees(rig.angle() - a_c))
        print(f'cycle {cycle + 1}: valve turned {turned[-1]:.1f} deg, grasp shift '
              f'{math.degrees(rig.manip._planner.grasp_shift):+.0f} deg, spokes felt at '
              f'{[round(math.degrees(a)) for a in rig.manip._planner.known_spokes()]} deg')
    for t in turned:
        # The compliant hands end a Rotate e_x behind the arc (8-13 mm at 2 Nm, 3-5 deg at r = 0.15 m): the
        # valve turns a little less than commanded, never more.
        assert -8.0 <= t - 60.0 <= 3.0, turned
    assert math.degrees(rig.angle() - a0) >= 2 * (60.0 - 8.0)
    assert rig.state.cycles == 2
    # The module's own measure of the turn (hands on the rim) agrees with the ground truth.
    assert abs(math.degrees(rig.manip._planner.turned_total) - sum(turned)) <= 5.0
