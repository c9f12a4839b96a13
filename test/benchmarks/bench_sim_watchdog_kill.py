"""Kill impedance_planner_node mid-Rotate and measure the simulator's controller watchdog. Prints JSON.

Reuses the lockstep mission rig of test/test_manipulation_integration.py (sim_node + impedance_planner_node +
manipulation_node in one process, valve data from ground truth), runs Reach, Grasp and Rotate (+90 deg) until
the valve has turned ~30 deg, then "kills" the planner:

* ``destroy``: the node is destroyed (a clean exit: its publisher disappears at once);
* ``hang``: the node stops being spun but stays matched (a hung or SIGKILLed process until its DDS lease
  expires): the sim trips after ``lockstep_timeout`` (2 s wall).

Reported over the 2 s of sim time after the trip: arm joint drift from the trip posture [rad], arm joint speeds
[rad/s], hand displacement [m], valve motion [deg], grasp state, peak constrained wrist force |F_yz| [N].
Over the 2 s after the kill with ``--baseline``: the same with the watchdog disabled (the old behaviour).
Usage: .venv/bin/python test/benchmarks/bench_sim_watchdog_kill.py [--mode destroy|hang|both] [--baseline]
(~40 s per run)
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

TEST_DIR = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(TEST_DIR))

from coman_valve_ros.testing.ros_harness import RosHarness, isolate_dds  # noqa: E402

# Not the harness's pid % 100: a test process of another engineer on the same domain reset this world once.
isolate_dds(1 + (os.getpid() * 37 + 11) % 100)


def _f_yz(msg: Any) -> float:
    """|F| across the rim tube (hand y, z: the constrained directions of Rotate) [N]; the hand's own weight
    (~8.9 N, see sim/README.md) is part of the sensor reading."""
    return math.hypot(msg.wrench.force.y, msg.wrench.force.z)


def run(mode: str, watchdog: bool = True) -> dict[str, Any]:
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    import test_manipulation_integration as tmi
    from coman_valve_ros import names

    ros = RosHarness.create()
    try:
        rig = tmi.Rig(ros)
        if not watchdog:          # baseline: what the robot did before the watchdog existed
            from rclpy.parameter import Parameter
            rig.sim.set_parameters([Parameter('watchdog.command_timeout', value=0.0)])
        status = ros.collect(String, names.SIM_WATCHDOG, QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        wrench = {s: ros.collect(WrenchStamped, names.WRIST_WRENCH[s]) for s in ('left', 'right')}
        rig.switch('start')
        rig.publish_valve_from_ground_truth()
        ros.wait_until(lambda: rig.state.valve_data_valid, 10.0, 'valve data')
        rig.run('reach', 'reached', angle=math.pi / 2)
        rig.run('grasp', 'grasped')
        rig.command('rotate', math.pi / 2)
        ros.wait_until(lambda: rig.state.rotate_progress > math.radians(30.0), 120.0, 'rotate under way')
        sim, world = rig.sim, rig.sim.world
        ctrl = world.controller
        arms = [*names.LEFT_ARM_JOINTS, *names.RIGHT_ARM_JOINTS]
        ix = [ctrl.index[j] for j in arms]
        sel = [names.ROBOT_JOINTS.index(j) for j in arms]
        k_before = ctrl.k[ix].copy()
        t_kill, wall_kill, a_kill = world.time, time.monotonic(), world.valve.angle
        ros.executor.remove_node(rig.planner)
        ros.nodes.remove(rig.planner)
        if mode == 'destroy':
            rig.planner.destroy_node()
        if watchdog:
            ros.wait_until(lambda: sim.watchdog.tripped, 30.0, 'watchdog trip')
            t_trip, wall_trip = sim.watchdog.trip_time, time.monotonic()
            q_trip = ctrl.q_d[ix].copy()
        else:
            t_trip, wall_trip = t_kill, wall_kill
            q_trip = world.joint_state().position[sel]
        hands0 = {s: world.link_pose(f'{s}_hand')[0] for s in ('left', 'right')}
        pos: list[np.ndarray] = []
        vel: list[np.ndarray] = []
        force: list[float] = []
        f_start = {s: _f_yz(wrench[s][-1]) if wrench[s] else None for s in wrench}

        def sample() -> bool:
            s = world.joint_state()
            pos.append(s.position[sel])
            vel.append(s.velocity[sel])
            for side in ('left', 'right'):
                if wrench[side]:
                    force.append(_f_yz(wrench[side][-1]))
            return world.time >= t_trip + 2.0

        ros.wait_until(sample, 120.0, '2 s of sim after the trip')
        p, v = np.array(pos), np.array(vel)
        return {
            'mode': mode if watchdog else f'{mode}, watchdog disabled (baseline)',
            'status': status[-1].data if status else None,
            'still_tripped': sim.watchdog.tripped,
            'sim_s_kill_to_trip': round(t_trip - t_kill, 4), 'wall_s_kill_to_trip': round(wall_trip - wall_kill, 3),
            'arm_k_before_max': float(k_before.max()), 'arm_k_after_max': float(ctrl.k[ix].max()),
            'arm_d_after': sorted(set(np.round(ctrl.d[ix], 3).tolist())),
            'arm_drift_2s_max_rad': float(np.abs(p - q_trip).max()),
            'arm_speed_2s_max_rad_s': float(np.abs(v).max()),
            'arm_speed_last_0.5s_max_rad_s': float(np.abs(v[-max(1, len(v) // 4):]).max()),
            'hand_move_2s_max_m': max(float(np.linalg.norm(world.link_pose(f'{s}_hand')[0] - hands0[s]))
                                      for s in hands0),
            'valve_moved_after_kill_deg': math.degrees(world.valve.angle - a_kill),
            'grasped': [world.grasped('left'), world.grasped('right')],
            'wrist_force_yz_max_N': max(force) if force else None,
            'wrist_force_yz_at_trip_N': f_start,
            'wrist_force_yz_after_2s_N': {s: _f_yz(wrench[s][-1]) if wrench[s] else None for s in wrench},
            'samples': len(p)}
    finally:
        ros.shutdown()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--mode', choices=('destroy', 'hang', 'both'), default='both')
    ap.add_argument('--baseline', action='store_true', help='also run destroy with the watchdog disabled')
    args = ap.parse_args()
    # PyBullet's C code prints banners/warnings on stdout: send fd 1 to stderr so that stdout is pure JSON.
    json_out = os.fdopen(os.dup(1), 'w')
    os.dup2(2, 1)
    modes = ('destroy', 'hang') if args.mode == 'both' else (args.mode,)
    runs = [run(m) for m in modes] + ([run('destroy', watchdog=False)] if args.baseline else [])
    out = {'load_avg_1min': os.getloadavg()[0], 'runs': runs}
    print(json.dumps(out, indent=1), file=json_out)
    json_out.flush()


if __name__ == '__main__':
    main()
