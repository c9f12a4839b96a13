"""sim_node + perception_node in one process (sim in lockstep): the valve is reported in ``torso`` within
tolerance for several ResetWorld poses and at the manipulation stance (close range, rim cut by the image
border), and not at all when it is removed or behind the robot, or when only a short arc is in view.

The true valve pose comes from the in-process simulator object (ground truth: tests only).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.parameter import Parameter

from coman_valve_msgs.msg import ValveData
from coman_valve_msgs.srv import ResetWorld
from coman_valve_ros import names
from coman_valve_ros.nodes.perception_node import PerceptionNode
from coman_valve_ros.nodes.sim_node import SimNode
from coman_valve_ros.perception.geometry import quaternion_to_rotation, rotation_to_quaternion
from coman_valve_ros.simulation.world import valve_position_ahead_of_torso

FACING = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])   # hub z toward the robot (-x)


def yawed_facing(yaw_deg: float, tilt_deg: float = 0.0) -> np.ndarray:
    """Quaternion (x, y, z, w) of a valve facing the robot, turned about the vertical and tilted."""
    y, t = math.radians(yaw_deg), math.radians(tilt_deg)
    rz = np.array([[math.cos(y), -math.sin(y), 0.0], [math.sin(y), math.cos(y), 0.0], [0.0, 0.0, 1.0]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(t), -math.sin(t)], [0.0, math.sin(t), math.cos(t)]])
    return rotation_to_quaternion(rz @ FACING @ rx)


# (x, y) [m] in world (robot at the origin facing +x), quaternion or None (= face the robot), centre
# height [m], rim radius [m]
POSES = [
    ((1.0, 0.0), None, 0.85, 0.15),
    ((1.4, 0.25), None, 0.70, 0.22),
    ((0.9, -0.15), yawed_facing(20.0, -15.0), 0.95, 0.10),
    ((1.7, -0.1), yawed_facing(-25.0, 20.0), 0.60, 0.25),
]


def stamp_s(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


@pytest.fixture
def graph(ros):
    sim = ros.add(SimNode(context=ros.context, parameter_overrides=[
        Parameter('clock_mode', value='lockstep'), Parameter('camera_enabled', value=True),
        Parameter('camera_rate', value=10.0)]))
    perception = ros.add(PerceptionNode(context=ros.context))
    client = ros.make_node('reset_client').create_client(ResetWorld, names.SIM_RESET)
    valve_data = ros.collect(ValveData, names.VALVE_DATA)
    return sim, perception, client, valve_data


def reset(ros, sim, client, **fields) -> float:
    """ResetWorld with ``fields``; returns the sim time [s] right after it, plus half a physics step: the
    last frame of the old world can carry exactly that time, and the float sum world.time (1.0199999...)
    then compares below its stamp (1.02): the old valve 'after' the reset (seen 2 in 8 runs)."""
    req = ResetWorld.Request()
    req.valve_pose.orientation.w = 1.0
    req.spring_stiffness = req.viscous_damping = req.friction_torque = -1.0
    for key, value in fields.items():
        if key == 'xy':
            req.valve_pose.position.x, req.valve_pose.position.y = value
        elif key == 'quat':
            o = req.valve_pose.orientation
            o.x, o.y, o.z, o.w = (float(v) for v in value)
        else:
            setattr(req, key, value)
    res = ros.call_service(client, req, 10.0)
    assert res.success, res.message
    return sim.world.time + 0.5e-3


def test_valve_found_within_tolerance_for_reset_poses(ros, graph):
    sim, perception, client, got = graph
    for i, (xy, quat, height, radius) in enumerate(POSES):
        kw = {'xy': xy, 'stand_height': height, 'valve_radius': radius, 'seed': i + 1}
        if quat is not None:
            kw['quat'] = quat
        t0 = reset(ros, sim, client, **kw)
        ros.wait_until(lambda t0=t0: any(m.confirmed and stamp_s(m) > t0 for m in got), 30.0,
                       f'confirmed valve for pose {i}')
        msg = [m for m in got if m.confirmed and stamp_s(m) > t0][-1]
        # Truth in torso, from the simulator (tests only).
        p_t, r_t = sim.world.link_pose(names.FRAME_TORSO)
        c_true = r_t.T @ (np.asarray(sim.world.valve.position) - p_t)
        ax_true = r_t.T @ np.asarray(sim.world.valve.rotation)[:, 2]
        p = msg.center.position
        o = msg.center.orientation
        ax = quaternion_to_rotation([o.x, o.y, o.z, o.w])[:, 2]
        assert msg.header.frame_id == names.FRAME_TORSO
        assert np.linalg.norm(np.array([p.x, p.y, p.z]) - c_true) < 0.01, (i, p, c_true)
        assert math.degrees(math.acos(min(1.0, float(ax @ ax_true)))) < 3.0, (i, ax, ax_true)
        assert abs(msg.radius - radius) < 0.005
        assert msg.confidence > 0.5 and msg.inlier_count > 0
        # Spokes: the sim draws 3 at 90 + 120 k deg in the wheel frame, turned by the valve angle.
        r_v = np.asarray(sim.world.valve.rotation)
        truth = [r_t.T @ r_v @ np.array([math.cos(a), math.sin(a), 0.0])
                 for a in (math.pi / 2 + sim.world.valve.angle + 2 * math.pi * k / 3 for k in range(3))]
        r_m = quaternion_to_rotation([o.x, o.y, o.z, o.w])
        seen = [r_m @ np.array([math.cos(a), math.sin(a), 0.0]) for a in msg.spoke_angles]
        assert len(seen) == 3, (i, list(msg.spoke_angles))
        for d in truth:
            assert min(math.degrees(math.acos(min(1.0, float(d @ s)))) for s in seen) < 3.0, (i, msg.spoke_angles)


@pytest.mark.parametrize('case', ['removed', 'behind'])
def test_no_valve_reported_when_removed_or_behind(ros, graph, case):
    sim, perception, client, got = graph
    # First a valve in view, confirmed: the "none" afterwards must come from the reset, not from silence.
    t0 = reset(ros, sim, client, seed=3)
    ros.wait_until(lambda: any(m.confirmed and stamp_s(m) > t0 for m in got), 30.0, 'valve in view first')
    if case == 'removed':
        t1 = reset(ros, sim, client, remove_valve=True, seed=4)
    else:   # 1 m behind the robot, facing it
        t1 = reset(ros, sim, client, xy=(-1.0, 0.0), stand_height=0.85, seed=4)
        assert sim.world.valve is not None
    ros.wait_until(lambda: sum(stamp_s(m) > t1 for m in got) >= 6, 30.0, '6 frames after the reset')
    after = [m for m in got if stamp_s(m) > t1]
    # The old track may linger unconfirmed at low confidence for max_missed_frames (3), then nothing.
    assert not any(m.confirmed for m in after)
    assert all(m.confidence <= 0.5 for m in after)
    assert all(m.confidence == 0.0 and m.radius == 0.0 for m in after[4:])
    assert perception.last_detection.reason == 'no_red_pixels'


def test_valve_confirmed_at_the_manipulation_stance_and_short_arc_never(ros, graph):
    """Default parameters. Hub 0.30 m ahead of the torso at 0.90 m: a partial view (the bottom of the rim
    is below the image), confirmed within tolerance with a confidence below a full view's. At 0.69 m
    (torso height) the rim centre line is below the image: never confirmed, and the node says why."""
    sim, perception, client, got = graph
    hub = valve_position_ahead_of_torso((0.0, 0.0, 0.0), 0.30, 0.90)
    t0 = reset(ros, sim, client, xy=(float(hub[0]), float(hub[1])), stand_height=0.90, valve_radius=0.15, seed=5)
    ros.wait_until(lambda: any(m.confirmed and stamp_s(m) > t0 for m in got), 30.0, 'confirmed valve at the stance')
    msg = [m for m in got if m.confirmed and stamp_s(m) > t0][-1]
    p_t, r_t = sim.world.link_pose(names.FRAME_TORSO)
    c_true = r_t.T @ (np.asarray(sim.world.valve.position) - p_t)
    ax_true = r_t.T @ np.asarray(sim.world.valve.rotation)[:, 2]
    p, o = msg.center.position, msg.center.orientation
    ax = quaternion_to_rotation([o.x, o.y, o.z, o.w])[:, 2]
    assert msg.header.frame_id == names.FRAME_TORSO
    assert np.linalg.norm(np.array([p.x, p.y, p.z]) - c_true) < 0.005, (p, c_true)
    assert math.degrees(math.acos(min(1.0, float(ax @ ax_true)))) < 2.0
    assert abs(msg.radius - 0.15) < 0.003
    assert perception.last_detection.estimate.partial_view
    assert 0.3 < msg.confidence < 0.8            # partial view: quality x coverage (a full view is ~0.9)
    hub = valve_position_ahead_of_torso((0.0, 0.0, 0.0), 0.30, 0.69)
    t1 = reset(ros, sim, client, xy=(float(hub[0]), float(hub[1])), stand_height=0.69, valve_radius=0.15, seed=6)
    ros.wait_until(lambda: sum(stamp_s(m) > t1 for m in got) >= 5, 30.0, '5 frames after the reset')
    after = [m for m in got if stamp_s(m) > t1]
    assert not any(m.confirmed for m in after)
    assert perception.last_detection.reason == 'low_angular_coverage', perception.last_detection.detail
