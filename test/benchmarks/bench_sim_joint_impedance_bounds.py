#!/usr/bin/env python3
"""Joint stiffness range over which the simulated 1 kHz joint impedance is stable and passive (issue 20).

What it measures
    The pure simulation layer (``ComanWorld``, no ROS): robot standing on its fixed base, no valve, every
    torque-driven joint at the default posture with its default impedance. For each arm joint (both arms, the 7
    joints of ``names.ARM_JOINTS``) and each stiffness K [Nm/rad] of a log sweep, one trial per damping rule:

    * the world is rebuilt, settles 0.1 s, then ONE joint gets an impedance command through the same API the
      sim node uses (``ComanWorld.set_command(ImpedanceCommand)``): set-point q_d = q0 + step [rad] (the sign is
      flipped when +step would leave the URDF limits), stiffness K, damping D; every other joint keeps its
      default set-point and gains. ``--seconds`` of physics follow.
    * static stiffness: in the trials of one damping rule (``ratio`` when it runs, the best damped), after the
      step response a constant external torque tau_ext [Nm] = K x ``--static-deflection`` [rad] (at most 20 % of
      the joint's effort limit) is applied along the joint axis on the joint's child link
      (``pybullet.applyExternalTorque``, world frame, every physics step) for ``--static-seconds``; the realized
      static stiffness is tau_ext / (mean deflection over the last 0.2 s) [Nm/rad].

    The controller's K and D bounds (``WorldConfig.k_max``/``d_max``, 1000/20 at the shoulder today) are lifted
    for this benchmark, so the sweep measures the physics and the control law, not the clamp.

Damping rules (the ``D`` reported, [Nm s/rad])
    * ``default``: the sim's own rule. A command with an empty damping field keeps the joint's D, i.e. the
      sim's default per joint group (``world.DEFAULT_D``: ShSag/ShLat 4, ShYaw/Elbj 3, forearm and wrists 1),
      whatever K is.
    * ``ratio``: a fixed damping ratio, D = 2 zeta sqrt(K M_ii) with M_ii [kg m^2] the joint's diagonal entry of
      the joint-space mass matrix at the posture (link inertia + reflected rotor inertia), zeta = ``--zeta``
      (default 0.7, the planner's ``xi`` of Eq. (8); the planner's joint D is diag(J^T D_d J) with D_d from that
      ratio, i.e. about this rule, clipped to ``d_joint_max``).

How to run
    .venv/bin/python test/benchmarks/bench_sim_joint_impedance_bounds.py [--joints LShSag,RElbj]
        [--stiffness 0.1,1,10,100] [--seconds 2] [--step 0.05] [--damping default,ratio] [--zeta 0.7]
        [--static-seconds 1] [--static-deflection 0.01] [--margin 2]
    One JSON object on stdout, progress on stderr. Default run: 14 joints x 10 K x 2 rules, about 2.5 minutes
    on one core of the 2-core VM (150 s measured; ``runtime_s`` in the output).

How to read the figures (per joint, ``trials``: one entry per K and damping rule; t = 0 at the step)
    K [Nm/rad], D [Nm s/rad], M_ii [kg m^2], step_rad [rad] (signed), zeta_effective [-] = D / (2 sqrt(K M_ii)).
    final_error_rad [rad]: q - q_d averaged over the last 0.1 s. With exact gravity compensation (g(q) is
        PyBullet's own inverse dynamics of the same model) the expected static error is 0.
    converged: |final_error| <= 10 % of |step| and tail_amplitude <= 10 % of |step|.
    overshoot [-]: largest excursion beyond q_d, as a fraction of |step| (0 = none; 1 = 100 %).
    settle_s [s]: 2 % settling time (last time |q - q_d| > 2 % of |step|); null when not settled at the end.
    tail_amplitude_rad [rad]: (max q - min q) / 2 over the last 0.5 s (oscillation, or drift while still
        moving).
    stable: finite, |q - q_d| never above 3 |step|, no other torque-driven joint farther than 0.2 rad from its
        set-point (``others_max_dev_rad``), the tail not growing (max H, below, over the last 0.5 s not above
        max H over the 0.5 s before + 5 % of H just after the step; H is kinetic + spring energy, so this is an
        oscillation envelope that does not depend on the phase of a slow mode), and no limit_cycle.
    limit_cycle: the last 0.5 s oscillate (>= 4 velocity reversals) with tail_amplitude above 2 % of |step|: a
        sustained oscillation, e.g. the torque saturating at very high K (H overstates the stored energy then,
        so the energy figures alone do not see it).
    energy_growth [-]: storage H = 1/2 qd^T M(q) qd + sum_i 1/2 K_i (q_ref,i - q_i)^2 over all 39 joints (the
        gravity potential is cancelled by the gravity compensation); (max H after the step - H just after the
        step) / H just after the step. A passive closed loop has H non-increasing: 0 (or tiny) is passive.
    last_second_dH_J [J]: H(end) - H(end - 1 s); <= 0 for a passive loop.
    passive: energy_growth <= 0.05 and last_second_dH_J <= 0.05 H just after the step (+1e-9 J numerical floor).
    saturated: the stepped joint's torque hit its effort limit at some step (large K x step).
    realized_static_K [Nm/rad] (the static-test rule only, else null), static_ratio [-] = realized / commanded,
        static_settled: the deflection moved less than 2 % over the last 0.2 s (otherwise realized_static_K is an
        upper bound: the joint was still yielding).
    In ``summary``, static_ratio_median_settled [-] and static_K_within_10pct [Nm/rad] (the K whose settled
        realized static stiffness is within 10 % of the commanded one) sum the static test up.
    Summary per joint and damping rule (``summary``): lowest_stable_passive_K / highest_stable_passive_K
        [Nm/rad] (the contiguous run of stable and passive trials around the joint's default K),
        lowest_converged_K / highest_converged_K (same, also converged within ``--seconds``), and the margin
        rule: k_joint_min = margin x lowest converged K, k_joint_max = highest converged K / margin (a factor
        ``--margin``, default 2, away from the last good point of the sweep; the true boundary lies between two
        sweep points, so with a log sweep the bound is conservative by up to one sweep ratio more). When the
        lowest K of the sweep already passes, the real boundary is lower than measured (``lower_edge_open``);
        likewise ``upper_edge_open`` at the top.
    machine: load average before/after, cpu count; runtime_s [s] wall, cpu_s [s] of this process.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time

import numpy as np
import pybullet as pb

DEFAULT_STIFFNESS = (0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0, 3000.0)
SETTLE_PRE_S = 0.1            # [s] rest before the step
ENERGY_EVERY = 5              # physics steps between energy samples (the mass matrix costs ~40 us)
CONVERGED_FRAC = 0.10         # of |step|
SETTLE_FRAC = 0.02            # of |step|
BOUND_FRAC = 3.0              # |q - q_d| above this many |step|: unstable
OTHERS_MAX_DEV = 0.2          # [rad] another joint this far from its set-point: unstable
PASSIVE_TOL = 0.05            # of H just after the step
ENERGY_FLOOR = 1e-9           # [J]
STATIC_EFFORT_FRAC = 0.2      # external torque at most this fraction of the effort limit


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    from coman_valve_ros import names
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--joints', default=','.join((*names.ARM_JOINTS['left'], *names.ARM_JOINTS['right'])),
                    help='comma list of arm joints')
    ap.add_argument('--stiffness', default=','.join(f'{k:g}' for k in DEFAULT_STIFFNESS),
                    help='comma list of K [Nm/rad]')
    ap.add_argument('--seconds', type=float, default=2.0, help='physics after the step [s]')
    ap.add_argument('--step', type=float, default=0.05, help='set-point step [rad]')
    ap.add_argument('--damping', default='default,ratio', help="comma list of damping rules: default, ratio")
    ap.add_argument('--zeta', type=float, default=0.7, help='damping ratio of the ratio rule [-]')
    ap.add_argument('--static-seconds', type=float, default=1.0, help='external torque duration [s] (0: skip)')
    ap.add_argument('--static-deflection', type=float, default=0.01, help='target static deflection [rad]')
    ap.add_argument('--margin', type=float, default=2.0, help='factor between the last good K and the bound [-]')
    a = ap.parse_args(argv)
    a.joints = [j.strip() for j in a.joints.split(',') if j.strip()]
    a.stiffness = sorted(float(k) for k in a.stiffness.split(',') if k.strip())
    a.damping = [d.strip() for d in a.damping.split(',') if d.strip()]
    bad = [d for d in a.damping if d not in ('default', 'ratio')]
    if bad or not a.damping:
        ap.error(f'unknown damping rule(s) {bad}')
    if a.seconds < 1.0 or a.step == 0.0 or min(a.stiffness, default=-1.0) <= 0.0:
        ap.error('need --seconds >= 1, --step != 0 and positive stiffness values')
    return a


def make_world():
    """World without valve, with the controller's K/D upper bounds lifted (the sweep is not clamped)."""
    from coman_valve_ros.simulation.world import DEFAULT_D_MAX, DEFAULT_K_MAX, ComanWorld, WorldConfig
    cfg = WorldConfig(valve=None, k_max={g: 1e9 for g in DEFAULT_K_MAX}, d_max={g: 1e9 for g in DEFAULT_D_MAX})
    return ComanWorld(cfg)


