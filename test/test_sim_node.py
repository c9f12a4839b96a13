"""sim_node over ROS: lockstep determinism, bad commands, reset, base steps, camera topics."""
from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data

from coman_valve_msgs.msg import BaseStep, BaseStepStatus, JointImpedanceCommand, ValveGroundTruth
from coman_valve_msgs.srv import ResetWorld
from coman_valve_ros import names
from coman_valve_ros.nodes.sim_node import SimNode
from coman_valve_ros.testing.proc_tree import interrupt_then_kill
from geometry_msgs.msg import PoseStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, Imu, JointState


def _sim(ros, camera: bool = False, **params) -> SimNode:
    overrides = [Parameter('clock_mode', value='lockstep'), Parameter('camera_enabled', value=camera)]
    overrides += [Parameter(k, value=v) for k, v in params.items()]
    return ros.add(SimNode(context=ros.context, parameter_overrides=overrides))


def _run_controlled(ros, n_ticks: int) -> np.ndarray:
    """Lockstep with an in-process controller answering every tick; returns the joint trajectory."""
    ctl = ros.make_node('test_controller')
    pub = ctl.create_publisher(JointImpedanceCommand, names.JOINT_IMPEDANCE_CMD, 10)
    traj: list[list[float]] = []

    def on_js(msg: JointState) -> None:
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        traj.append([t, *msg.position, *msg.velocity])
        cmd = JointImpedanceCommand()
        cmd.header.stamp = msg.header.stamp            # answer exactly this tick
        cmd.name = ['LElbj', 'RShSag']
        cmd.position = [-1.0 + 0.4 * math.sin(2 * math.pi * 2.0 * t), -0.3 - 0.3 * math.sin(2 * math.pi * t)]
        cmd.velocity = [0.0, 0.0]
        cmd.stiffness = [120.0, 200.0]
        cmd.damping = [2.0, 3.0]
        cmd.effort = [0.0, 0.0]
        pub.publish(cmd)

    ctl.create_subscription(JointState, names.JOINT_STATES, on_js, 50)
    # The sim starts only when the controller is matched both ways: tick 1 is the first one it answers.
    sim = _sim(ros, lockstep_wait_for_controller=True)
    ros.wait_until(lambda: len(traj) >= n_ticks, 60.0, f'{n_ticks} lockstep ticks')
    # Lockstep really waited for the controller: every tick was answered, none skipped by timeout.
    assert sim.ticks <= len(traj) + 2
    assert traj[0][0] == pytest.approx(0.005)        # the controller saw (and answered) the very first tick
    return np.array(traj[:n_ticks])


def test_lockstep_runs_are_bit_identical(ros):
    a = _run_controlled(ros, 150)
    ros.shutdown()
    from coman_valve_ros.testing.ros_harness import RosHarness
    ros2 = RosHarness.create()
    try:
        b = _run_controlled(ros2, 150)
    finally:
        ros2.shutdown()
    assert a.shape == b.shape
    assert np.array_equal(a, b)
    moved = np.ptp(a[:, 1 + names.ROBOT_JOINTS.index('LElbj')])
    assert moved > 0.05                    # the commands really drove the arm


