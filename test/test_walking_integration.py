"""sim_node + perception_node + walking_node in one process (sim in lockstep, camera on): approach_valve from
1.5 m away and 20 deg off; the valve ends where the planned stance wants it (2 cm / 3 deg) and the 90 deg arc is
IK-feasible from there. Ground truth (robot and valve poses) is read from the in-process simulator object by
the TEST only; the walking node sees only perception's ValveData, leg odometry and joint states.
"""
from __future__ import annotations

import math
import time

from rclpy.parameter import Parameter

from coman_valve_msgs.srv import ResetWorld
from coman_valve_ros import names
from coman_valve_ros.nodes.perception_node import PerceptionNode
from coman_valve_ros.nodes.sim_node import SimNode
from coman_valve_ros.nodes.walking_node import WalkingNode
from coman_valve_ros.walking.placement import ValveEstimate
from test_walking_node import TORSO_HEIGHT, placement_errors, reset, run_approach, truth_valve_in


def test_approach_valve_with_perception(ros):
    sim = ros.add(SimNode(context=ros.context, parameter_overrides=[
        Parameter('clock_mode', value='lockstep'), Parameter('camera_enabled', value=True),
        Parameter('camera_rate', value=10.0), Parameter('camera_render_ground', value=False)]))
    ros.add(PerceptionNode(context=ros.context))
    walking = ros.add(WalkingNode(context=ros.context))
    helper = ros.make_node('walk_integration_helper')
    client = helper.create_client(ResetWorld, names.SIM_RESET)
    bearing = math.radians(20.0)
    reset(ros, client, valve_xy=(1.5 * math.cos(bearing), 1.5 * math.sin(bearing)),
          stand_height=TORSO_HEIGHT, seed=5)
    from coman_valve_msgs.msg import ValveData
    carried = []   # dead-reckoned estimates (detections 0), see the end of the test
    helper.create_subscription(ValveData, names.VALVE_DATA,
                               lambda m: carried.append(m) if m.confirmed and m.detections == 0 else None, 10)
    # torso -> valve_estimate as walking_node hands it to its /tf publisher. (Read at the publisher: the lockstep sim
    # floods /tf with world -> base many times real time, and a loaded CI machine's reader drops from that flood.)
    valve_tf = {}  # stamp -> TransformStamped
    publish_tf = walking._pub_tf.publish
    def spy_tf(m):
        valve_tf.update({(t.header.stamp.sec, t.header.stamp.nanosec): t for t in m.transforms
                         if t.child_frame_id == names.FRAME_VALVE_ESTIMATE})
        publish_tf(m)
    walking._pub_tf.publish = spy_tf
    started = time.monotonic()
    result, feedback = run_approach(ros, helper, math.pi / 2, timeout_wall=240.0)
    wall = time.monotonic() - started
    pos_err, head_err = placement_errors(sim, walking)
    print(f'approach (perception): {result.message}; steps {result.steps_taken}, iterations '
          f'{result.iterations}, truth error {pos_err * 1000:.1f} mm / {math.degrees(head_err):.2f} deg, '
          f'sim {sim.world.time:.1f} s, wall {wall:.1f} s')
    assert pos_err < 0.02 and abs(head_err) < math.radians(3.0)
    p, R = truth_valve_in(sim, names.FRAME_TORSO)
    check = walking._evaluator.evaluate(ValveEstimate(p, R, sim.world.valve.params.radius), math.pi / 2)
    assert check.feasible, check.reason
    assert result.success, result.message
    # Close up the valve is below the camera's view, so the approach finished on odometry; walking_node then
    # republishes the last confirmed estimate carried over by odometry (detections 0), in the torso frame
    # it stands in now. It must agree with the truth (test-only) to within the odometry + perception error.
    if 'on odometry' in result.message:
        import numpy as np
        ros.wait_until(lambda: len(carried) > 0, 30.0, 'dead-reckoned ValveData')
        msg = carried[-1]
        assert msg.confirmed and msg.header.frame_id == names.FRAME_TORSO
        c = msg.center.position
        err = np.linalg.norm(np.array([c.x, c.y, c.z]) - p)
        print(f'dead-reckoned valve centre error {err * 1000:.1f} mm')
        assert err < 0.01
        assert abs(msg.radius - sim.world.valve.params.radius) < 0.005
        # ... and on /tf, as torso -> valve_estimate with the same stamp and pose (a viewer keeps the valve frame).
        def stamp(m):
            return m.header.stamp.sec, m.header.stamp.nanosec
        ros.wait_until(lambda: any(stamp(m) in valve_tf for m in carried), 10.0, 'a carried estimate on /tf')
        m = next(m for m in carried if stamp(m) in valve_tf)
        tf = valve_tf[stamp(m)]
        assert tf.header.frame_id == names.FRAME_TORSO and tf.transform.translation.x == m.center.position.x
        assert tf.transform.rotation.w == m.center.orientation.w