class Probe:
    """Reads one joint, the other torque-driven joints and the storage H of the whole robot per physics step."""

    def __init__(self, world, joint: str) -> None:
        from coman_valve_ros.simulation.world import TORQUE_JOINTS
        self.w = world
        self.ci = TORQUE_JOINTS.index(joint)                   # controller index
        self.ri = world.rev_joints.index(joint)                # index among the 39 revolute joints
        self.others = np.array([world.tq_sel[i] for i in range(len(TORQUE_JOINTS)) if i != self.ci])

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        st = pb.getJointStates(self.w.robot, self.w.rev_ids, physicsClientId=self.w.cid)
        q_list = [s[0] for s in st]
        q, qd = np.array(q_list), np.array([s[1] for s in st])
        # the same hand-over as ComanWorld.joint_state(): the next step() starts from this read, not a second one
        self.w._states_read = (self.w.steps, q_list, q, qd)
        return q, qd

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        return np.array(pb.calculateMassMatrix(self.w.robot, q.tolist(), physicsClientId=self.w.cid))

    def energy(self, q: np.ndarray, qd: np.ndarray) -> float:
        """H = 1/2 qd^T M qd + sum 1/2 K (q_ref - q)^2 [J] with the fused law's gains and set-points."""
        e = self.w._qref_all - q
        return float(0.5 * qd @ self.mass_matrix(q) @ qd + 0.5 * np.sum(self.w._k_all * e * e))

    def others_dev(self, q: np.ndarray) -> float:
        return float(np.max(np.abs(q[self.others] - self.w._qref_all[self.others])))


