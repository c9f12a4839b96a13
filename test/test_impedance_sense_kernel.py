"""The impedance loop's compiled sensing (core/_sense_kernel.c) against its numpy/Pinocchio reference.

The compiled path computes the hand kinematics from the arm chains, re-expresses the F/T readings at the hands
and runs the safety checks (force median + low-pass, peaks, efforts) in one call; backend 'numpy' runs the
Pinocchio and numpy code of ImpedanceLoop. Both must give the same commands, filter states and faults.
"""
from __future__ import annotations

import numpy as np
import pytest

from coman_valve_ros import names
from coman_valve_ros.core import cycle_kernel
from coman_valve_ros.core.errors import NonFiniteInput
from coman_valve_ros.core.impedance import ImpedanceConfig
from coman_valve_ros.core.kinematics import ARMS, DualArmKinematics
from coman_valve_ros.manipulation.impedance_loop import (ARM_JOINTS, K_JOINT_MAX, K_JOINT_MIN, ImpedanceLoop,
                                                         JointPositions, SafetyLimits, Targets)
from coman_valve_ros.simulation.world import DEFAULT_POSTURE

Q0 = np.array([DEFAULT_POSTURE[j] for j in ARM_JOINTS])
JS_NAMES = [*names.ROBOT_JOINTS, *names.HAND_SYNERGY_JOINTS.values()]


def _loop(backend: str, limits: SafetyLimits | None = None, mapping: str = 'realized') -> ImpedanceLoop:
    cfg = ImpedanceConfig(k_min=np.array(K_JOINT_MIN), k_max=np.array(K_JOINT_MAX), mapping=mapping, backend=backend)
    return ImpedanceLoop(DualArmKinematics.from_urdf(), cfg, limits)


def _joint_states(q14: np.ndarray) -> JointPositions:
    q = dict.fromkeys(JS_NAMES, 0.0) | {j: DEFAULT_POSTURE[j] for j in JS_NAMES if j in DEFAULT_POSTURE}
    q.update(zip(ARM_JOINTS, q14))
    return JointPositions(JS_NAMES, np.array([q[j] for j in JS_NAMES]))


def _targets(kin: DualArmKinematics, q14: np.ndarray, phase: str, t: float, offset: float) -> Targets:
    des = {}
    for k, a in enumerate(ARMS):
        p, R, _ = kin.chains[a].fk(q14[7 * k:7 * k + 7])
        des[a] = (p + offset * R[:, 0], R)
    return Targets.build(list(ARM_JOINTS), list(q14), [0.0] * 14, des, phase, t)


def test_sense_kernel_is_built_in_this_checkout() -> None:
    assert cycle_kernel.load_planner_sense() is not None, cycle_kernel.UNAVAILABLE_REASON
    assert _loop('auto').sense_backend == 'c'
    assert _loop('numpy').sense_backend == 'numpy'
    # a median window longer than the kernel's runs the numpy checks with the compiled planner core
    long = _loop('auto', SafetyLimits(median_window=cycle_kernel.SENSE_MAX_WINDOW + 1))
    assert long.sense_backend == 'numpy' and long.planner.backend == 'c'


def test_kinematics_and_wrenches_match_pinocchio() -> None:
    """Hands (torso and hand-frame Jacobians) and the sensor wrench at the hands, 200 random configurations."""
    rng = np.random.default_rng(7)
    loop = _loop('auto')
    kin = loop.kin
    lo = np.concatenate([kin.joint_limits(a)[0] for a in ARMS])
    hi = np.concatenate([kin.joint_limits(a)[1] for a in ARMS])
    b = loop._sense_buf
    for i in range(200):
        q = rng.uniform(lo, hi)
        W = rng.normal(0.0, 20.0, (2, 6))
        local = i % 2
        kin.update(dict(zip(ARM_JOINTS, q)))
        p_ref, R_ref, J_ref = kin.hands(bool(local))
        hw_ref = kin.sensor_wrenches_to_hands(W[0], W[1])
        b['q'][:], b['W'][...] = q, W
        flags = loop._sense(b['chains_ptr'], b['q_ptr'], local, b['ft_ptr'], b['W_ptr'], b['hist_ptr'],
                            len(loop._force_hist), i, 1.0, 1e9, b['filt_ptr'], loop.stats.peak_force_yz.ctypes.data,
                            None, b['effort_limit_ptr'], b['J_ptr'], b['out_ptr'])
        assert flags == 0
        p, R = b['hands']
        np.testing.assert_allclose(p, p_ref, atol=1e-12)
        np.testing.assert_allclose(R, R_ref, atol=1e-12)
        np.testing.assert_allclose(loop.planner.jacobians, J_ref, atol=1e-12)
        for k, a in enumerate(ARMS):
            np.testing.assert_allclose(b['hand_wrench'][a], hw_ref[a], atol=1e-10)
            np.testing.assert_allclose(b['fh'][k], R_ref[k].T @ hw_ref[a][:3], atol=1e-10)