def test_alone_free_runs_and_publishes_contract(ros):
    sim = _sim(ros)
    js = ros.collect(JointState, names.JOINT_STATES)
    clock = ros.collect(Clock, names.CLOCK)
    gt = ros.collect(ValveGroundTruth, names.GROUND_TRUTH_VALVE)
    imu = ros.collect(Imu, names.IMU)
    ros.wait_for_messages(js, 50, 20.0, 'joint_states')
    ros.wait_for_messages(gt, 1, 10.0, 'valve ground truth')
    ros.wait_for_messages(imu, 2, 10.0, 'imu')
    m = js[-1]
    assert list(m.name) == [*names.ROBOT_JOINTS, 'LSoftHandSynergy', 'RSoftHandSynergy']
    assert len(m.position) == len(m.velocity) == len(m.effort) == 33
    stamps = [s.header.stamp.sec + s.header.stamp.nanosec * 1e-9 for s in js[:20]]
    ticks = np.diff(stamps) / 0.005                     # lockstep: joint_states once per 5 ms tick
    assert np.allclose(ticks, np.round(ticks)) and np.all(ticks >= 1)   # (free-run: slow readers drop some)
    assert clock and clock[-1].clock.sec * 1e9 + clock[-1].clock.nanosec > 0
    assert gt[-1].present and abs(gt[-1].radius - 0.15) < 1e-9
    # the standing robot's IMU (serialized by sim_node from a template): upright, at rest, in the base frame
    i = imu[-1]
    assert i.header.frame_id == names.FRAME_BASE and i.header.stamp.sec * 1e9 + i.header.stamp.nanosec > 0
    assert abs(i.orientation.w) == pytest.approx(1.0) and i.linear_acceleration.z == pytest.approx(9.81, abs=0.01)
    del sim


def test_bad_commands_rejected_last_good_kept(ros):
    # Rejected commands do not feed the controller watchdog (test_sim_watchdog.py): it would soon replace the
    # last good command by its compliant hold; here only the rejection is under test.
    sim = _sim(ros, **{'watchdog.command_timeout': 0.0})
    node = ros.make_node('bad_cmd_sender')
    pub = node.create_publisher(JointImpedanceCommand, names.JOINT_IMPEDANCE_CMD, 10)
    ros.wait_until(lambda: sim.sub_cmd.get_publisher_count() > 0, 5.0, 'matched')

    def send(names_, pos, k):
        c = JointImpedanceCommand()
        c.header.stamp.sec = 10_000          # far in the future: answers no tick (lockstep waits; still applied)
        c.name, c.position, c.stiffness = names_, pos, k
        pub.publish(c)

    send(['LElbj'], [-0.7], [150.0])
    ros.wait_until(lambda: abs(sim.world.controller.q_d[sim.world.controller.index['LElbj']] + 0.7) < 1e-12,
                   5.0, 'good command applied')
    good = sim.world.controller.q_d.copy()
    send(['LElbj'], [float('nan')], [150.0])
    send(['LElbow'], [-0.2], [150.0])
    send(['LElbj', 'RElbj'], [-0.2], [150.0, 150.0])
    ros.wait_until(lambda: sim.rejected_commands >= 3, 5.0, '3 rejections')
    np.testing.assert_array_equal(sim.world.controller.q_d, good)