def step_command(joint: str, q_d: float, k: float, d: float | None):
    from coman_valve_ros.simulation.impedance import ImpedanceCommand
    e = np.zeros(0)
    return ImpedanceCommand(names=[joint], position=np.array([q_d]), velocity=e, stiffness=np.array([k]),
                            damping=e if d is None else np.array([d]), effort=e)


def signed_step(world, joint: str, q0: float, step: float) -> float:
    lo, hi = world.limits[joint]
    return step if lo + 0.02 <= q0 + step <= hi - 0.02 else -step


def run_step(world, joint: str, k: float, rule: str, args: argparse.Namespace) -> tuple[dict, dict]:
    """One step trial; returns (trace, trial fields). The world is left running at the stepped set-point."""
    from coman_valve_ros.simulation.world import ResetOptions
    world.reset(ResetOptions(valve=None))
    pr = Probe(world, joint)
    world.step(int(round(SETTLE_PRE_S / world.dt)))
    q, _ = pr.read()
    q0 = float(q[pr.ri])
    m_ii = float(pr.mass_matrix(q)[pr.ri, pr.ri])
    d = None if rule == 'default' else 2.0 * args.zeta * math.sqrt(k * m_ii)
    s = signed_step(world, joint, q0, args.step)
    rep = world.set_command(step_command(joint, q0 + s, k, d))
    d_used = float(world.controller.d[pr.ci])
    n = int(round(args.seconds / world.dt))
    qs, hs, others, sat = np.empty(n), [], 0.0, False
    lim = world.effort_limit[joint]
    for i in range(n):
        world.step(1)
        q, qd = pr.read()
        qs[i] = q[pr.ri]
        sat = sat or abs(world._tau_all[pr.ri]) >= lim * (1.0 - 1e-9)
        others = max(others, pr.others_dev(q)) if np.all(np.isfinite(q)) else math.inf
        if i % ENERGY_EVERY == 0 or i == n - 1:
            hs.append((i, pr.energy(q, qd)))
    fields = {'K': k, 'D': d_used, 'M_ii': m_ii, 'step_rad': s, 'zeta_effective': d_used / (2 * math.sqrt(k * m_ii)),
              'clamped': rep.any(), 'saturated': bool(sat), 'others_max_dev_rad': others}
    return {'q': qs, 'q_d': q0 + s, 'step': s, 'H': hs, 'dt': world.dt, 'probe': pr}, fields


