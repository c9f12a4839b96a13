"""Benchmark: fidelity of the realized Cartesian stiffness, paper mapping vs ours ("beyond the paper").

For random arm configurations (uniform within the URDF joint limits, both arms of sim/coman.urdf) and both
stiffness profiles (Reach/Disengage: diag(200, 200, 200, 50, 50, 50) in torso, Eq. (1); Rotate:
diag(200, 100, 100, 50, 50, 50) in the hand frame, Eqs. (2)-(5)), compute the joint stiffness with
  * 'paper':    clip(diag(J^T K_d J), k_min, k_max)                 (Eq. (1)/(5)),
  * 'realized': bounded Gauss-Newton QPs in joint compliances (ProxQP) minimising the realized error, with the
                planner's direction weights (FIT_WEIGHTS_DEFAULT; ``--unweighted``: the plain error),
then the realized stiffness K_c = (J K_J^-1 J^T)^-1 (Chen & Kao, no load) and the relative Frobenius error
||K_c - K_d||_F / ||K_d||_F (full 6x6; the translational 3x3 block, which the paper's Figs. 8-9 plot, is
reported too; the errors are unweighted whatever the fit minimised), at the planner's per-joint bounds
(K_JOINT_MIN_DEFAULT / K_JOINT_MAX_DEFAULT unless ``--k-min`` / ``--k-max``). Acceptance: ours lower on >= 95 %
of the configurations; issue 20: the median error of ours <= 1.0. Prints JSON, with the median realized /
desired diagonal per direction.

    .venv/bin/python test/benchmarks/bench_core_stiffness_fidelity.py [--configs 200]
"""
from __future__ import annotations

import argparse
import json

import numpy as np

from coman_valve_ros.core.impedance import (FIT_WEIGHTS_DEFAULT, K_FIXED_DEFAULT, K_JOINT_MAX_DEFAULT,
                                            K_JOINT_MIN_DEFAULT, K_ROTATE_DEFAULT, RealizedStiffnessQP,
                                            joint_stiffness_paper, joint_stiffness_realized, realized_stiffness,
                                            rotate_jacobian, stiffness_fit_error)
from coman_valve_ros.core.kinematics import ARMS, DualArmKinematics


def stats(x: np.ndarray) -> dict:
    return {'median': round(float(np.median(x)), 4), 'p10': round(float(np.percentile(x, 10)), 4),
            'p90': round(float(np.percentile(x, 90)), 4)}