def test_reset_places_valve_and_robot_and_base_step_walks(ros):
    sim = _sim(ros)
    node = ros.make_node('reset_client')
    cli = node.create_client(ResetWorld, names.SIM_RESET)
    req = ResetWorld.Request()
    req.robot_start.x, req.robot_start.y, req.robot_start.theta = 1.0, 2.0, 0.5
    req.valve_pose.position.x, req.valve_pose.position.y = 1.0 + 0.6 * math.cos(0.5), 2.0 + 0.6 * math.sin(0.5)
    req.stand_height = 0.8
    req.valve_radius = 0.12
    req.friction_torque = 1.0
    req.spring_stiffness = req.viscous_damping = -1.0
    res = ros.call_service(cli, req, 10.0)
    assert res.success, res.message
    v = sim.world.valve
    assert abs(v.params.radius - 0.12) < 1e-12 and abs(v.position[2] - 0.8) < 1e-12
    assert abs(v.params.friction_torque - 1.0) < 1e-12
    np.testing.assert_allclose(v.rotation[:2, 2], [-math.cos(0.5), -math.sin(0.5)], atol=1e-9)  # faces robot
    bad = ResetWorld.Request()
    bad.valve_radius = 0.5
    assert not ros.call_service(cli, bad, 10.0).success
    # Non-finite fields are refused by name (a NaN used to fail the "given?" test and become the default), and
    # the world is left as it was.
    for field_name, value in (('friction_torque', math.nan), ('valve_radius', math.nan), ('stand_height', math.inf)):
        bad = ResetWorld.Request()
        setattr(bad, field_name, value)
        res = ros.call_service(cli, bad, 10.0)
        assert not res.success and 'not finite' in res.message and field_name in res.message, res.message
    for field_name in ('robot_start', 'valve_pose'):      # finite but absurd: refused by name
        bad = ResetWorld.Request()
        bad.valve_pose.orientation.w = 1.0
        (bad.robot_start if field_name == 'robot_start' else bad.valve_pose.position).x = 1e9
        res = ros.call_service(cli, bad, 10.0)
        assert not res.success and f'{field_name}' in res.message and 'outside' in res.message, res.message
    for field_name, value in (('valve_radius', -0.5), ('valve_radius', -1e9), ('stand_height', -0.7)):
        bad = ResetWorld.Request()          # negative: no radius or height at all, not "the default"
        setattr(bad, field_name, value)
        res = ros.call_service(cli, bad, 10.0)
        assert not res.success and 'negative' in res.message and field_name in res.message, res.message
    bad = ResetWorld.Request()
    bad.valve_pose.position.x = math.nan
    bad.valve_pose.orientation.w = 1.0
    res = ros.call_service(cli, bad, 10.0)
    assert not res.success and 'valve_pose.position.x' in res.message, res.message
    for field_name, value in (('scene', 'garden'), ('valve_material', 'chrome')):   # unknown choices, by name
        bad = ResetWorld.Request()
        setattr(bad, field_name, value)
        res = ros.call_service(cli, bad, 10.0)
        assert not res.success and field_name in res.message, res.message
    assert sim.world.valve is v and abs(v.params.radius - 0.12) < 1e-12
    scene = ResetWorld.Request(scene='cluttered_wall', valve_material='grey', clutter_seed=4)
    scene.spring_stiffness = scene.viscous_damping = scene.friction_torque = -1.0
    res = ros.call_service(cli, scene, 10.0)
    assert res.success and 'cluttered_wall' in res.message and 'grey' in res.message, res.message
    assert len(sim.world.scene_bodies) >= 8 and sim.world.valve.params.mount == 'wall'
    assert ros.call_service(cli, req, 10.0).success          # back to the valve on its post
    assert sim.world.scene_bodies == [] and sim.world.valve.params.mount == 'post'
    v = sim.world.valve

    status = ros.collect(BaseStepStatus, names.BASE_STEP_STATUS)
    base = ros.collect(PoseStamped, names.GROUND_TRUTH_BASE)
    pub = node.create_publisher(BaseStep, names.BASE_STEP, 10)
    ros.wait_until(lambda: pub.get_subscription_count() > 0, 5.0, 'sim subscribed to steps')
    step = BaseStep()
    step.step_id, step.forward, step.lateral, step.rotate, step.duration = 7, 0.2, 0.05, 0.1, 1.0
    pub.publish(step)
    ros.wait_until(lambda: any(s.status == BaseStepStatus.DONE for s in status), 30.0, 'step DONE')
    codes = [s.status for s in status if s.step_id == 7]
    assert codes[0] == BaseStepStatus.ACCEPTED and BaseStepStatus.EXECUTING in codes
    done = [s for s in status if s.status == BaseStepStatus.DONE][0]
    assert (done.forward_done, done.lateral_done, done.rotate_done) == pytest.approx((0.2, 0.05, 0.1))
    ros.wait_until(lambda: base and base[-1].header.stamp.sec * 1e9 + base[-1].header.stamp.nanosec
                   > done.header.stamp.sec * 1e9 + done.header.stamp.nanosec, 10.0, 'base pose after step')
    p = base[-1].pose.position
    c, s = math.cos(0.5), math.sin(0.5)
    assert (p.x, p.y) == pytest.approx((1.0 + c * 0.2 - s * 0.05, 2.0 + s * 0.2 + c * 0.05), abs=1e-6)
    too_big = BaseStep()
    too_big.step_id, too_big.forward = 8, 3.0
    pub.publish(too_big)
    ros.wait_until(lambda: any(s.step_id == 8 for s in status), 10.0, 'step 8 answered')
    assert [s.status for s in status if s.step_id == 8] == [BaseStepStatus.REJECTED]


