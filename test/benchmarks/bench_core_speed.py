"""Benchmark: one full impedance-planning cycle for both arms (paper's 1 kHz budget).

A cycle = joint-state update, kinematics + both Jacobians, stiffness mapping (paper Eq. (1)/(5) or the
realized fit), update law Eq. (6), damping Eqs. (7)-(8) with the Cartesian inertia, realized stiffness with
the measured wrench. The configuration follows a slow random walk (as in a real control loop, so warm starts
are representative). Prints JSON. Target: median <= 100 us, p99 <= 300 us per mapping.

With the default joint stiffness bounds (10..1000 Nm/rad) the realized fit has every joint at a bound at this
posture (as at 196 of 200 random left-arm postures for the Reach profile: the arm is stiffer than K_d even with
the softest joints), so its real-time iteration mostly stops at the KKT test. The extra cases 'realized' with
k_min = 1 Nm/rad have 6 of 7 joints free per arm: every cycle then solves the step QP (active set) and runs
the line search.

    .venv/bin/python test/benchmarks/bench_core_speed.py [--cycles 5000]
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from coman_valve_ros import names
from coman_valve_ros.core.impedance import ImpedanceConfig, ImpedancePlanner
from coman_valve_ros.core.kinematics import ARMS, DualArmKinematics


def run(mapping: str, phase: str, cycles: int, seed: int = 0, k_min: float | None = None) -> dict:
    kin = DualArmKinematics.from_urdf()
    config = ImpedanceConfig(mapping=mapping) if k_min is None else ImpedanceConfig(mapping=mapping, k_min=k_min)
    planner = ImpedancePlanner(kin, config)
    rng = np.random.default_rng(seed)
    joint_names = list(kin.joint_names) + ['LSoftHandSynergy', 'RSoftHandSynergy']  # as in joint_states
    q = np.zeros(len(joint_names))
    idx = {n: i for i, n in enumerate(joint_names)}
    for arm, s in (('left', 1.0), ('right', -1.0)):
        for n, v in zip(names.ARM_JOINTS[arm], (-0.3, 0.1 * s, 0.0, -1.4, 0.0, 0.0, 0.0)):
            q[idx[n]] = v
    kin.update_positions(joint_names, q)
    p, R, _ = kin.hands()
    desired = {a: (p[i] + 0.01 * R[i][:, 0], R[i]) for i, a in enumerate(ARMS)}
    wrench = {a: np.array([1.0, -2.0, -5.0, 0.1, 0.0, 0.2]) for a in ARMS}
    planner.reset_adaptation()
    times = np.empty(cycles)
    cpu = np.empty(cycles)
    for i in range(cycles):
        q[:31] += rng.normal(scale=2e-4, size=31)          # ~0.2 rad/s of joint motion at 1 kHz
        c0 = time.thread_time_ns()
        t0 = time.perf_counter()
        planner.cycle((joint_names, q), phase, desired, wrench)
        times[i] = time.perf_counter() - t0
        cpu[i] = (time.thread_time_ns() - c0) * 1e-9
    t = times[cycles // 10:] * 1e6                           # drop warm-up
    c = cpu[cycles // 10:] * 1e6

    def r(x: float) -> float:
        return round(float(x), 1)
    # wall clock = what a 1 kHz loop sees; thread CPU time excludes preemption by other processes on a busy
    # machine (both reported so a loaded host does not hide or fake the cost of the code itself).
    out = {'mapping': mapping, 'phase': phase, 'k_min': planner.config.k_min, 'cycles': int(t.size),
           'median_us': r(np.median(t)), 'p99_us': r(np.percentile(t, 99)), 'mean_us': r(t.mean()),
           'min_us': r(t.min()), 'cpu_median_us': r(np.median(c)), 'cpu_p99_us': r(np.percentile(c, 99))}
    if planner._qp is not None:  # how the realized fit's steps were solved
        out['proxqp_fallback_steps'] = planner._qp.fallbacks
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--cycles', type=int, default=5000)
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    results = [run(m, ph, args.cycles) for m in ('paper', 'realized') for ph in ('reach', 'rotate')]
    results += [run('realized', ph, args.cycles, k_min=1.0) for ph in ('reach', 'rotate')]
    targets = {'median_us': 100.0, 'p99_us': 300.0}

    def key(r: dict) -> str:
        suffix = '' if r['k_min'] == ImpedanceConfig.k_min else f"/k_min={r['k_min']:g}"
        return f"{r['mapping']}/{r['phase']}{suffix}"
    out = {'benchmark': 'core_speed', 'targets': targets, 'results': results,
           'meets_targets': {key(r): r['median_us'] <= 100.0 and r['p99_us'] <= 300.0 for r in results},
           'loadavg_1min': [round(load0, 2), round(os.getloadavg()[0], 2)], 'cpu_count': os.cpu_count()}
    print(json.dumps(out, indent=2))


if __name__ == '__main__':
    main()
