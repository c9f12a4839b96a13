"""Benchmark: can both arms of sim/coman.urdf do the valve task? (grasp planner + CLIK, paper Fig. 4)

For a vertical valve facing the robot (radius 0.15 m) at several distances in front of the torso at shoulder
height, and rotations of +-45 / +-90 deg, solve every pose of the plan in order (pre-grasp, grasp, arc
samples, release, disengage; warm-started, no branch jumps along the arc) and report failures and the
smallest joint-limit margin. Also the largest rotation both hands can follow continuously from 9/3 o'clock
and with the centered grasp. Prints JSON.

    .venv/bin/python test/benchmarks/bench_core_reachability.py
"""
from __future__ import annotations

import json

import numpy as np

from coman_valve_ros.core.clik import DualArmClik
from coman_valve_ros.core.grasp_planner import ValveModel, check_reachability, max_reachable_rotation, plan_grasps
from coman_valve_ros.core.kinematics import DualArmKinematics

Q0 = {'left': np.array([0.0, 0.1, 0.0, -1.57, 0.0, 0.0, 0.0]),
      'right': np.array([0.0, -0.1, 0.0, -1.57, 0.0, 0.0, 0.0])}


def main() -> None:
    kin = DualArmKinematics.from_urdf()
    clik = DualArmClik(kin)
    shoulder_z = float(kin.chains['left'].pos0[:2].sum(axis=0)[2])
    cases = []
    for x in (0.35, 0.40, 0.45, 0.50):
        valve = ValveModel.facing_robot([x, 0.0, shoulder_z], 0.15)
        for offset in (0.0, 'centered'):
            for deg in (45, -45, 90, -90):
                rep = check_reachability(clik, plan_grasps(valve, np.deg2rad(deg), grasp_angle_offset=offset), Q0,
                                         n_arc=13)
                cases.append({'valve_x_m': x, 'grasp_angle_offset': offset, 'rotation_deg': deg,
                              'reachable': rep.reachable, 'failures': list(rep.failures),
                              'min_margin_rad': {a: round(m, 3) for a, m in rep.min_margin.items()},
                              'min_margin_joint': rep.margin_joint})
        limits = {}
        for offset in (0.0, 'centered'):
            up, _ = max_reachable_rotation(clik, valve, +1.0, q0=Q0, grasp_angle_offset=offset)
            down, _ = max_reachable_rotation(clik, valve, -1.0, q0=Q0, grasp_angle_offset=offset)
            limits[str(offset)] = [round(float(np.rad2deg(down)), 1), round(float(np.rad2deg(up)), 1)]
        cases.append({'valve_x_m': x, 'max_continuous_rotation_deg': limits})
    print(json.dumps({'benchmark': 'core_reachability', 'urdf': kin.urdf_path, 'valve_radius_m': 0.15,
                      'valve_z_in_torso_m': round(shoulder_z, 3), 'cases': cases}, indent=1))


if __name__ == '__main__':
    main()