def test_the_first_command_ramps_and_after_a_reset_old_commands_are_ignored(ros):
    """A command stamped for the world before a ResetWorld (queued, or from a controller still on that world)
    is not applied to the fresh robot; the first command after the reset starts with the resume ramp from the
    fresh posture instead of snapping to its set-point."""
    sim = _sim(ros, clock_mode='paced', **{'watchdog.command_timeout': 0.0, 'watchdog.resume_ramp': 0.5})
    node = ros.make_node('reset_cmd_sender')
    pub = node.create_publisher(JointImpedanceCommand, names.JOINT_IMPEDANCE_CMD, 10)
    cli = node.create_client(ResetWorld, names.SIM_RESET)
    ros.wait_until(lambda: sim.sub_cmd.get_publisher_count() > 0 and sim.ticks > 5, 10.0, 'matched, ticking')
    ctrl = sim.world.controller
    i = ctrl.index['LElbj']

    def send(stamp_ns: int, q: float) -> None:
        c = JointImpedanceCommand()
        c.header.stamp.sec, c.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        c.name, c.position, c.stiffness = ['LElbj'], [q], [150.0]
        pub.publish(c)

    before = int(round(sim.world.time * 1e9))
    initial = ctrl.q_d[i]
    send(before, -1.2)
    ros.wait_until(lambda: abs(ctrl.q_d[i] + 1.2) < 1e-12, 5.0, 'command applied before the reset')
    # the very first command soft-starts too (a sim restarted under running controllers gets their old
    # set-points first)
    assert ctrl._resume_from is not None and ctrl._resume_from[i] == pytest.approx(initial)
    res = ros.call_service(cli, ResetWorld.Request(), 10.0)
    assert res.success, res.message
    ctrl = sim.world.controller                         # the fresh robot's
    fresh = ctrl.q_d[i]
    assert abs(fresh + 1.2) > 0.1                       # the fresh robot holds its initial posture
    send(before, -1.2)                                  # an answer to a tick of the old world
    ros.spin_for(0.2)
    assert ctrl.q_d[i] == fresh and ctrl.resume_step() is None
    ros.wait_until(lambda: sim.intake.last_tick_ns > sim.intake.reset_ns, 10.0, 'a tick after the reset')
    send(sim.intake.last_tick_ns, -1.0)
    ros.wait_until(lambda: ctrl.q_d[i] == -1.0, 5.0, 'first command after the reset applied')
    assert ctrl._resume_steps == int(round(0.5 * sim.physics_hz))
    q_from = ctrl._resume_from[i] if ctrl._resume_from is not None else None
    assert q_from is not None and q_from == pytest.approx(fresh)
    # the next commands are plain: the ramp in progress goes on (no second one starts from the new command)
    ros.wait_until(lambda: ctrl._resume_done > 10, 5.0, 'the ramp advancing')
    done = ctrl._resume_done
    send(sim.intake.last_tick_ns, -0.9)
    ros.wait_until(lambda: ctrl.q_d[i] == -0.9, 5.0, 'second command applied')
    assert ctrl._resume_done >= done and not sim.intake.ramp_next_command
    ros.wait_until(lambda: ctrl._resume_from is None, 10.0, 'the ramp finished')


