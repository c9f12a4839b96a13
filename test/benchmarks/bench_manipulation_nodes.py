"""Benchmark: Figs. 7 and 10 through the ROS nodes (sim_node lockstep + impedance_planner_node +
manipulation_node in one process, the rig of coman_valve_ros/testing/manipulation_rig.py). Prints JSON.

Per friction: start, Reach, Grasp, Rotate +90 deg, Release, Disengage with default parameters. Reported: valve
angle turned (ground truth), ImpedanceState during Rotate (k_x_d, e_x: converged values and a time series), the
planner's peak filtered wrist forces along hand y/z during Rotate and over the whole run, re-grasps, faults.
The valve data comes from ground truth (test side), as in the integration test. ~25 s wall per friction.

  .venv/bin/python test/benchmarks/bench_manipulation_nodes.py [--frictions 1 4] [--series-hz 10]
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

isolate_dds(1 + (os.getpid() * 53 + 29) % 100)


def run(friction: float, series_hz: float) -> dict:
    import coman_valve_ros.testing.manipulation_rig as tmi
    from coman_valve_msgs.msg import ImpedanceState
    from coman_valve_ros import names

    ros = RosHarness.create()
    try:
        rig = tmi.Rig(ros, friction=friction)
        imp = ros.collect(ImpedanceState, names.IMPEDANCE_STATE)
        rig.switch('start')
        rig.publish_valve_from_ground_truth()
        ros.spin_for(0.2)
        a0 = rig.angle()
        out: dict = {'friction_torque': friction}
        loop = rig.planner.loop
        for cmd, done in (('reach', 'reached'), ('grasp', 'grasped'), ('rotate', 'rotated'), ('release', 'released'),
                          ('disengage', 'disengaged')):
            if cmd == 'rotate':
                loop.reset_stats()
                a_rot = rig.angle()
            st = rig.command(cmd, math.pi / 2 if cmd in ('reach', 'rotate') else 0.0)
            if not st.last_command_accepted:
                out['fault'] = f'{cmd} rejected: {st.reason}'
                break
            ros.wait_until(lambda done=done: rig.state.state in (done, 'fault') or not rig.state.last_command_accepted,
                           tmi.SIM_TIME_BUDGET, f'{cmd} -> {done}')
            if rig.state.state != done:
                out['fault'] = f'{cmd}: {rig.state.state}: {rig.state.reason}'
                break
            if cmd == 'rotate':
                out['turned_rotate_deg'] = round(math.degrees(rig.angle() - a_rot), 2)
                out['peak_force_yz_rotate'] = {a: [round(float(v), 1) for v in loop.stats.peak_force_yz[k]]
                                               for k, a in enumerate(('left', 'right'))}
        rot = [m for m in imp if m.phase == 'rotate']
        out['turned_total_deg'] = round(math.degrees(rig.angle() - a0), 2)
        if rot:
            t0 = rot[0].header.stamp.sec + rot[0].header.stamp.nanosec * 1e-9
            out['k_x_d_end'] = round(rot[-1].k_x_d, 1)
            out['e_x_end'] = round(rot[-1].e_x, 5)
            out['e_x_peak'] = round(max(m.e_x for m in rot), 5)
            step = max(1, int(round(100.0 / series_hz))) if series_hz > 0 else 0   # ImpedanceState at 100 Hz
            out['series_t_e_x_k_x_d'] = [
                [round(m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 - t0, 3), round(m.e_x, 5),
                 round(m.k_x_d, 1)] for m in rot[::step]] if step else []
        out.setdefault('fault', '')
        out['success'] = not out['fault'] and abs(out['turned_total_deg'] - 90.0) <= 5.0
        return out
    finally:
        ros.shutdown()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--frictions', type=float, nargs='*', default=[1.0, 4.0], help='[Nm]')
    ap.add_argument('--series-hz', type=float, default=10.0, help='time-series rate (0 = none)')
    args = ap.parse_args()
    sys.stdout.flush()
    fd = os.dup(1)
    os.dup2(2, 1)       # PyBullet prints on stdout: keep it for the JSON only
    w0 = time.perf_counter()
    runs = [run(f, args.series_hz) for f in args.frictions]
    out = {'benchmark': 'bench_manipulation_nodes', 'runs': runs, 'wall_time_s': round(time.perf_counter() - w0, 1)}
    if len(runs) >= 2 and all('k_x_d_end' in r for r in runs):
        lo, hi = min(runs, key=lambda r: r['friction_torque']), max(runs, key=lambda r: r['friction_torque'])
        out['k_x_d_higher_for_higher_friction'] = hi['k_x_d_end'] > lo['k_x_d_end']
    sys.stdout.flush()
    os.dup2(fd, 1)
    print(json.dumps(out))


if __name__ == '__main__':
    main()