def response_metrics(tr: dict) -> dict:
    """Convergence, overshoot, settling and tail figures of a step trace."""
    q, q_d, s, dt = tr['q'], tr['q_d'], abs(tr['step']), tr['dt']
    if not np.all(np.isfinite(q)):
        return {'final_error_rad': None, 'converged': False, 'overshoot': None, 'settle_s': None,
                'tail_amplitude_rad': None, 'bounded': False}
    e = q - q_d
    sign = math.copysign(1.0, tr['step'])
    n_tail, n_fin = int(round(0.5 / dt)), int(round(0.1 / dt))
    amp = 0.5 * float(np.ptp(q[-n_tail:]))
    final = float(np.mean(e[-n_fin:]))
    out = np.flatnonzero(np.abs(e) > SETTLE_FRAC * s)
    settled = out.size == 0 or out[-1] < len(e) - 1
    # a sustained oscillation (e.g. a saturation limit cycle): tail above the 2 % band, >= 4 velocity reversals
    dq = np.diff(q[-n_tail:])
    reversals = int(np.count_nonzero(np.signbit(dq[1:]) != np.signbit(dq[:-1])))
    limit_cycle = amp > SETTLE_FRAC * s and reversals >= 4
    return {'final_error_rad': final,
            'converged': bool(abs(final) <= CONVERGED_FRAC * s and amp <= CONVERGED_FRAC * s),
            'overshoot': max(0.0, float(np.max(sign * e)) / s),
            'settle_s': (float((out[-1] + 1) * dt) if out.size else 0.0) if settled else None,
            'tail_amplitude_rad': amp, 'limit_cycle': bool(limit_cycle),
            'bounded': bool(float(np.max(np.abs(e))) <= BOUND_FRAC * s)}