def test_camera_topics_share_stamp_and_intrinsics(ros):
    _sim(ros, camera=True)
    rgb = ros.collect(Image, names.CAMERA_COLOR, qos_profile_sensor_data)
    depth = ros.collect(Image, names.CAMERA_DEPTH, qos_profile_sensor_data)
    info = ros.collect(CameraInfo, names.CAMERA_INFO, qos_profile_sensor_data)
    ros.wait_until(lambda: rgb and depth and info and {m.header.stamp.nanosec for m in rgb}
                   & {m.header.stamp.nanosec for m in depth} & {m.header.stamp.nanosec for m in info},
                   30.0, 'a camera triple with one stamp')
    m = rgb[-1]
    assert m.encoding == 'rgb8' and m.width == 320 and m.height == 240 and len(m.data) == 320 * 240 * 3
    d = depth[-1]
    assert d.encoding == '32FC1' and len(d.data) == 320 * 240 * 4
    k = info[-1]
    assert k.k[0] == pytest.approx(120.0 / math.tan(math.radians(22.5))) and k.k[2] == 160.0
    arr = np.frombuffer(bytes(d.data), dtype='<f4')
    assert np.isfinite(arr).mean() > 0.3


def test_lockstep_timeout_advances_without_answers(ros):
    # (watchdog off: a matched controller that never answers would trip it, and a tripped sim free-runs)
    sim = _sim(ros, lockstep_timeout=0.05, **{'watchdog.command_timeout': 0.0})
    silent = ros.make_node('silent_controller')
    pub = silent.create_publisher(JointImpedanceCommand, names.JOINT_IMPEDANCE_CMD, 10)   # matched, never answers
    ros.wait_until(lambda: sim.sub_cmd.get_publisher_count() > 0, 5.0, 'matched')
    t0 = sim.ticks
    ros.spin_for(0.6)
    n = sim.ticks - t0
    assert 3 <= n <= 20, n          # ~one tick per 50 ms timeout, not free-running (hundreds)
    # A command stamped ahead of sim time (a wall-clock stamp) answers no tick: it must not unblock lockstep.
    future = JointImpedanceCommand(name=['LElbj'])
    future.header.stamp.sec = 1_700_000_000
    pub.publish(future)
    t0 = sim.ticks
    ros.spin_for(0.6)
    n = sim.ticks - t0
    assert 3 <= n <= 20, n


@pytest.mark.parametrize('factor, slowest', [(1.0, 0.2), (0.25, 0.8)])
def test_paced_mode_tracks_wall_time(ros, factor, slowest):
    """Paced: sim time runs at ``real_time_factor`` x wall time, never faster. At 1.0 a loaded machine may not
    keep up (lower bound 0.2 x); at 0.25 the sim needs a quarter of real time, so it must stay within 80 % of
    the factor: a pacing slower than asked (e.g. 4x) fails there."""
    import time
    sim = ros.add(SimNode(context=ros.context, parameter_overrides=[
        Parameter('clock_mode', value='paced'), Parameter('real_time_factor', value=factor),
        Parameter('camera_enabled', value=False)]))
    ros.spin_for(0.2)
    s0, w0 = sim.world.time, time.monotonic()
    ros.spin_for(2.0)
    sim_dt, wall_dt = sim.world.time - s0, time.monotonic() - w0
    assert slowest * factor * wall_dt < sim_dt <= 1.05 * factor * wall_dt + 0.01, (sim_dt, wall_dt)


def test_clock_mode_switch_at_run_time_restarts_the_pacing(ros):
    import time
    w0 = time.monotonic()
    sim = _sim(ros)                # lockstep and no controller matched: as fast as it can, ahead of wall time
    ros.wait_until(lambda: sim.world.time > time.monotonic() - w0 + 2.0, 60.0, 'lockstep 2 s ahead of wall time')
    assert sim.set_parameters([Parameter('clock_mode', value='paced')])[0].successful
    s0 = sim.world.time
    ros.spin_for(0.5)
    # Paced at real_time_factor 1 from the switch on (an anchor from the start froze it until wall time caught up)
    assert sim.world.time - s0 > 0.1, (s0, sim.world.time)


