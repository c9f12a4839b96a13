"""ImpedanceLoop (the impedance planner node's cycle, pure): bounds, safety filter/latch, Eq. (6) rate."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from coman_valve_ros.core.impedance import ImpedanceConfig
from coman_valve_ros.core.kinematics import ARMS, DualArmKinematics
from coman_valve_ros.manipulation.impedance_loop import (ARM_JOINTS, K_JOINT_MAX, K_JOINT_MIN, ImpedanceLoop,
                                                         SafetyLimits, TargetError, Targets)
from coman_valve_ros.simulation.world import DEFAULT_POSTURE

Q0 = np.array([DEFAULT_POSTURE[j] for j in ARM_JOINTS])


@pytest.fixture(scope='module')
def kin() -> DualArmKinematics:
    return DualArmKinematics.from_urdf()


def targets(kin, phase: str, t: float, x_offset: float = 0.0, reset: bool = False) -> Targets:
    des = {}
    for k, a in enumerate(ARMS):
        p, R, _ = kin.chains[a].fk(Q0[7 * k:7 * k + 7])
        des[a] = (p + x_offset * R[:, 0], R)
    return Targets.build(list(ARM_JOINTS), list(Q0), [0.0] * 14, des, phase, t, reset)


def q_by() -> dict[str, float]:
    return dict(zip(ARM_JOINTS, Q0))


def sensor_force_for_hand_z(kin, arm: str, f_hand_z: float) -> np.ndarray:
    """Sensor-frame wrench whose force is f_hand_z along the hand z axis (at the default posture)."""
    kin.update(q_by())
    _, Rs = kin.ft_sensor_pose(arm)
    _, Rh = kin.hand_pose(arm)
    f = Rs.T @ (Rh[:, 2] * f_hand_z)
    return np.concatenate((f, np.zeros(3)))


def test_target_validation(kin) -> None:
    with pytest.raises(TargetError, match='14 arm joints'):
        Targets.build(['LShSag'], [0.0], [0.0], {}, 'hold', 0.0)
    with pytest.raises(TargetError, match='unknown phase'):
        targets(kin, 'dance', 0.0)
    with pytest.raises(TargetError, match='lengths'):
        Targets.build(list(ARM_JOINTS), [0.0], [0.0] * 14, {}, 'hold', 0.0)
    des = {a: (np.array([np.nan, 0, 0]), np.eye(3)) for a in ARMS}
    with pytest.raises(TargetError, match='non-finite left hand pose') as err:
        Targets.build(list(ARM_JOINTS), list(Q0), [0.0] * 14, des, 'hold', 0.0)
    assert err.value.field == 'left_hand'
    R_bad = np.eye(3)
    R_bad[2, 1] = np.inf
    des = {'left': (np.zeros(3), np.eye(3)), 'right': (np.zeros(3), R_bad)}      # only the culprit is named
    with pytest.raises(TargetError, match='non-finite right hand pose') as err:
        Targets.build(list(ARM_JOINTS), list(Q0), [0.0] * 14, des, 'hold', 0.0)
    assert err.value.field == 'right_hand'
    des['right'] = (np.zeros(3), np.eye(3))
    with pytest.raises(TargetError, match='non-finite joint set-points'):
        Targets.build(list(ARM_JOINTS), list(Q0), [0.0] * 13 + [np.nan], des, 'hold', 0.0)
    assert Targets.build(list(ARM_JOINTS), list(Q0), [0.0] * 14, des, 'hold', 0.0).phase == 'hold'


def test_set_points_outside_the_joint_range_or_speed_are_refused_and_change_nothing(kin) -> None:
    """A finite but absurd q_d (the sim would clamp it to the limit and drive the arm there) or qd_d (the
    damping torque would saturate) is refused naming the joint; the targets in force stay."""
    loop = ImpedanceLoop(kin)
    good = targets(kin, 'reach', 0.0)
    loop.set_targets(good)
    i = ARM_JOINTS.index('RElbj')
    for field, value, match in (('q_d', 100.0, 'RElbj set-point 100.000 rad outside its range'),
                                ('q_d', 0.2, 'RElbj set-point 0.200 rad outside'),           # upper limit 0 + 0.1
                                ('qd_d', -12.5, 'RElbj velocity set-point -12.500 rad/s above 12.0')):
        arrays = {'q_d': good.q_d.copy(), 'qd_d': good.qd_d.copy()}
        arrays[field][i] = value
        bad = Targets(arrays['q_d'], arrays['qd_d'], good.desired, 'rotate', 0.1)
        with pytest.raises(TargetError, match=match) as err:
            loop.set_targets(bad)
        assert err.value.field == ('position' if field == 'q_d' else 'velocity')
        assert loop.targets is good and loop._prev_phase == 'reach'
    # within the margin of a measured hold at the limit: accepted
    q = good.q_d.copy()
    q[i] = 0.05
    loop.set_targets(Targets(q, good.qd_d, good.desired, 'hold', 0.2))
    assert loop.targets.phase == 'hold' and loop.targets.q_d[i] == 0.05
    # a hold is never refused (it acknowledges a fault): beyond the margin it is clipped into it
    loop.fault, loop._fault_q = 'wrist force', Q0.copy()
    q[i] = 0.4
    loop.set_targets(Targets(q, good.qd_d, good.desired, 'hold', 0.3))
    assert loop.targets.q_d[i] == pytest.approx(0.1) and loop._fault_acked
    np.testing.assert_array_equal(np.delete(loop.targets.q_d, i), np.delete(q, i))


def test_nothing_before_targets_then_bounded_command(kin) -> None:
    loop = ImpedanceLoop(kin)
    assert loop.cycle(q_by(), 0.0)[0] is None
    loop.set_targets(targets(kin, 'reach', 0.0))
    cmd, trip = loop.cycle(q_by(), 0.005)
    assert trip is None and cmd.phase == 'reach'
    assert np.all(cmd.K >= np.tile(K_JOINT_MIN, 2) - 1e-9) and np.all(cmd.K <= np.tile(K_JOINT_MAX, 2) + 1e-9)
    np.testing.assert_allclose(cmd.q_d, Q0)


def test_single_spike_ignored_sustained_force_trips_and_latch_handshake(kin) -> None:
    loop = ImpedanceLoop(kin, limits=SafetyLimits(wrist_force_limit=30.0))
    loop.set_targets(targets(kin, 'grasp', 0.0))
    quiet = {a: sensor_force_for_hand_z(kin, a, 0.0) for a in ARMS}
    spike = dict(quiet, left=sensor_force_for_hand_z(kin, 'left', 400.0))
    t = 0.0
    for w in (quiet, quiet, spike, quiet, quiet, quiet):
        t += 0.005
        assert loop.cycle(q_by(), t, None, w)[1] is None          # one 400 N sample: a contact impulse
    push = dict(quiet, right=sensor_force_for_hand_z(kin, 'right', 45.0))
    reasons = []
    for _ in range(30):
        t += 0.005
        reasons.append(loop.cycle(q_by(), t, None, push)[1])
    tripped = [r for r in reasons if r]
    assert len(tripped) == 1 and 'right hand z' in tripped[0]
    q_moved = {j: v + 0.03 for j, v in q_by().items()}
    cmd, _ = loop.cycle(q_moved, t + 0.005, None, quiet)
    assert cmd.phase == 'hold'
    np.testing.assert_allclose(cmd.q_d, Q0)         # the pose measured when it tripped, not a later one
    assert loop.set_targets(targets(kin, 'rotate', t)) is None and loop.fault
    assert loop.set_targets(targets(kin, 'hold', t)) is None and loop.fault
    assert 'cleared' in loop.set_targets(targets(kin, 'reach', t)) and not loop.fault


def test_a_spike_on_a_cycle_without_a_time_step_is_not_taken_raw(kin) -> None:
    """The first cycle (and a repeated stamp) has no time step: the force filter must not take that one raw
    sample (a median of one) as the filtered force. Before, a 400 N contact impulse there tripped the loop."""
    quiet = {a: sensor_force_for_hand_z(kin, a, 0.0) for a in ARMS}
    spike = dict(quiet, left=sensor_force_for_hand_z(kin, 'left', 400.0))
    loop = ImpedanceLoop(kin, limits=SafetyLimits(wrist_force_limit=30.0))
    loop.set_targets(targets(kin, 'grasp', 0.0))
    assert loop.cycle(q_by(), 0.005, None, spike)[1] is None              # the very first cycle
    assert loop.cycle(q_by(), 0.010, None, quiet)[1] is None
    assert loop.cycle(q_by(), 0.010, None, spike)[1] is None              # the same stamp again
    for k in range(5):
        assert loop.cycle(q_by(), 0.015 + 0.005 * k, None, quiet)[1] is None
    assert not loop.fault


def test_effort_limit_needs_duration(kin) -> None:
    loop = ImpedanceLoop(kin, limits=SafetyLimits(effort_fraction=0.9, effort_duration=0.05))
    loop.set_targets(targets(kin, 'hold', 0.0))
    eff = np.zeros(14)
    eff[3] = 0.95 * loop.effort_limit[3]
    trips = [loop.cycle(q_by(), 0.005 * (i + 1), eff)[1] for i in range(20)]
    first = next(i for i, r in enumerate(trips) if r)
    assert 9 <= first <= 11 and 'LElbj' in trips[first]


def test_update_law_gain_is_per_second(kin) -> None:
    """Eq. (6) with c_x per second: the same e_x for the same time raises k_x alike at 200 Hz and 1 kHz."""
    out = []
    for dt in (0.005, 0.001):
        loop = ImpedanceLoop(kin, ImpedanceConfig(k_min=np.array(K_JOINT_MIN), k_max=np.array(K_JOINT_MAX),
                                                  eps_x=0.005, c_x_per_s=10000.0))
        loop.set_targets(targets(kin, 'rotate', 0.0, x_offset=0.02, reset=True))
        t = 0.0
        for _ in range(int(round(0.2 / dt)) + 1):
            cmd, _ = loop.cycle(q_by(), t)
            t += dt
        out.append(cmd.cycle.k_x)
        assert cmd.cycle.e_x == pytest.approx(0.02, abs=1e-6)
    assert out[0] == pytest.approx(200.0 + 10000.0 * 0.02 * 0.2, rel=0.05)
    assert out[0] == pytest.approx(out[1], rel=0.05)


def test_wrist_wrench_reaches_the_planner_as_the_external_wrench_on_the_hand(kin) -> None:
    """Core convention (ImpedancePlanner.cycle / geometric_stiffness): the wrench for the realized stiffness is
    the external wrench ON the hand = kin.sensor_wrench_to_hand(arm, w) of the sensor reading, not its negative
    (the sign flips K_g, i.e. the realized stiffness under load)."""
    loop = ImpedanceLoop(kin)
    loop.set_targets(targets(kin, 'rotate', 0.0))
    seen = {}
    real_cycle = loop.planner.cycle

    def spy(q, phase, desired, wrenches, *args, **kwargs):
        seen.update(wrenches)
        return real_cycle(q, phase, desired, wrenches, *args, **kwargs)

    loop.planner.cycle = spy
    w = {'left': sensor_force_for_hand_z(kin, 'left', 8.0) + np.array([0, 0, 0, 0.1, -0.2, 0.05]),
         'right': sensor_force_for_hand_z(kin, 'right', -5.0)}
    cmd, trip = loop.cycle(q_by(), 0.005, wrench_sensor=w)
    assert trip is None and cmd is not None
    kin.update(q_by())
    loads = kin.sensor_loads()       # contact_wrench_only: the weight below the sensor is taken out first
    for k, a in enumerate(ARMS):
        np.testing.assert_allclose(seen[a], kin.sensor_wrench_to_hand(a, w[a]) - loads[k], atol=1e-12)
    # The reading of a hand that touches nothing is its weight: no contact load reaches the planner.
    seen.clear()
    hanging = {}
    for k, a in enumerate(ARMS):   # the weight's moment about the sensor = about the hand + (p_h - p_s) x f
        p_s, R_s = kin.ft_sensor_pose(a)
        m_sensor = loads[k, 3:] + np.cross(kin.hand_pose(a)[0] - p_s, loads[k, :3])
        hanging[a] = np.concatenate((R_s.T @ loads[k, :3], R_s.T @ m_sensor))
    loop.cycle(q_by(), 0.010, wrench_sensor=hanging)
    for a in ARMS:
        np.testing.assert_allclose(seen[a], np.zeros(6), atol=1e-9)
    off = ImpedanceLoop(kin, dataclasses.replace(loop.config, contact_wrench_only=False))
    off.set_targets(targets(kin, 'rotate', 0.0))
    off.planner.cycle = spy
    off.cycle(q_by(), 0.005, wrench_sensor=w)
    for a in ARMS:
        np.testing.assert_allclose(seen[a], kin.sensor_wrench_to_hand(a, w[a]), atol=1e-12)


def test_node_default_loop_pins_the_eq6_stiffness_sequence(kin) -> None:
    """The loop built with the node's defaults (eps_x 5 mm, c_x_per_s 1e5 N/m per m per s, k_x_max 3000 N/m:
    ImpedanceConfig's defaults) raises k_x by c_x_per_s x dt x e_x per cycle, a gap counted as at most
    MAX_CYCLE_STEP (50 ms): the exact sequence of the planner before its parameters moved to one spec."""
    loop = ImpedanceLoop(kin)
    assert (loop.config.eps_x, loop.config.c_x_per_s, loop.config.k_x_max, loop.config.d_max) == \
        (0.005, 100000.0, 3000.0, 12.0)
    loop.set_targets(targets(kin, 'rotate', 0.0, x_offset=0.01, reset=True))     # e_x = 1 cm
    t, k_x = 0.0, []
    for dt in (0.005, 0.005, 0.005, 0.001, 0.001, 0.2, 0.005, 0.005, 0.0):
        cmd, _ = loop.cycle(q_by(), t)
        k_x.append(cmd.cycle.k_x)
        t += dt
    np.testing.assert_allclose(k_x, [200.0, 205.0, 210.0, 215.0, 216.0, 217.0, 267.0, 272.0, 277.0], rtol=1e-12)
    assert cmd.cycle.e_x == pytest.approx(0.01) and float(cmd.D.max()) == pytest.approx(6.4402685652366625)


def test_answer_latches_a_planning_failure_and_plans_the_hold(kin) -> None:
    """ImpedanceLoop.answer, the node's fallback: a core failure latches a fault with the measured pose and the
    hold is planned in the same cycle (reported once); a hold that cannot be planned either gives no command
    and reports the latched fault again."""
    from coman_valve_ros.core.errors import SingularConfiguration
    from coman_valve_ros.manipulation.impedance_loop import JointPositions

    loop = ImpedanceLoop(kin)
    loop.set_targets(targets(kin, 'reach', 0.0))
    real_cycle = loop.planner.cycle
    mode = {'fail': 'reach'}

    def failing(q, phase, *args, **kwargs):
        if mode['fail'] in (phase, 'all'):
            raise SingularConfiguration('left', 1e-9, 'injected')
        return real_cycle(q, phase, *args, **kwargs)

    loop.planner.cycle = failing
    q_meas = Q0 + 0.01
    sample = JointPositions(list(ARM_JOINTS), q_meas)
    ans = loop.answer(sample, 0.005)
    assert ans.error == '' and ans.fault.startswith('impedance planning failed') and loop.fault == ans.fault
    np.testing.assert_allclose(ans.command.q_d, q_meas, atol=1e-12)
    assert np.all(ans.command.qd_d == 0.0) and ans.command.phase == 'hold'
    ans2 = loop.answer(JointPositions(list(ARM_JOINTS), Q0), 0.010)     # latched: the hold of q_meas, no report
    assert ans2.fault is None and ans2.error == ''
    np.testing.assert_allclose(ans2.command.q_d, q_meas, atol=1e-12)
    mode['fail'] = 'all'
    ans3 = loop.answer(sample, 0.015)
    assert ans3.command is None and ans3.fault == loop.fault and 'cannot be planned either' in ans3.error


def test_read_joint_states_refuses_unusable_samples() -> None:
    """Lengths that differ, a missing arm joint, a NaN anywhere (the waist too) are refused with the reason;
    efforts are optional (None when there is not one per joint)."""
    from coman_valve_ros.manipulation.impedance_loop import read_joint_states

    names_ = [*ARM_JOINTS, 'WaistLat']
    ok = read_joint_states(names_, [*Q0.tolist(), 0.1], [1.0] * 15)
    assert ok.problem == '' and ok.q is not None and ok.effort.shape == (14,)
    assert read_joint_states(names_, [*Q0.tolist(), 0.1], []).effort is None
    assert 'names but' in read_joint_states(names_, Q0.tolist(), []).problem
    assert 'arm joint is missing' in read_joint_states(list(ARM_JOINTS)[1:], Q0.tolist()[1:], []).problem
    bad = read_joint_states(names_, [*Q0.tolist(), float('nan')], [])
    assert bad.q is None and 'WaistLat' in bad.problem


def test_after_a_clear_a_decaying_force_has_a_grace_a_rising_or_lasting_one_trips(kin) -> None:
    """The filtered force that tripped a fault still lies above the limit when manipulation acknowledges and starts
    the next motion (Monte Carlo: release, re-trip, 4 faults in 40 ms). Within FAULT_DECAY_GRACE of the clear a
    force that only decays does not trip again; one that rises by more than FAULT_DECAY_MARGIN does at once, and
    one that stays above the limit trips when the grace ends."""
    from coman_valve_ros.manipulation.impedance_loop import FAULT_DECAY_GRACE

    def tripped_fault(loop, t):
        quiet = {a: sensor_force_for_hand_z(kin, a, 0.0) for a in ARMS}
        push = dict(quiet, right=sensor_force_for_hand_z(kin, 'right', 45.0))
        for _ in range(30):
            t += 0.005
            loop.cycle(q_by(), t, None, push)
        assert loop.fault
        loop.set_targets(targets(kin, 'hold', t))
        assert 'cleared' in loop.set_targets(targets(kin, 'release', t)) and not loop.fault
        return t, quiet

    def run(loop, t, forces):
        out = []
        for f in forces:
            t += 0.005
            w = {a: sensor_force_for_hand_z(kin, a, 0.0) for a in ARMS}
            w['right'] = sensor_force_for_hand_z(kin, 'right', f)
            out.append(loop.cycle(q_by(), t, None, w)[1])
        return t, out

    loop = ImpedanceLoop(kin, limits=SafetyLimits(wrist_force_limit=30.0))
    loop.set_targets(targets(kin, 'grasp', 0.0))
    t, _ = tripped_fault(loop, 0.0)
    t, out = run(loop, t, np.linspace(44.0, 20.0, 30))              # decays through the limit: no trip
    assert not any(out) and not loop.fault
    t, _ = tripped_fault(loop, t)
    t, out = run(loop, t, [44.0] * 5 + [60.0] * 10)                  # rises while above the limit: trips
    assert any(out) and 'right hand z' in loop.fault
    t, _ = tripped_fault(loop, t)
    n = int(round(FAULT_DECAY_GRACE / 0.005)) + 10
    t, out = run(loop, t, [45.0] * n)                                # stays above: trips once the grace is over
    k = next(i for i, r in enumerate(out) if r)
    assert FAULT_DECAY_GRACE - 0.02 <= (k + 1) * 0.005 <= FAULT_DECAY_GRACE + 0.02