def energy_metrics(tr: dict, seconds: float) -> dict:
    """Passivity (H never above its value just after the step, and not rising over the last second) and the
    tail envelope (max H over the last 0.5 s not above that of the 0.5 s before: a phase-free oscillation
    envelope, H being kinetic + spring energy)."""
    hs = tr['H']
    h = np.array([v for _, v in hs])
    idx = np.array([i for i, _ in hs])
    if not np.all(np.isfinite(h)):
        return {'energy_growth': None, 'last_second_dH_J': None, 'H0_J': None, 'passive': False,
                'tail_growing': True}
    h0 = float(h[0])
    tol = PASSIVE_TOL * h0 + ENERGY_FLOOR
    growth = (float(np.max(h)) - h0) / max(h0, ENERGY_FLOOR)
    n_half = int(round(0.5 / tr['dt']))
    j1 = int(np.searchsorted(idx, idx[-1] - 2 * n_half)) if seconds >= 1.0 else 0
    j2 = int(np.searchsorted(idx, idx[-1] - n_half))
    dh = float(h[-1] - h[j1])
    growing = float(np.max(h[j2:])) > float(np.max(h[j1:j2 + 1])) + tol
    return {'energy_growth': growth, 'last_second_dH_J': dh, 'H0_J': h0,
            'passive': bool(growth <= PASSIVE_TOL and dh <= tol), 'tail_growing': bool(growing)}


def static_test(world, joint: str, k: float, tr: dict, args: argparse.Namespace) -> dict:
    """Constant external torque along the joint axis on the child link; realized K = tau / steady deflection."""
    pr = tr['probe']
    li = world.joint_index[joint]
    axis = np.array(pb.getJointInfo(world.robot, li, physicsClientId=world.cid)[13], dtype=float)
    axis /= np.linalg.norm(axis)
    tau = min(k * args.static_deflection, STATIC_EFFORT_FRAC * world.effort_limit[joint])
    n, n_avg = int(round(args.static_seconds / world.dt)), int(round(0.2 / world.dt))
    base = float(np.mean(tr['q'][-n_avg:]))
    qs = np.empty(n)
    for i in range(n):
        orn = pb.getLinkState(world.robot, li, computeForwardKinematics=True, physicsClientId=world.cid)[5]
        r = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        pb.applyExternalTorque(world.robot, li, (tau * (r @ axis)).tolist(), pb.WORLD_FRAME,
                               physicsClientId=world.cid)
        world.step(1)
        qs[i] = pr.read()[0][pr.ri]
    defl = float(np.mean(qs[-n_avg:])) - base
    late = qs[-n_avg:] - base
    settled = bool(np.isfinite(defl) and abs(late[-1] - late[0]) <= 0.02 * abs(defl))
    ok = math.isfinite(defl) and abs(defl) > 1e-12
    return {'static_torque_Nm': tau, 'static_deflection_rad': defl,
            'realized_static_K': tau / defl if ok else None,
            'static_ratio': tau / defl / k if ok else None, 'static_settled': settled}


def run_joint(world, joint: str, args: argparse.Namespace) -> list[dict]:
    static_rule = 'ratio' if 'ratio' in args.damping else args.damping[0]
    trials = []
    for rule in args.damping:
        for k in args.stiffness:
            tr, fields = run_step(world, joint, k, rule, args)
            res = {'rule': rule, **fields, **response_metrics(tr), **energy_metrics(tr, args.seconds)}
            res['stable'] = bool(res.pop('bounded') and not res.pop('tail_growing') and not res['limit_cycle']
                                 and res['others_max_dev_rad'] <= OTHERS_MAX_DEV)
            if rule == static_rule and args.static_seconds > 0 and res['stable']:
                res.update(static_test(world, joint, k, tr, args))
            else:
                res.update({'realized_static_K': None, 'static_ratio': None, 'static_settled': None})
            trials.append(res)
            print(f"{joint:14s} {rule:7s} K={k:8.3g} D={res['D']:8.3g} stable={res['stable']} "
                  f"passive={res['passive']} conv={res['converged']} settle={res['settle_s']} "
                  f"Kstat={res['realized_static_K']}", file=sys.stderr)
    return trials