def test_clock_mode_is_latched_for_controllers_and_follows_the_parameter(ros):
    """/coman/sim/clock_mode tells a controller whether each tick waits for its answer; a late joiner gets it."""
    from std_msgs.msg import String
    from coman_valve_ros.nodes.qos import LATCHED
    sim = _sim(ros)
    ros.spin_for(0.2)
    modes = ros.collect(String, names.SIM_CLOCK_MODE, LATCHED)       # joins after the first publication
    ros.wait_until(lambda: modes, 10.0, 'latched clock mode')
    assert modes[-1].data == 'lockstep'
    assert sim.set_parameters([Parameter('clock_mode', value='paced')])[0].successful
    ros.wait_until(lambda: modes[-1].data == 'paced', 10.0, 'clock mode after the switch')


def test_hands_command_and_valve_dynamics_service(ros):
    from coman_valve_msgs.msg import SoftHandCommand
    from coman_valve_msgs.srv import SetValveDynamics
    sim = _sim(ros)
    node = ros.make_node('hands_client')
    pub = node.create_publisher(SoftHandCommand, names.HANDS_COMMAND, 10)
    ros.wait_until(lambda: pub.get_subscription_count() > 0, 5.0, 'sim subscribed to hands')
    bad = SoftHandCommand()
    bad.left_closure, bad.right_closure = 1.5, 0.0            # out of [0, 1]: rejected
    pub.publish(bad)
    good = SoftHandCommand()
    good.left_closure, good.right_closure = 0.8, 0.2
    pub.publish(good)
    js = ros.collect(JointState, names.JOINT_STATES)
    i = names.HAND_SYNERGY_JOINTS
    ros.wait_until(lambda: js and js[-1].position[list(js[-1].name).index(i['left'])] > 0.75, 20.0,
                   'left synergy closes')
    last = js[-1]
    assert 0.15 < last.position[list(last.name).index(i['right'])] < 0.25
    cli = node.create_client(SetValveDynamics, names.SIM_SET_VALVE_DYNAMICS)
    req = SetValveDynamics.Request()
    req.friction_torque, req.spring_stiffness, req.viscous_damping = 3.5, -1.0, 0.2
    res = ros.call_service(cli, req, 10.0)
    assert res.success, res.message
    p = sim.world.valve.params
    assert (p.friction_torque, p.spring_stiffness, p.viscous_damping) == (3.5, 0.0, 0.2)
    # Finite but impossible values are refused by name and change nothing: a spring or damper past the explicit
    # integration's stability (the wheel angle went to NaN within a few steps), friction past 100 Nm.
    for fields, name in (((-1.0, 1e12, -1.0), 'spring_stiffness'), ((-1.0, -1.0, 1e6), 'viscous_damping'),
                         ((1e12, -1.0, -1.0), 'friction_torque')):
        req.friction_torque, req.spring_stiffness, req.viscous_damping = fields
        res = ros.call_service(cli, req, 10.0)
        assert not res.success and name in res.message, res.message
        assert sim.world.valve.params == p
    reset = node.create_client(ResetWorld, names.SIM_RESET)
    bad = ResetWorld.Request()
    bad.valve_pose.orientation.w, bad.spring_stiffness = 1.0, 1e9
    bad.friction_torque = bad.viscous_damping = -1.0
    res = ros.call_service(reset, bad, 10.0)
    assert not res.success and 'spring_stiffness' in res.message and sim.world.valve.params == p


def test_camera_rate_changes_at_run_time_through_the_parameter_service(ros):
    """What the scenario runner does at the stance (ros2 param set /sim_node camera_rate 1.0): frames come
    at the new rate; an out-of-range rate is refused with the reason and the old one kept."""
    from coman_valve_ros.tools.pilot import Pilot, PilotNode

    sim = _sim(ros, camera=True)
    pilot = Pilot(ros.add(PilotNode('camera_rate_pilot', context=ros.context)), ros.executor)
    info = ros.collect(CameraInfo, names.CAMERA_INFO, qos_profile_sensor_data)

    def spacing(msgs: list[CameraInfo]) -> float:
        t = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in msgs]
        return float(np.median(np.diff(t)))

    ros.wait_until(lambda: len(info) >= 4, 30.0, 'frames at the default 10 Hz')
    assert spacing(info) == pytest.approx(0.1, abs=0.006)
    assert pilot.set_parameters('sim_node', {'camera_rate': 2.0}) == ''
    del info[:]
    ros.wait_until(lambda: len(info) >= 4, 60.0, 'frames at 2 Hz')
    assert spacing(info[1:]) == pytest.approx(0.5, abs=0.006)
    reason = pilot.set_parameters('sim_node', {'camera_rate': 100.0})
    assert 'camera_rate' in reason and '30' in reason
    assert sim.get_parameter('camera_rate').value == 2.0


