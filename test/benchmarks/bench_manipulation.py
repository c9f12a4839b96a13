"""Benchmark: valve turning vs. friction, the paper's Figs. 7 and 10, and a friction sweep. Prints JSON.

Runs the same pure modules the nodes run (state machine, phase motions + CLIK, ImpedanceLoop = the impedance
planner node's cycle with Eqs. (1)-(8) and the safety checks) against the pure PyBullet world, in lockstep
(5 physics steps = 5 ms per control tick, like sim_node's default lockstep), without DDS. The ROS path itself is
covered by test/test_manipulation_integration.py. The valve estimate given to the planner is the simulator's
ground truth expressed in torso (perception is benchmarked on its own).

Protocol, per friction value (a fresh world each time, the robot placed 0.30 m from the hub, the valve at
torso height): Reach, Grasp, Rotate +90 deg, Release, Disengage, as in the integration test. Per run: valve
angle turned over the whole sequence and during Rotate (ground truth), converged k_x_d (Eq. (6)), e_x at the
end of Rotate (after its settle), peak e_x, peak filtered wrist forces along hand y and z during Rotate and
over the whole sequence, safety faults (a fault stops that run: the module holds compliantly).

  .venv/bin/python test/benchmarks/bench_manipulation.py                # Figs. 7/10 (1, 4 Nm) + sweep
  .venv/bin/python test/benchmarks/bench_manipulation.py --sweep 0.5 1 2 3 4 5 --series-hz 20
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

from coman_valve_ros.core.impedance import ImpedanceConfig
from coman_valve_ros.core.kinematics import ARMS, DualArmKinematics
from coman_valve_ros.manipulation.impedance_loop import (K_JOINT_MAX, K_JOINT_MIN, ImpedanceLoop, SafetyLimits,
                                                         Targets)
from coman_valve_ros.manipulation.motion import ARM_JOINT_NAMES, MotionConfig, MotionPlanner, ValveEstimate
from coman_valve_ros.manipulation.state_machine import State, ValveTurnStateMachine
from coman_valve_ros.simulation.impedance import ImpedanceCommand
from coman_valve_ros.simulation.valve import ValveParams
from coman_valve_ros.simulation.world import ComanWorld, WorldConfig

TICK_STEPS = 5              # physics steps per control tick (1 kHz physics -> 200 Hz, sim_node lockstep default)
DT = TICK_STEPS * 1e-3      # [s]


class Runner:
    """Pure lockstep loop: world tick -> impedance loop -> world command; motions streamed every tick."""

    def __init__(self, args: argparse.Namespace, friction: float) -> None:
        vx, vz = 1.0, 0.69
        self.world = ComanWorld(WorldConfig(robot_start=(vx - 0.30 - 0.0203, 0.0, 0.0),
                                            valve=ValveParams(position=(vx, 0.0, vz), friction_torque=friction)))
        # arc_centering 2/3: the default wheel's spokes sit at 90/210/330 deg (see the integration test).
        self.mp = MotionPlanner(MotionConfig(arc_centering=2.0 / 3.0, rotate_settle=args.settle))
        cfg = ImpedanceConfig(k_min=np.array(K_JOINT_MIN), k_max=np.array(K_JOINT_MAX), mapping=args.mapping,
                              eps_x=args.eps_x, c_x_per_s=args.c_x, k_x_max=args.k_x_max, d_max=12.0)
        self.limits = SafetyLimits(wrist_force_limit=args.force_limit)
        self.loop = ImpedanceLoop(DualArmKinematics.from_urdf(), cfg, self.limits)
        self.sm = ValveTurnStateMachine()
        self.sm.switch('start')
        self.sm.set_valve_data(True)
        self.idx = {n: i for i, n in enumerate(self.world.joint_state().names)}
        self.t = 0.0
        self.q_d: np.ndarray | None = None
        self.closure = (0.0, 0.0)
        self.series_every = max(1, int(round(1.0 / (args.series_hz * DT)))) if args.series_hz > 0 else 0
        pt, Rt = self.world.link_pose('torso')
        v = self.world.valve
        # Ground truth -> torso (benchmark side; perception is not part of this benchmark).
        self.valve = ValveEstimate(Rt.T @ (v.position - pt), Rt.T @ v.rotation, v.params.radius)
        self.world.step(500)      # let the freshly built robot settle under the simulator's own hold
        self.t = 0.5

    def arm_q(self) -> np.ndarray:
        js = self.world.joint_state()
        return np.array([js.position[self.idx[n]] for n in ARM_JOINT_NAMES])

    def command(self, cmd: str, angle: float = 0.0) -> dict:
        d = self.sm.command(cmd, angle)
        if not d.accepted:
            raise RuntimeError(d.reason)
        motion = self.mp.plan(d.motion, self.arm_q(), self.q_d, self.valve, self.sm.rotate_angle, self.closure)
        self.loop.reset_stats()
        a0, t0 = self.world.valve.angle, self.t
        series: list[list[float]] = []
        k = 0
        fault = ''
        while True:
            js = self.world.joint_state()
            q_by = dict(zip(js.names, js.position))
            q_arm = np.array([q_by[n] for n in ARM_JOINT_NAMES])
            sp = motion.step(self.t - t0, q_arm)
            self.closure = sp.closure
            self.world.set_hands(*sp.closure, 0.0)
            phase = motion.phase if not fault else 'hold'
            self.loop.set_targets(Targets.build(list(ARM_JOINT_NAMES), list(sp.q_d), list(sp.qd_d),
                                                {'left': (sp.left[:3, 3], sp.left[:3, :3]),
                                                 'right': (sp.right[:3, 3], sp.right[:3, :3])},
                                                phase, self.t, motion.take_reset_flag()))
            eff = np.array([js.effort[self.idx[n]] for n in ARM_JOINT_NAMES])
            out, tripped = self.loop.cycle(q_by, self.t, eff, {a: self.world.wrench(a) for a in ARMS})
            if tripped and not fault:
                fault = tripped
            self.world.set_command(ImpedanceCommand(list(ARM_JOINT_NAMES), out.q_d, out.qd_d, out.K, out.D,
                                                    np.zeros(14)))
            cyc = out.cycle
            if self.series_every and k % self.series_every == 0 and motion.state == State.ROTATING and cyc:
                f = self.loop.last_hand_force
                series.append([round(self.t - t0, 3), round(float(cyc.e_x), 5), round(float(cyc.k_x), 1),
                               *[round(float(v), 2) for v in f[0]], *[round(float(v), 2) for v in f[1]],
                               round(math.degrees(self.world.valve.angle - a0), 2)])
            self.world.step(TICK_STEPS)
            self.t += DT
            k += 1
            if fault or motion.done(self.t - t0):
                break
        self.q_d = sp.q_d.copy()
        if fault:
            self.sm.fault(fault)
        else:
            self.sm.motion_done(motion.state)
        c = out.cycle
        return dict(command=cmd, turned_deg=round(math.degrees(self.world.valve.angle - a0), 2),
                    k_x_d=round(float(c.k_x), 1), e_x_end=None if fault else round(float(c.e_x), 5),
                    e_x_peak=round(self.loop.stats.peak_e_x, 5),
                    peak_force_yz={'left': [round(float(v), 1) for v in self.loop.stats.peak_force_yz[0]],
                                   'right': [round(float(v), 1) for v in self.loop.stats.peak_force_yz[1]]},
                    fault=fault, duration=round(self.t - t0, 2), series=series)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--figs', type=float, nargs='*', default=[1.0, 4.0], help='frictions of Figs. 7/10 [Nm]')
    ap.add_argument('--sweep', type=float, nargs='*', default=[0.5, 1.5, 2.5, 3.0, 3.5, 4.5, 5.0],
                    help='frictions of the sweep [Nm] (the Figs. values are included in the summary)')
    ap.add_argument('--mapping', default='paper', choices=('paper', 'realized'))
    ap.add_argument('--eps-x', type=float, default=0.005, help='Eq. (6) dead band [m]')
    ap.add_argument('--c-x', type=float, default=100000.0, help='Eq. (6) gain [N/m per m per s]')
    ap.add_argument('--k-x-max', type=float, default=3000.0, help='Eq. (6) saturation [N/m]')
    ap.add_argument('--settle', type=float, default=2.0, help='Rotate: hold at the arc end (Eq. (6) adapts) [s]')
    ap.add_argument('--force-limit', type=float, default=30.0, help='wrist force limit, hand y/z [N]')
    ap.add_argument('--series-hz', type=float, default=20.0, help='time-series rate for Figs. 7/10 (0 = none)')
    args = ap.parse_args()

    # PyBullet's C code prints warnings on stdout: send fd 1 to stderr while simulating, so stdout is JSON only.
    sys.stdout.flush()
    stdout_fd = os.dup(1)
    os.dup2(2, 1)
    wall0 = time.perf_counter()
    frictions = list(args.figs) + [f for f in args.sweep if f not in args.figs]
    runs = []
    sim_time = 0.0
    for fr in frictions:
        r = Runner(args, fr)
        a0 = r.world.valve.angle
        phases = {}
        for cmd, angle in (('reach', math.pi / 2), ('grasp', 0.0), ('rotate', math.pi / 2), ('release', 0.0),
                           ('disengage', 0.0)):
            phases[cmd] = r.command(cmd, angle)
            if phases[cmd]['fault']:
                break
        sim_time += r.t
        rot = phases.get('rotate', {})
        res = dict(friction_torque=fr, turned_total_deg=round(math.degrees(r.world.valve.angle - a0), 2),
                   turned_rotate_deg=rot.get('turned_deg'), k_x_d=rot.get('k_x_d'), e_x_end=rot.get('e_x_end'),
                   e_x_peak=rot.get('e_x_peak'), peak_force_yz_rotate=rot.get('peak_force_yz'),
                   peak_force_yz_all=max(max(max(p['peak_force_yz']['left']), max(p['peak_force_yz']['right']))
                                         for p in phases.values()),
                   fault=next((f'{c}: {p["fault"]}' for c, p in phases.items() if p['fault']), ''),
                   series=rot.get('series', []))
        res['success'] = (not res['fault']) and abs(res['turned_total_deg'] - 90.0) <= 5.0
        if fr not in args.figs:
            res.pop('series')
        runs.append(res)
        print(f'# friction {fr} Nm: turned {res["turned_total_deg"]} deg (rotate {res["turned_rotate_deg"]}), '
              f'k_x_d {res["k_x_d"]}, e_x end {res["e_x_end"]}, peak y/z rotate {res["peak_force_yz_rotate"]}, '
              f'all phases {res["peak_force_yz_all"]}, fault {res["fault"]!r}', file=sys.stderr)
        r.world.close()
    figs = {str(fr): next(x for x in runs if x['friction_torque'] == fr) for fr in args.figs}
    lo, hi = (figs[str(min(args.figs))], figs[str(max(args.figs))]) if len(args.figs) >= 2 else (None, None)
    ok = sorted(x['friction_torque'] for x in runs if x['success'])
    summary = {
        'k_x_d_higher_for_higher_friction': bool(lo and hi and hi['k_x_d'] > lo['k_x_d']),
        'e_x_below_eps_after_adaptation': {k: v['e_x_end'] is not None and v['e_x_end'] < args.eps_x
                                           for k, v in figs.items()},
        'peak_yz_below_limit': {k: v['peak_force_yz_all'] < args.force_limit for k, v in figs.items()},
        'sweep_success': {str(x['friction_torque']): x['success'] for x in runs},
        'highest_friction_turned': ok[-1] if ok else None,
    }
    out = dict(benchmark='bench_manipulation', mapping=args.mapping, eps_x=args.eps_x, c_x_per_second=args.c_x,
               k_x_max=args.k_x_max, wrist_force_limit=args.force_limit, control_tick_s=DT,
               series_columns=['t', 'e_x', 'k_x_d', 'F_L_x', 'F_L_y', 'F_L_z', 'F_R_x', 'F_R_y', 'F_R_z',
                               'valve_deg'],
               figs_7_10=figs, sweep=[{k: v for k, v in x.items() if k != 'series'} for x in runs],
               summary=summary, wall_time_s=round(time.perf_counter() - wall0, 1), sim_time_s=round(sim_time, 2))
    sys.stdout.flush()
    os.dup2(stdout_fd, 1)
    print(json.dumps(out))


if __name__ == '__main__':
    main()