def realtime_tracking(kin: DualArmKinematics, rng: np.random.Generator, k_min: float | np.ndarray,
                      k_max: float | np.ndarray,
                      cycles: int = 2000, every: int = 100) -> dict:
    """(Unweighted.) The planner's real-time variant (one warm-started Gauss-Newton QP per 1 kHz cycle) along a
    slow random walk of both arms (about 0.3 rad/s per joint), against the converged fit every ``every`` cycles."""
    K_d = np.diag(K_FIXED_DEFAULT)
    qp = RealizedStiffnessQP(k_min, k_max, n_arms=2, iterations=1)
    lims = [kin.joint_limits(a) for a in ARMS]
    q = np.stack([lo + 0.5 * (hi - lo) for lo, hi in lims])
    step = np.stack([0.0003 * (hi - lo) for lo, hi in lims])
    ratios, e_rt_all, e_full_all, e_pap_all = [], [], [], []
    for i in range(cycles):
        q = np.clip(q + step * rng.normal(size=q.shape), [lo for lo, _ in lims], [hi for _, hi in lims])
        J = np.stack([kin.chains[a].fk(q[n])[2] for n, a in enumerate(ARMS)])
        k_rt = qp.solve(J, K_d)
        if i % every == every - 1:
            for n in range(2):
                e_rt = float(stiffness_fit_error(realized_stiffness(J[n], k_rt[n]), K_d))
                e_full = float(stiffness_fit_error(realized_stiffness(J[n], joint_stiffness_realized(
                    J[n], K_d, k_min, k_max, iterations=30)), K_d))
                e_pap = float(stiffness_fit_error(realized_stiffness(J[n], joint_stiffness_paper(
                    J[n], K_d, k_min, k_max)), K_d))
                ratios.append(e_rt / max(e_full, 1e-12))
                e_rt_all.append(e_rt)
                e_full_all.append(e_full)
                e_pap_all.append(e_pap)
    return {'cycles': cycles, 'samples': len(ratios), 'proxqp_fallback_steps': qp.fallbacks,
            'median_error_realtime': round(float(np.median(e_rt_all)), 4),
            'median_error_converged': round(float(np.median(e_full_all)), 4),
            'median_error_paper': round(float(np.median(e_pap_all)), 4),
            'realtime_over_converged_ratio': stats(np.array(ratios))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--configs', type=int, default=200, help='configurations per arm and profile')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--k-min', type=float, default=None,
                    help='one lower joint stiffness bound for every joint [Nm/rad] (default: the per-joint '
                         'K_JOINT_MIN_DEFAULT, the planner\'s)')
    ap.add_argument('--k-max', type=float, default=None, help='same for the upper bound (default K_JOINT_MAX_DEFAULT)')
    ap.add_argument('--unweighted', action='store_true', help='fit without FIT_WEIGHTS_DEFAULT (the plain error)')
    args = ap.parse_args()
    k_min = np.array(K_JOINT_MIN_DEFAULT) if args.k_min is None else args.k_min
    k_max = np.array(K_JOINT_MAX_DEFAULT) if args.k_max is None else args.k_max
    weights = None if args.unweighted else np.array(FIT_WEIGHTS_DEFAULT)
    kin = DualArmKinematics.from_urdf()
    rng = np.random.default_rng(args.seed)
    out = {'benchmark': 'core_stiffness_fidelity', 'k_min': np.broadcast_to(k_min, (7,)).tolist(),
           'k_max': np.broadcast_to(k_max, (7,)).tolist(), 'fit_weights': None if weights is None else weights.tolist(),
           'profiles': {}}
    all_p, all_r = [], []
    for profile, kd, in_hand in (('reach_torso', K_FIXED_DEFAULT, False), ('rotate_hand', K_ROTATE_DEFAULT, True)):
        K_d = np.diag(kd)
        e_p, e_r, t_p, t_r, d_p, d_r = [], [], [], [], [], []
        for arm in ARMS:
            lo, hi = kin.joint_limits(arm)
            q = rng.uniform(lo, hi, (args.configs, 7))
            _, R, J = kin.chains[arm].fk(q)
            if in_hand:
                J = rotate_jacobian(R, J)
            for n in range(args.configs):
                k_p = joint_stiffness_paper(J[n], K_d, k_min, k_max)
                k_r = joint_stiffness_realized(J[n], K_d, k_min, k_max, weights=weights)
                Kc_p, Kc_r = realized_stiffness(J[n], k_p), realized_stiffness(J[n], k_r)
                d_p.append(np.diag(Kc_p) / np.diag(K_d))
                d_r.append(np.diag(Kc_r) / np.diag(K_d))
                e_p.append(float(stiffness_fit_error(Kc_p, K_d)))
                e_r.append(float(stiffness_fit_error(Kc_r, K_d)))
                # translational 3x3 block only (what the paper's Figs. 8-9 plot)
                t_p.append(float(stiffness_fit_error(Kc_p[:3, :3], K_d[:3, :3])))
                t_r.append(float(stiffness_fit_error(Kc_r[:3, :3], K_d[:3, :3])))
        e_p, e_r = np.array(e_p), np.array(e_r)
        all_p.append(e_p)
        all_r.append(e_r)
        out['profiles'][profile] = {
            'configs': int(e_p.size), 'paper_rel_frobenius_error': stats(e_p),
            'realized_rel_frobenius_error': stats(e_r), 'ours_lower_fraction': round(float(np.mean(e_r < e_p)), 4),
            'median_improvement_factor': round(float(np.median(e_p / np.maximum(e_r, 1e-12))), 2),
            'translational_block_error_paper': stats(np.array(t_p)),
            'translational_block_error_realized': stats(np.array(t_r)),
            # median realized / desired diagonal per direction of K_d's frame (x y z, then rotations)
            'median_diagonal_ratio_paper': np.round(np.median(d_p, axis=0), 3).tolist(),
            'median_diagonal_ratio_realized': np.round(np.median(d_r, axis=0), 3).tolist()}
    out['realtime_iteration'] = realtime_tracking(kin, rng, k_min, k_max)
    e_p, e_r = np.concatenate(all_p), np.concatenate(all_r)
    frac = float(np.mean(e_r < e_p))
    out.update({'configs_total': int(e_p.size), 'median_error_paper': round(float(np.median(e_p)), 4),
                'median_error_realized': round(float(np.median(e_r)), 4),
                'ours_lower_fraction': round(frac, 4), 'pass_ours_lower_ge_95pct': frac >= 0.95,
                # issue 20: the default mapping's median relative Frobenius error at the default bounds <= 1.0
                'pass_median_error_realized_le_1': float(np.median(e_r)) <= 1.0})
    print(json.dumps(out, indent=2))


if __name__ == '__main__':
    main()