def test_clock_rate_and_controller_link_diagnostics(ros):
    """clock_rate thins /clock (joint_states keep every tick); /diagnostics reports how the controller keeps up,
    measured at the sim: here a controller answering every tick in lockstep."""
    from diagnostic_msgs.msg import DiagnosticArray
    ctl = ros.make_node('answering_controller')
    pub = ctl.create_publisher(JointImpedanceCommand, names.JOINT_IMPEDANCE_CMD, 10)
    js_stamps: list[float] = []

    def on_js(msg: JointState) -> None:
        js_stamps.append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
        pub.publish(JointImpedanceCommand(header=msg.header, name=['LElbj'], position=[-0.5], velocity=[0.0],
                                          stiffness=[100.0], damping=[2.0], effort=[0.0]))

    ctl.create_subscription(JointState, names.JOINT_STATES, on_js, 50)
    clocks = ros.collect(Clock, names.CLOCK, 100)
    diags = ros.collect(DiagnosticArray, names.DIAGNOSTICS)
    _sim(ros, lockstep_wait_for_controller=True, clock_rate=50.0, diagnostics_period=0.5)
    ros.wait_until(lambda: len(diags) >= 2 and len(js_stamps) > 200, 30.0, 'two diagnostics windows')
    t_clock = np.array([c.clock.sec + c.clock.nanosec * 1e-9 for c in clocks])
    np.testing.assert_allclose(np.diff(t_clock), 0.02, atol=1e-6)          # 50 Hz of sim time ...
    np.testing.assert_allclose(np.diff(js_stamps), 0.005, atol=1e-6)       # ... joint_states every 5 ms tick
    status = diags[-1].status[0]
    values = {kv.key: float(kv.value) for kv in status.values}
    assert status.name == 'sim_node: controller link' and status.level == status.OK, status
    assert values['ticks_per_s'] > 50.0 and values['commands_per_s'] == pytest.approx(values['ticks_per_s'], rel=0.05)
    assert values['fraction_answered'] >= 0.98 and values['fraction_in_tick'] >= 0.98   # lockstep: every tick
    assert values['age_ticks_median'] == 0.0 and values['latency_us_median'] > 0.0


def test_sim_node_console_script_stops_quietly_on_sigint_mid_tick(ros):
    """Ctrl-C while the 1 kHz tick publishes: exit 0, no FATAL log, no traceback. As fast as possible
    (real_time_factor 0) the tick runs nearly all the time, so the signal lands inside it (before the fix,
    6 of 6 runs logged "Exception in 'timers' callback: ... publisher's context is invalid")."""
    exe = os.path.join(os.path.dirname(sys.executable), 'sim_node')
    proc = subprocess.Popen([exe, '--ros-args', '-p', 'camera_enabled:=false', '-p', 'joint_states_rate:=1000.0',
                             '-p', 'real_time_factor:=0.0'],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        js = ros.collect(JointState, names.JOINT_STATES, qos_profile_sensor_data)
        ros.wait_until(lambda: len(js) >= 200, 60.0, 'joint_states from the sim_node process')
    finally:
        out = interrupt_then_kill(proc, timeout=20.0)
    assert proc.returncode == 0, out
    for bad in ('FATAL', 'Traceback', 'Error occurred'):
        assert bad not in out, out
