"""Benchmark: repeated Reach-Grasp-Rotate-Release-Disengage cycles in ONE direction (paper Fig. 6, "repeated until
the valve is open") through the ROS nodes: sim_node (lockstep) + impedance_planner_node + manipulation_node, the
rig of coman_valve_ros/testing/manipulation_rig.py (robot placed in front of the valve, default 3-spoke wheel).

THE VALVE DATA IS GROUND TRUTH PUBLISHED BY THE TEST RIG (perception is benchmarked elsewhere); the turned angle is
the simulator's ground-truth valve angle, which no robot node reads. Cycles run until the valve has turned
``--target`` deg (the last one turns what remains, at least 10 deg), a cycle fails, or ``--max-cycles``. Per
cycle: ground-truth angle turned, re-grasps, grasp shift, spokes remembered, converged k_x_d, peak filtered
hand y/z wrist forces during Rotate, sim and wall time.

  .venv/bin/python test/benchmarks/bench_manipulation_cycles.py [--step 60] [--target 360] [--friction 2]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

TEST_DIR = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(TEST_DIR))

from coman_valve_ros.testing.ros_harness import RosHarness, isolate_dds  # noqa: E402

isolate_dds(1 + (os.getpid() * 61 + 17) % 100)


def run_cycles(rig, ros, step: float, target: float, max_cycles: int) -> dict:
    """Cycles of ``step`` [rad] until ``target`` [rad] turned (ground truth); returns the per-cycle record."""
    from coman_valve_msgs.msg import ImpedanceState
    from coman_valve_ros import names
    import coman_valve_ros.testing.manipulation_rig as tmi

    imp = ros.collect(ImpedanceState, names.IMPEDANCE_STATE)
    loop = rig.planner.loop
    a0 = rig.angle()
    cycles: list[dict] = []
    failure = ''
    while rig.angle() - a0 < target and len(cycles) < max_cycles:
        rec: dict = {'cycle': len(cycles) + 1}
        # Like the mission runner: the last cycle turns what remains (at least 10 deg).
        angle = min(step, max(target - (rig.angle() - a0), math.radians(10.0)))
        rec['step_deg'] = round(math.degrees(angle), 1)
        w0, s0, ac = time.perf_counter(), rig.sim.world.time, rig.angle()
        rig.publish_valve_from_ground_truth()          # TEST-SIDE ground truth (see the module docstring)
        ros.spin_for(0.1)
        n_imp = len(imp)
        for cmd, done in (('reach', 'reached'), ('grasp', 'grasped'), ('rotate', 'rotated'),
                          ('release', 'released'), ('disengage', 'disengaged')):
            if cmd == 'rotate':
                loop.reset_stats()
                a_rot = rig.angle()
            st = rig.command(cmd, angle if cmd in ('reach', 'rotate') else 0.0)
            if st.last_command_accepted:
                ros.wait_until(lambda done=done: rig.state.state in (done, 'fault')
                               or not rig.state.last_command_accepted, tmi.SIM_TIME_BUDGET, f'{cmd} -> {done}')
            if cmd == 'grasp':
                rec['regrasps'] = int(rig.manip._monitor.regrasps)
                rec['grasp_shift_deg'] = round(math.degrees(rig.manip._planner.grasp_shift), 1)
            if not st.last_command_accepted or rig.state.state != done:
                failure = f'cycle {rec["cycle"]} {cmd}: {rig.state.state}: {rig.state.reason}'
                break
            if cmd == 'rotate':
                rec['turned_rotate_deg'] = round(math.degrees(rig.angle() - a_rot), 2)
                rec['peak_force_yz_rotate'] = {a: [round(float(v), 1) for v in loop.stats.peak_force_yz[k]]
                                               for k, a in enumerate(('left', 'right'))}
        rot = [m for m in imp[n_imp:] if m.phase == 'rotate']
        if rot:
            rec['k_x_d_end'] = round(rot[-1].k_x_d, 1)
            rec['e_x_end'] = round(rot[-1].e_x, 5)
        rec['turned_cycle_deg'] = round(math.degrees(rig.angle() - ac), 2)
        rec['spokes_felt_deg'] = [round(math.degrees(a), 1) for a in rig.manip._planner.known_spokes()]
        rec['sim_s'] = round(rig.sim.world.time - s0, 2)
        rec['wall_s'] = round(time.perf_counter() - w0, 2)
        cycles.append(rec)
        if failure:
            break
    return {'cycles': cycles, 'failure': failure, 'turned_total_deg': round(math.degrees(rig.angle() - a0), 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--step', type=float, default=60.0, help='valve rotation per cycle [deg]')
    ap.add_argument('--target', type=float, default=360.0, help='total turn [deg]')
    ap.add_argument('--friction', type=float, default=2.0, help='valve friction torque [Nm]')
    ap.add_argument('--max-cycles', type=int, default=12)
    args = ap.parse_args()
    sys.stdout.flush()
    fd = os.dup(1)
    os.dup2(2, 1)       # PyBullet prints on stdout: keep it for the JSON only
    import coman_valve_ros.testing.manipulation_rig as tmi
    friction_nm = args.friction
    w0 = time.perf_counter()
    ros = RosHarness.create()
    try:
        rig = tmi.Rig(ros, friction=friction_nm)
        s0 = rig.sim.world.time
        rig.switch('start')
        out = run_cycles(rig, ros, math.radians(args.step), math.radians(args.target), args.max_cycles)
        sim_s = rig.sim.world.time - s0
    finally:
        ros.shutdown()
    wall = time.perf_counter() - w0
    out = {'benchmark': 'bench_manipulation_cycles', 'valve_data': 'ground truth published by the test rig',
           'step_deg': args.step, 'target_deg': args.target, 'friction_torque': args.friction, **out,
           'success': not out['failure'] and out['turned_total_deg'] >= args.target,
           'sim_time_s': round(sim_s, 1), 'wall_time_s': round(wall, 1),
           'real_time_factor': round(sim_s / wall, 2) if wall > 0 else None}
    sys.stdout.flush()
    os.dup2(fd, 1)
    print(json.dumps(out))


if __name__ == '__main__':
    main()
