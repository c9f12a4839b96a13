"""Benchmark: can the manipulation + impedance planner path run at 1 kHz? Prints JSON.

1. Pure per-call cost (this Python process): PhaseMotion.step (the manipulation node's per-tick work: quintic or
   arc sample + clamped CLIK for both arms) in Reach and Rotate, and ImpedanceLoop.cycle (the planner node's
   per-joint_states work: Eqs. (1)-(8), realized stiffness, safety) for both mappings. Budget: 1000 us.
2. Through ROS, in one process (SingleThreadedExecutor): a fake robot publishes /clock + joint_states every
   1 ms of sim time as fast as the graph answers; manipulation_node streams at control_rate = 1000 Hz (Reach),
   impedance_planner_node answers every joint_states. Reported: sim ms processed per wall second (>= 1000 means
   the pair sustains 1 kHz in real time), ArmTargets and commands per sim second.
3. With ``--processes``: both nodes as separate processes (their console scripts), the fake robot paced at
   1 kHz of wall time in this process; reported: ticks published per wall second and, per wall second, the
   ArmTargets and commands received, and the fraction of ticks answered.

  .venv/bin/python test/benchmarks/bench_manipulation_rate.py [--ticks 2000]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np


def pure(n: int) -> dict:
    from coman_valve_ros.core.kinematics import ARMS, DualArmKinematics
    from coman_valve_ros.core.impedance import ImpedanceConfig
    from coman_valve_ros.manipulation.impedance_loop import K_JOINT_MAX, K_JOINT_MIN, ImpedanceLoop, Targets
    from coman_valve_ros.manipulation.motion import ARM_JOINT_NAMES, MotionConfig, MotionPlanner, ValveEstimate
    from coman_valve_ros.manipulation.state_machine import State
    from coman_valve_ros.simulation.world import DEFAULT_POSTURE

    R = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    valve = ValveEstimate(np.array([0.30, 0.0, 0.0]), R, 0.15)
    q0 = np.array([DEFAULT_POSTURE[j] for j in ARM_JOINT_NAMES])
    mp = MotionPlanner(MotionConfig(arc_centering=2.0 / 3.0))
    out = {}

    def stats(ts: list[float]) -> dict:
        a = np.array(ts) * 1e6
        return {'median_us': round(float(np.median(a)), 1), 'p99_us': round(float(np.percentile(a, 99)), 1)}

    reach = mp.plan(State.REACHING, q0, None, valve, math.pi / 2)
    ts, t = [], 0.0
    for _ in range(n):
        s = time.perf_counter()
        sp = reach.step(t)
        ts.append(time.perf_counter() - s)
        t = min(t + 0.001, reach.duration)
    out['motion_step_reach'] = stats(ts)
    while not reach.done(t):
        sp = reach.step(t)
        t += 0.005
    grasp = mp.plan(State.GRASPING, sp.q_d, sp.q_d, valve, math.pi / 2)
    t = 0.0
    while not grasp.done(t):
        sp = grasp.step(t)
        t += 0.005
    rot = mp.plan(State.ROTATING, sp.q_d, sp.q_d, valve, math.pi / 2, (1.0, 1.0))
    ts, t = [], 0.0
    for _ in range(n):
        s = time.perf_counter()
        sp = rot.step(t)
        ts.append(time.perf_counter() - s)
        t = min(t + 0.001, rot.duration)
    out['motion_step_rotate'] = stats(ts)
    kin = DualArmKinematics.from_urdf()
    q_by = dict(zip(ARM_JOINT_NAMES, sp.q_d))
    wr = {a: np.array([1.0, 2.0, -9.0, 0.1, 0.0, 0.0]) for a in ARMS}
    for mapping in ('paper', 'realized'):
        for phase in ('reach', 'rotate'):
            loop = ImpedanceLoop(kin, ImpedanceConfig(k_min=np.array(K_JOINT_MIN), k_max=np.array(K_JOINT_MAX),
                                                      mapping=mapping))
            loop.set_targets(Targets.build(list(ARM_JOINT_NAMES), list(sp.q_d), list(sp.qd_d),
                                           {'left': (sp.left[:3, 3], sp.left[:3, :3]),
                                            'right': (sp.right[:3, 3], sp.right[:3, :3])}, phase, 0.0))
            ts = []
            for i in range(n):
                s = time.perf_counter()
                loop.cycle(q_by, 0.001 * i, np.zeros(14), wr)
                ts.append(time.perf_counter() - s)
            out[f'impedance_cycle_{mapping}_{phase}'] = stats(ts)
    return out


def through_ros(ticks: int) -> dict:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from coman_valve_msgs.msg import ArmTargets, JointImpedanceCommand, ManipulationCommand, ValveData
    from coman_valve_ros import names
    from coman_valve_ros.manipulation.motion import ARM_JOINT_NAMES, matrix_to_quaternion
    from coman_valve_ros.nodes.impedance_planner_node import ImpedancePlannerNode
    from coman_valve_ros.nodes.manipulation_node import ManipulationNode
    from coman_valve_ros.simulation.world import DEFAULT_POSTURE
    from coman_valve_ros.testing.ros_harness import isolate_dds

    isolate_dds()
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    manip = ManipulationNode(context=ctx, parameter_overrides=[Parameter('control_rate', value=1000.0)])
    planner = ImpedancePlannerNode(context=ctx)
    robot = Node('fake_robot', context=ctx)
    for n in (manip, planner, robot):
        ex.add_node(n)
    pub_clock = robot.create_publisher(Clock, names.CLOCK, 10)
    pub_js = robot.create_publisher(JointState, names.JOINT_STATES, 10)
    pub_sw = robot.create_publisher(String, names.MANIPULATION_SWITCH, 10)
    pub_cmd = robot.create_publisher(ManipulationCommand, names.MANIPULATION_COMMAND, 10)
    pub_valve = robot.create_publisher(ValveData, names.VALVE_DATA, 10)
    got = {'targets': 0, 'cmds': 0, 'last_cmd_ns': -1}
    robot.create_subscription(ArmTargets, names.ARM_TARGETS,
                              lambda m: got.__setitem__('targets', got['targets'] + 1), 10)

    def on_cmd(m):
        got['cmds'] += 1
        got['last_cmd_ns'] = m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec
    robot.create_subscription(JointImpedanceCommand, names.JOINT_IMPEDANCE_CMD, on_cmd, 10)
    q = [DEFAULT_POSTURE[j] for j in ARM_JOINT_NAMES]
    t_ns = 10 * 10 ** 9

    def tick() -> None:
        nonlocal t_ns
        t_ns += 10 ** 6
        c = Clock()
        c.clock.sec, c.clock.nanosec = t_ns // 10 ** 9, t_ns % 10 ** 9
        pub_clock.publish(c)
        js = JointState(name=list(ARM_JOINT_NAMES), position=q)
        js.header.stamp = c.clock
        pub_js.publish(js)
        deadline = time.monotonic() + 1.0
        while got['last_cmd_ns'] < t_ns and time.monotonic() < deadline:   # lockstep: wait for the answer
            ex.spin_once(timeout_sec=0.001)
        ex.spin_once(timeout_sec=0.0)

    for _ in range(200):
        tick()
    pub_sw.publish(String(data='start'))
    v = ValveData(radius=0.15, confidence=1.0, confirmed=True)
    v.header.frame_id = 'torso'
    v.center.position.x = 0.30
    o = v.center.orientation
    o.x, o.y, o.z, o.w = matrix_to_quaternion(np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    pub_valve.publish(v)
    for _ in range(50):
        tick()
    pub_cmd.publish(ManipulationCommand(command='reach', angle=math.pi / 2))
    for _ in range(50):
        tick()
    n0, c0 = got['targets'], got['cmds']
    w0 = time.perf_counter()
    for _ in range(ticks):
        tick()
    wall = time.perf_counter() - w0
    sim = ticks * 1e-3
    res = {'sim_ms_per_wall_s': round(ticks / wall, 1), 'arm_targets_per_sim_s': round((got['targets'] - n0) / sim, 1),
           'commands_per_sim_s': round((got['cmds'] - c0) / sim, 1), 'ticks': ticks, 'wall_s': round(wall, 2)}
    for n in (manip, planner, robot):
        ex.remove_node(n)
        n.destroy_node()
    ex.shutdown()
    rclpy.try_shutdown(context=ctx)
    return res


def separate_processes(seconds: float) -> dict:
    import subprocess

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from coman_valve_msgs.msg import ArmTargets, JointImpedanceCommand, ManipulationCommand, ValveData
    from coman_valve_ros import names
    from coman_valve_ros.manipulation.motion import ARM_JOINT_NAMES, matrix_to_quaternion
    from coman_valve_ros.simulation.world import DEFAULT_POSTURE
    from coman_valve_ros.testing.ros_harness import isolate_dds

    isolate_dds()
    bindir = os.path.dirname(sys.executable)
    procs = [subprocess.Popen([os.path.join(bindir, 'manipulation_node'), '--ros-args', '-p', 'control_rate:=1000.0',
                               '--log-level', 'warn'], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
             subprocess.Popen([os.path.join(bindir, 'impedance_planner_node'), '--ros-args', '--log-level', 'warn'],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    robot = Node('fake_robot_rt', context=ctx)
    ex.add_node(robot)
    pub_clock = robot.create_publisher(Clock, names.CLOCK, 10)
    pub_js = robot.create_publisher(JointState, names.JOINT_STATES, 10)
    pub_sw = robot.create_publisher(String, names.MANIPULATION_SWITCH, 10)
    pub_cmd = robot.create_publisher(ManipulationCommand, names.MANIPULATION_COMMAND, 10)
    pub_valve = robot.create_publisher(ValveData, names.VALVE_DATA, 10)
    got = {'targets': 0, 'cmds': 0, 'full_cmds': 0}
    robot.create_subscription(ArmTargets, names.ARM_TARGETS, lambda m: got.__setitem__('targets', got['targets'] + 1),
                              100)

    def on_cmd(m):
        got['cmds'] += 1
        got['full_cmds'] += bool(len(m.stiffness))
    robot.create_subscription(JointImpedanceCommand, names.JOINT_IMPEDANCE_CMD, on_cmd, 100)
    q = [DEFAULT_POSTURE[j] for j in ARM_JOINT_NAMES]
    t_ns = 10 * 10 ** 9
    sent = 0
    try:
        deadline = time.monotonic() + 30.0
        while (pub_js.get_subscription_count() < 2 or pub_cmd.get_subscription_count() < 1) \
                and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)

        def run(wall_s: float) -> None:
            nonlocal t_ns, sent
            w0 = time.monotonic()
            k = 0
            while time.monotonic() - w0 < wall_s:
                if time.monotonic() - w0 >= k * 1e-3:      # 1 kHz of wall time, sim time = wall time
                    k += 1
                    t_ns += 10 ** 6
                    c = Clock()
                    c.clock.sec, c.clock.nanosec = t_ns // 10 ** 9, t_ns % 10 ** 9
                    pub_clock.publish(c)
                    js = JointState(name=list(ARM_JOINT_NAMES), position=q)
                    js.header.stamp = c.clock
                    pub_js.publish(js)
                    sent += 1
                ex.spin_once(timeout_sec=0.0)

        run(1.0)
        pub_sw.publish(String(data='start'))
        v = ValveData(radius=0.15, confidence=1.0, confirmed=True)
        v.header.frame_id = 'torso'
        v.center.position.x = 0.30
        o = v.center.orientation
        o.x, o.y, o.z, o.w = matrix_to_quaternion(np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
        pub_valve.publish(v)
        run(0.5)
        pub_cmd.publish(ManipulationCommand(command='reach', angle=math.pi / 2))
        run(1.0)
        n0, c0, f0, s0 = got['targets'], got['cmds'], got['full_cmds'], sent
        run(seconds)
        return {'ticks_per_wall_s': round((sent - s0) / seconds, 1),
                'arm_targets_per_wall_s': round((got['targets'] - n0) / seconds, 1),
                'commands_per_wall_s': round((got['cmds'] - c0) / seconds, 1),
                'fraction_of_ticks_answered': round((got['cmds'] - c0) / max(1, sent - s0), 3),
                'full_commands': got['full_cmds'] - f0}
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                p.kill()
        ex.remove_node(robot)
        robot.destroy_node()
        ex.shutdown()
        rclpy.try_shutdown(context=ctx)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--calls', type=int, default=2000, help='calls per pure timing')
    ap.add_argument('--ticks', type=int, default=2000, help='1 ms sim ticks through ROS')
    ap.add_argument('--processes', type=float, default=0.0,
                    help='also run both nodes as processes, paced at 1 kHz, for this many wall seconds')
    args = ap.parse_args()
    sys.stdout.flush()
    fd = os.dup(1)
    os.dup2(2, 1)          # C-level warnings away from the JSON
    out = {'benchmark': 'bench_manipulation_rate', 'budget_us': 1000.0, 'pure': pure(args.calls),
           'ros_1khz': through_ros(args.ticks)}
    out['sustains_1khz'] = out['ros_1khz']['sim_ms_per_wall_s'] >= 1000.0
    if args.processes > 0:
        out['separate_processes_1khz'] = separate_processes(args.processes)
    sys.stdout.flush()
    os.dup2(fd, 1)
    print(json.dumps(out))


if __name__ == '__main__':
    main()