def contiguous_range(ks: list[float], good: list[bool], anchor: float) -> tuple[float | None, float | None]:
    """Lowest and highest K of the run of good trials containing the sweep point nearest ``anchor``."""
    if not any(good):
        return None, None
    order = np.argsort(np.abs(np.log(np.array(ks)) - math.log(anchor)))
    start = next((int(i) for i in order if good[int(i)]), None)
    lo = hi = start
    while lo > 0 and good[lo - 1]:
        lo -= 1
    while hi < len(ks) - 1 and good[hi + 1]:
        hi += 1
    return ks[lo], ks[hi]


def summarize(joint: str, trials: list[dict], args: argparse.Namespace) -> dict:
    from coman_valve_ros.simulation.world import DEFAULT_K, _suffix
    anchor = DEFAULT_K[_suffix(joint)]
    out = {}
    for rule in args.damping:
        rows = [t for t in trials if t['rule'] == rule]
        ks = [t['K'] for t in rows]
        sp = [t['stable'] and t['passive'] for t in rows]
        cv = [a and t['converged'] for a, t in zip(sp, rows)]
        lo_sp, hi_sp = contiguous_range(ks, sp, anchor)
        lo_cv, hi_cv = contiguous_range(ks, cv, anchor)
        out[rule] = {
            'lowest_stable_passive_K': lo_sp, 'highest_stable_passive_K': hi_sp,
            'lowest_converged_K': lo_cv, 'highest_converged_K': hi_cv,
            'margin_rule': f'k_joint_min = {args.margin:g} x lowest converged K, '
                           f'k_joint_max = highest converged K / {args.margin:g}',
            'k_joint_min': None if lo_cv is None else args.margin * lo_cv,
            'k_joint_max': None if hi_cv is None else hi_cv / args.margin,
            'lower_edge_open': bool(lo_cv is not None and lo_cv == ks[0]),
            'upper_edge_open': bool(hi_cv is not None and hi_cv == ks[-1]),
            'default_K': anchor,
            'D_at_k_joint_min': next((t['D'] for t in rows if lo_cv is not None and t['K'] == lo_cv), None)}
        st = [t for t in rows if t['static_settled']]
        if st:
            out[rule]['static_ratio_median_settled'] = float(np.median([t['static_ratio'] for t in st]))
            out[rule]['static_K_within_10pct'] = [t['K'] for t in st if abs(t['static_ratio'] - 1.0) <= 0.1]
    return out


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    t0, c0, load0 = time.monotonic(), time.process_time(), os.getloadavg()
    # PyBullet's C code prints warnings on fd 1: keep stdout for the JSON object
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    joints, summary = {}, {}
    world = make_world()
    try:
        unknown = [j for j in args.joints if j not in world.rev_joints]
        if unknown:
            print(f'unknown joints {unknown}', file=sys.stderr)
            return 2
        for j in args.joints:
            joints[j] = run_joint(world, j, args)
            summary[j] = summarize(j, joints[j], args)
    finally:
        world.close()
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
    result = {
        'benchmark': 'sim_joint_impedance_bounds',
        'settings': {'joints': args.joints, 'stiffness_Nm_per_rad': args.stiffness, 'seconds': args.seconds,
                     'step_rad': args.step, 'damping_rules': args.damping, 'zeta': args.zeta,
                     'static_seconds': args.static_seconds, 'static_deflection_rad': args.static_deflection,
                     'margin': args.margin, 'physics_hz': 1.0 / world.dt},
        'summary': summary, 'joints': joints,
        'machine': {'cpus': os.cpu_count(), 'load_avg_before': load0, 'load_avg_after': os.getloadavg(),
                    'python': platform.python_version()},
        'runtime_s': time.monotonic() - t0, 'cpu_s': time.process_time() - c0}
    print(json.dumps(result, indent=1, default=float))
    return 0


if __name__ == '__main__':
    sys.exit(main())
