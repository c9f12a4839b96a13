#!/usr/bin/env python3
"""Real-time factor of the simulator: pure world, and sim_node alone (no controller, lockstep free-run
and paced with real_time_factor 0), without and with the camera at 10 Hz. Prints one JSON object.

Usage: .venv/bin/python test/benchmarks/bench_sim_rtf.py [--seconds 4]
RTF = simulated seconds / wall seconds (cpu_rtf uses this process's CPU time instead of wall time,
which is less sensitive to other processes sharing the machine).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time


def bench_world(seconds: float, camera: bool) -> dict:
    from coman_valve_ros.simulation.world import ComanWorld, WorldConfig
    w = ComanWorld(WorldConfig())
    try:
        w.step(100)
        t0, c0, s0 = time.monotonic(), time.process_time(), w.time
        next_cam = w.time
        while time.monotonic() - t0 < seconds:
            w.step(5)
            js = w.joint_state()
            w.wrench('left'), w.wrench('right')
            if camera and w.time >= next_cam:
                next_cam += 0.1
                w.render_camera()
        sim = w.time - s0
        return {'rtf': sim / (time.monotonic() - t0), 'cpu_rtf': sim / (time.process_time() - c0),
                'sim_seconds': sim, 'joints': len(js.names)}
    finally:
        w.close()


def bench_node(seconds: float, camera: bool, mode: str, ground: bool = True) -> dict:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from coman_valve_ros.nodes.sim_node import SimNode
    from coman_valve_ros.testing.ros_harness import isolate_dds
    isolate_dds()
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    node = SimNode(context=ctx, parameter_overrides=[
        Parameter('clock_mode', value=mode), Parameter('real_time_factor', value=0.0),
        Parameter('camera_enabled', value=camera), Parameter('camera_rate', value=10.0),
        Parameter('camera_render_ground', value=ground)])
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    try:
        for _ in range(20):
            ex.spin_once(timeout_sec=0.01)
        t0, c0, s0 = time.monotonic(), time.process_time(), node.world.time
        while time.monotonic() - t0 < seconds:
            ex.spin_once(timeout_sec=0.01)
        sim = node.world.time - s0
        return {'rtf': sim / (time.monotonic() - t0), 'cpu_rtf': sim / (time.process_time() - c0),
                'sim_seconds': sim, 'ticks': node.ticks}
    finally:
        ex.remove_node(node)
        node.destroy_node()
        ex.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown(context=ctx)


def bench_lockstep_controller(seconds: float) -> dict:
    """Lockstep with a trivial in-process controller answering every tick (what integration tests see)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState

    from coman_valve_msgs.msg import JointImpedanceCommand
    from coman_valve_ros import names
    from coman_valve_ros.nodes.sim_node import SimNode
    from coman_valve_ros.testing.ros_harness import isolate_dds
    isolate_dds()
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    sim = SimNode(context=ctx, parameter_overrides=[Parameter('clock_mode', value='lockstep'),
                                                    Parameter('camera_enabled', value=False)])
    ctl = Node('bench_controller', context=ctx)
    pub = ctl.create_publisher(JointImpedanceCommand, names.JOINT_IMPEDANCE_CMD, 10)

    def answer(msg: JointState) -> None:
        c = JointImpedanceCommand()
        c.header.stamp = msg.header.stamp
        c.name, c.position = ['LElbj'], [-1.0]
        pub.publish(c)

    ctl.create_subscription(JointState, names.JOINT_STATES, answer, 10)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(sim)
    ex.add_node(ctl)
    try:
        t_end = time.monotonic() + 5.0
        while sim.sub_cmd.get_publisher_count() == 0 and time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.01)
        t0, c0, s0, k0 = time.monotonic(), time.process_time(), sim.world.time, sim.ticks
        while time.monotonic() - t0 < seconds:
            ex.spin_once(timeout_sec=0.01)
        sim_t = sim.world.time - s0
        return {'rtf': sim_t / (time.monotonic() - t0), 'cpu_rtf': sim_t / (time.process_time() - c0),
                'ticks_per_wall_s': (sim.ticks - k0) / (time.monotonic() - t0)}
    finally:
        for n in (sim, ctl):
            ex.remove_node(n)
            n.destroy_node()
        ex.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown(context=ctx)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--seconds', type=float, default=4.0, help='wall seconds per case')
    args = ap.parse_args()
    # PyBullet's C code prints banners/warnings on stdout: send fd 1 to stderr so that stdout is pure JSON.
    json_out = os.fdopen(os.dup(1), 'w')
    os.dup2(2, 1)
    out = {'machine': {'cpus': os.cpu_count(), 'python': platform.python_version(),
                       'load_avg_1min': os.getloadavg()[0]},
           'targets': {'rtf_no_camera': 3.0, 'rtf_camera_10hz': 1.0},
           'camera': '320x240 TinyRenderer (default)'}
    out['world_no_camera'] = bench_world(args.seconds, False)
    out['world_camera_10hz'] = bench_world(args.seconds, True)
    out['node_lockstep_no_camera'] = bench_node(args.seconds, False, 'lockstep')
    out['node_lockstep_camera_10hz'] = bench_node(args.seconds, True, 'lockstep')
    out['node_lockstep_camera_10hz_no_floor'] = bench_node(args.seconds, True, 'lockstep', ground=False)
    out['node_paced_rtf0_no_camera'] = bench_node(args.seconds, False, 'paced')
    out['node_paced_rtf0_camera_10hz'] = bench_node(args.seconds, True, 'paced')
    out['node_lockstep_with_controller_no_camera'] = bench_lockstep_controller(args.seconds)
    print(json.dumps(out, indent=2), file=json_out)
    json_out.flush()


if __name__ == '__main__':
    main()