@pytest.mark.parametrize('mapping', ['realized', 'paper'])
def test_loop_agrees_between_backends(mapping: str) -> None:
    """A reach, then a rotate in which the wrist force grows until it trips (during Rotate: the Jacobians go back
    to torso for the hold), the hold handshake and a new reach with an effort overload; efforts, wrenches and
    configurations vary every cycle, the median window fills (even and odd counts)."""
    rng = np.random.default_rng(11)
    lim = SafetyLimits(wrist_force_limit=30.0, force_filter=0.01, median_window=4, effort_duration=0.004)
    loops = {b: _loop(b, lim, mapping) for b in ('auto', 'numpy')}
    assert loops['auto'].sense_backend == 'c'
    eff_lim = loops['numpy'].effort_limit
    t, trips = 0.0, {b: [] for b in loops}
    script = [('reach', 40, 5.0, 0.2), ('rotate', 80, None, 0.2), ('hold', 60, 0.0, 0.2), ('reach', 30, 0.0, 1.2)]
    for phase, n, f_start, eff_frac in script:
        for loop in loops.values():
            loop.set_targets(_targets(loop.kin, Q0, phase, t, 0.01))
        for i in range(n):
            t += 0.001
            q = Q0 + rng.normal(0.0, 0.02, 14)
            f_hand = f_start if f_start is not None else 2.0 * i    # ramps through the 30 N limit in Rotate
            W = rng.normal(0.0, 1.0, (2, 6))
            W[:, 1] += f_hand * (1.0 + 0.3 * rng.standard_normal())
            W[:, 2] -= f_hand
            effort = eff_frac * eff_lim * rng.uniform(0.8, 1.0, 14) * np.sign(rng.standard_normal(14))
            out = {}
            for b, loop in loops.items():
                out[b] = loop.cycle(_joint_states(q), t, effort, {'left': W[0], 'right': W[1]})
                if out[b][1]:
                    trips[b].append((phase, i, out[b][1]))
            (ca, ra), (cn, rn) = out['auto'], out['numpy']
            assert ra == rn
            np.testing.assert_allclose(ca.K, cn.K, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(ca.D, cn.D, rtol=1e-9, atol=1e-9)
            # (K_realized inverts J K_J^-1 J^T: with joints at 0.2 Nm/rad it is ill-conditioned, and rounding of
            # the two backends' different operation orders shows at 1e-9 relative; still 1e-8)
            np.testing.assert_allclose(ca.cycle.K_realized, cn.cycle.K_realized, rtol=1e-8, atol=1e-8)
            assert ca.phase == cn.phase
            for attr in ('_force_filt', 'last_hand_force'):
                np.testing.assert_allclose(getattr(loops['auto'], attr), getattr(loops['numpy'], attr), atol=1e-9)
            np.testing.assert_allclose(loops['auto'].stats.peak_force_yz, loops['numpy'].stats.peak_force_yz,
                                       atol=1e-9)
            assert loops['auto'].fault == loops['numpy'].fault
        if phase == 'hold':
            for loop in loops.values():
                loop.reset_stats()
    assert trips['auto'] == trips['numpy']
    assert [tr[0] for tr in trips['auto']] == ['rotate', 'reach'], trips
    assert 'wrist force' in trips['auto'][0][2] and 'joint effort' in trips['auto'][1][2]


@pytest.mark.parametrize('backend', ['auto', 'numpy'])
def test_non_finite_wrench_names_the_arm_and_keeps_the_filter(backend: str) -> None:
    loop = _loop(backend)
    loop.set_targets(_targets(loop.kin, Q0, 'reach', 0.0, 0.0))
    good = {a: np.array([0.0, 5.0, 0.0, 0.0, 0.0, 0.0]) for a in ARMS}
    loop.cycle(_joint_states(Q0), 0.001, None, good)
    filt, n = loop._force_filt.copy(), loop._force_n
    with pytest.raises(NonFiniteInput, match='right wrench'):
        loop.cycle(_joint_states(Q0), 0.002, None, {'left': good['left'], 'right': np.array([np.nan] + [0.0] * 5)})
    np.testing.assert_array_equal(loop._force_filt, filt)
    assert loop._force_n == n
    # non-finite efforts skip the effort check (no trip, no error)
    cmd, tripped = loop.cycle(_joint_states(Q0), 0.003, np.full(14, np.inf), good)
    assert cmd is not None and tripped is None
