"""Benchmark: one full impedance-planning cycle for both arms (paper's 1 kHz budget).

A cycle = joint-state update, kinematics + both Jacobians, stiffness mapping (paper Eq. (1)/(5) or the
realized fit), update law Eq. (6), damping Eqs. (7)-(8) with the Cartesian inertia, realized stiffness with
the measured wrench. The configuration follows a slow random walk (as in a real control loop, so warm starts
are representative). Prints JSON. Target: median <= 100 us, p99 <= 300 us per mapping.

This VM shares its host: for seconds at a time everything runs 1.5-2x slower (other VMs' load; thread CPU
time grows with it, so it is not preemption inside the guest). The cases therefore run interleaved, a block of
cycles each per round, and a fixed numpy probe times each round: the JSON gives the overall figures (what a
1 kHz loop here would see) and those of the quiet rounds (probe within 15 % of its best: the code's own cost).

The cycle's numeric core (Eq. (1)/(5), Eqs. (7)-(8), realized stiffness, the realized fit's evaluation and
KKT test) runs in the compiled kernel ``core/_cycle_kernel.c`` when it is built (``backend`` in the JSON);
``--backend numpy`` measures the numpy reference path instead.

With the default joint stiffness bounds (10..1000 Nm/rad) the realized fit has every joint at a bound at this
posture (as at 196 of 200 random left-arm postures for the Reach profile: the arm is stiffer than K_d even with
the softest joints), so its real-time iteration mostly stops at the KKT test. The extra cases 'realized' with
k_min = 1 Nm/rad have 6 of 7 joints free per arm: every cycle then solves the step QP (active set) and runs
the line search.

    .venv/bin/python test/benchmarks/bench_core_speed.py [--cycles 5000] [--backend numpy]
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


class Case:
    """One benchmark case: its own kinematics, planner and random walk (so the interleaved cases do not share
    warm starts)."""

    def __init__(self, mapping: str, phase: str, seed: int = 0, k_min: float | None = None,
                 backend: str = 'auto', node_config: bool = False) -> None:
        kin = DualArmKinematics.from_urdf()
        # Fixed Eq. (6) inputs, so that the figures stay comparable over time (ImpedanceConfig's defaults until
        # 2026-12-22); node_config: the node's defaults (config/impedance.yaml), under which this 1 cm task
        # error adapts k_x up to 3000 N/m, and the realized fit then steps every cycle.
        fixed = {} if node_config else {'eps_x': 0.01, 'c_x_per_s': 2000.0, 'k_x_max': 1000.0, 'd_max': 100.0}
        config = ImpedanceConfig(mapping=mapping, backend=backend, **fixed)
        self.node_config = node_config
        if k_min is not None:
            config.k_min = k_min
        self.mapping, self.phase = mapping, phase
        self.planner = ImpedancePlanner(kin, config)
        self.rng = np.random.default_rng(seed)
        self.joint_names = list(kin.joint_names) + ['LSoftHandSynergy', 'RSoftHandSynergy']  # as in joint_states
        self.q = np.zeros(len(self.joint_names))
        idx = {n: i for i, n in enumerate(self.joint_names)}
        for arm, s in (('left', 1.0), ('right', -1.0)):
            for n, v in zip(names.ARM_JOINTS[arm], (-0.3, 0.1 * s, 0.0, -1.4, 0.0, 0.0, 0.0)):
                self.q[idx[n]] = v
        kin.update_positions(self.joint_names, self.q)
        p, R, _ = kin.hands()
        self.desired = {a: (p[i] + 0.01 * R[i][:, 0], R[i]) for i, a in enumerate(ARMS)}
        self.wrench = {a: np.array([1.0, -2.0, -5.0, 0.1, 0.0, 0.2]) for a in ARMS}
        self.planner.reset_adaptation()
        self.wall: list[np.ndarray] = []    # per block [s]
        self.cpu: list[np.ndarray] = []

    def block(self, cycles: int) -> None:
        wall, cpu = np.empty(cycles), np.empty(cycles)
        q, planner, rng = self.q, self.planner, self.rng
        for i in range(cycles):
            q[:31] += rng.normal(scale=2e-4, size=31)          # ~0.2 rad/s of joint motion at 1 kHz
            c0 = time.thread_time_ns()
            t0 = time.perf_counter()
            planner.cycle((self.joint_names, q), self.phase, self.desired, self.wrench)
            wall[i] = time.perf_counter() - t0
            cpu[i] = (time.thread_time_ns() - c0) * 1e-9
        self.wall.append(wall)
        self.cpu.append(cpu)


def reference_block(n: int = 200) -> float:
    """Median time [us] of a fixed numpy workload (a batched 6x6 eigh and inverse, about what a cycle calls):
    a probe of how fast this machine runs Python + numpy right now (its slow phases are other VMs' load)."""
    a = np.random.default_rng(0).normal(size=(2, 6, 6))
    a = a @ a.transpose(0, 2, 1) + np.eye(6)
    ts = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        np.linalg.eigh(a)
        np.linalg.inv(a)
        ts[i] = time.perf_counter() - t0
    return float(np.median(ts)) * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--cycles', type=int, default=5000, help='cycles per case')
    ap.add_argument('--block', type=int, default=250, help='cycles per case per round (cases are interleaved)')
    ap.add_argument('--backend', choices=('auto', 'c', 'numpy'), default='auto',
                    help="the cycle's numeric core: the compiled kernel (c, the default when built) or numpy")
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    cases = [Case(m, ph, backend=args.backend) for m in ('paper', 'realized') for ph in ('reach', 'rotate')]
    cases += [Case('realized', ph, k_min=1.0, backend=args.backend) for ph in ('reach', 'rotate')]
    cases += [Case('realized', 'rotate', backend=args.backend, node_config=True)]
    rounds = max(2, -(-args.cycles // args.block))
    ref = []
    # Round-robin: every case runs one block per round, so the machine's slow and fast phases (seconds long on
    # this shared VM) fall on all cases alike instead of on whichever case happened to run then.
    for _ in range(rounds):
        ref.append(reference_block())
        for c in cases:
            c.block(args.block)
    ref_arr = np.array(ref[1:])
    quiet = ref_arr <= 1.15 * ref_arr.min()          # rounds in which the probe ran within 15 % of its best
    targets = {'median_us': 100.0, 'p99_us': 300.0}

    def r(x: float) -> float:
        return round(float(x), 1)
    results = []
    for c in cases:
        t = np.concatenate(c.wall[1:]) * 1e6        # drop the warm-up round
        cp = np.concatenate(c.cpu[1:]) * 1e6
        blocks = np.array([np.median(b) for b in c.wall[1:]]) * 1e6
        tq = np.concatenate([b for b, q in zip(c.wall[1:], quiet) if q]) * 1e6
        out = {'mapping': c.mapping, 'phase': c.phase, 'k_min': c.planner.config.k_min, 'backend': c.planner.backend,
               'node_config': c.node_config,
               'cycles': int(t.size),
               'median_us': r(np.median(t)), 'p99_us': r(np.percentile(t, 99)), 'mean_us': r(t.mean()),
               'min_us': r(t.min()), 'cpu_median_us': r(np.median(cp)), 'cpu_p99_us': r(np.percentile(cp, 99)),
               'block_median_us_min_median_max': [r(blocks.min()), r(np.median(blocks)), r(blocks.max())],
               'quiet_rounds_median_us': r(np.median(tq)), 'quiet_rounds_p99_us': r(np.percentile(tq, 99))}
        if c.planner._qp is not None:  # how the realized fit's steps were solved
            out['proxqp_fallback_steps'] = c.planner._qp.fallbacks
        results.append(out)

    def key(r: dict) -> str:
        suffix = '' if r['k_min'] == ImpedanceConfig.k_min else f"/k_min={r['k_min']:g}"
        return f"{r['mapping']}/{r['phase']}{suffix}" + ('/node_config' if r['node_config'] else '')
    out = {'benchmark': 'core_speed', 'targets': targets, 'results': results,
           'meets_targets': {key(r): r['median_us'] <= 100.0 and r['p99_us'] <= 300.0 for r in results},
           'meets_targets_quiet_rounds': {key(r): r['quiet_rounds_median_us'] <= 100.0
                                          and r['quiet_rounds_p99_us'] <= 300.0 for r in results},
           # machine state: probe time per round [us] and how many rounds were quiet
           'probe_us_min_median_max': [r(ref_arr.min()), r(np.median(ref_arr)), r(ref_arr.max())],
           'quiet_rounds': [int(quiet.sum()), int(quiet.size)],
           'loadavg_1min': [round(load0, 2), round(os.getloadavg()[0], 2)], 'cpu_count': os.cpu_count()}
    print(json.dumps(out, indent=2))


if __name__ == '__main__':
    main()
