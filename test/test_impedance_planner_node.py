"""impedance_planner_node over ROS (no simulator): lockstep answers, commands within bounds, the safety fault
latch and its handshake, Eq. (6) adaptation in Rotate, bad targets rejected, config file = declared defaults."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import WrenchStamped
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from coman_valve_msgs.msg import ArmTargets, ImpedanceState, JointImpedanceCommand
from coman_valve_ros import names
from coman_valve_ros.manipulation.impedance_loop import ARM_JOINTS, K_JOINT_MAX, K_JOINT_MIN
from coman_valve_ros.core.rotations import matrix_to_quaternion
from coman_valve_ros.manipulation.motion import MotionPlanner
from coman_valve_ros.nodes.impedance_planner_node import PARAMETERS, ImpedancePlannerNode
from coman_valve_ros.nodes.qos import LATCHED
from coman_valve_ros.simulation.world import DEFAULT_POSTURE

ROOT = Path(__file__).resolve().parents[1]
Q0 = np.array([DEFAULT_POSTURE[j] for j in ARM_JOINTS])


class Bench:
    def __init__(self, ros, **params) -> None:
        self.ros = ros
        params.setdefault('state_rate', 2000.0)        # a state per cycle, to check each one
        self.node = ros.add(ImpedancePlannerNode(context=ros.context, parameter_overrides=[
            Parameter('use_sim_time', value=False), *(Parameter(k, value=v) for k, v in params.items())]))
        h = ros.make_node('planner_bench')
        self.pub_js = h.create_publisher(JointState, names.JOINT_STATES, 10)
        self.pub_tg = h.create_publisher(ArmTargets, names.ARM_TARGETS, 10)
        self.pub_w = {a: h.create_publisher(WrenchStamped, names.WRIST_WRENCH[a], 10) for a in ('left', 'right')}
        self.cmds = ros.collect(JointImpedanceCommand, names.JOINT_IMPEDANCE_CMD)
        self.states = ros.collect(ImpedanceState, names.IMPEDANCE_STATE)
        self.faults: list[String] = []
        h.create_subscription(String, names.IMPEDANCE_FAULT, self.faults.append, LATCHED)
        self.t = 1.0
        self.kin = MotionPlanner().kin
        ros.wait_until(lambda: self.pub_js.get_subscription_count() > 0 and self.faults, 10.0, 'planner up')

    def tick(self, q: np.ndarray = Q0, wrench: np.ndarray | None = None) -> JointImpedanceCommand:
        self.t += 0.005
        sec, ns = int(self.t), int(round((self.t % 1) * 1e9))
        for a in ('left', 'right'):
            w = WrenchStamped()
            f = wrench if wrench is not None else np.array([0.0, 0.0, 0.0])
            w.wrench.force.x, w.wrench.force.y, w.wrench.force.z = (float(v) for v in f)
            self.pub_w[a].publish(w)
        self.ros.spin_for(0.01)
        js = JointState(name=list(ARM_JOINTS), position=[float(v) for v in q], velocity=[0.0] * 14,
                        effort=[0.0] * 14)
        js.header.stamp.sec, js.header.stamp.nanosec = sec, ns
        n = len(self.cmds)
        self.pub_js.publish(js)
        self.ros.wait_until(lambda: len(self.cmds) > n, 5.0, 'command answering joint_states')
        self.ros.spin_for(0.01)                           # let ImpedanceState arrive too
        cmd = self.cmds[-1]
        assert (cmd.header.stamp.sec, cmd.header.stamp.nanosec) == (sec, ns)   # lockstep contract
        return cmd

    def targets(self, phase: str, q_d: np.ndarray = Q0, x_offset: float = 0.0, reset: bool = False) -> None:
        L, R = _fk(self.kin, q_d)
        msg = ArmTargets(phase=phase, joint_names=list(ARM_JOINTS), position=[float(v) for v in q_d],
                         velocity=[0.0] * 14, reset_stiffness_adaptation=reset)
        msg.header.frame_id = names.FRAME_TORSO
        for T, pose in ((L, msg.left_hand), (R, msg.right_hand)):
            p = T[:3, 3] + x_offset * T[:3, 0]          # desired hand ahead along its own x
            pose.position.x, pose.position.y, pose.position.z = (float(v) for v in p)
            o = pose.orientation
            o.x, o.y, o.z, o.w = matrix_to_quaternion(T[:3, :3])
        self.pub_tg.publish(msg)
        self.ros.spin_for(0.05)


def _fk(kin, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    out = []
    for k, a in enumerate(('left', 'right')):
        p, R, _ = kin.chains[a].fk(q[7 * k:7 * k + 7])
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, p
        out.append(T)
    return out[0], out[1]


def test_config_file_matches_declared_defaults() -> None:
    """(test_foundation_parameters compares every value and type; this pins the node's public names.)"""
    cfg = yaml.safe_load((ROOT / 'config' / 'impedance.yaml').read_text())['impedance_planner_node']['ros__parameters']
    for spec in PARAMETERS:
        assert cfg[spec.name] == (list(spec.default) if isinstance(spec.default, tuple) else spec.default), spec.name
    assert cfg['mapping'] == 'realized' and cfg['use_sim_time'] is True and cfg['state_rate'] == 100.0
    assert cfg['c_x_per_s'] == 100000.0 and 'c_x' not in cfg


def test_a_renamed_parameter_is_refused_by_name(ros) -> None:
    """c_x (per second) is now c_x_per_s: an old override would otherwise be ignored silently by rclpy."""
    with pytest.raises(ValueError, match='c_x .now c_x_per_s'):
        ImpedancePlannerNode(context=ros.context, parameter_overrides=[Parameter('c_x', value=5000.0)])


def test_keepalive_then_commands_within_bounds_and_fault_latch(ros) -> None:
    b = Bench(ros)
    cmd = b.tick()
    # Nothing commanded yet: arm names with empty arrays ("keep") - advances lockstep, commands nothing.
    assert list(cmd.name) == list(ARM_JOINTS) and len(cmd.position) == 0 and len(cmd.stiffness) == 0
    b.targets('hold')
    cmd = b.tick()
    K = np.array(cmd.stiffness)
    assert np.all(K >= np.tile(K_JOINT_MIN, 2) - 1e-9) and np.all(K <= np.tile(K_JOINT_MAX, 2) + 1e-9)
    np.testing.assert_allclose(cmd.position, Q0)
    assert np.all(np.array(cmd.damping) >= 0.0)
    assert b.states and b.states[-1].phase == 'hold' and b.states[-1].left.frame_id == 'torso'
    st = b.states[-1]                     # this cycle's state (one per cycle here) carries this command's gains
    for k, arm in enumerate(('left', 'right')):
        a = getattr(st, arm)
        assert list(a.joint_names) == list(ARM_JOINTS[7 * k:7 * k + 7])
        np.testing.assert_array_equal(a.joint_stiffness, K[7 * k:7 * k + 7])
        np.testing.assert_array_equal(a.joint_damping, np.array(cmd.damping)[7 * k:7 * k + 7])
        assert np.all(np.isfinite(a.realized_stiffness)) and a.tracking_error_x >= 0.0
    assert st.mapping == 'realized' and st.k_x_d > 0.0

    # 60 N along the hand z of both hands, sustained: fault, hold the measured pose compliantly.
    q_moved = Q0 + 0.05
    for _ in range(12):
        cmd = b.tick(q_moved, wrench=np.array([0.0, 0.0, 60.0]))
    ros.wait_until(lambda: b.faults[-1].data != '', 5.0, 'fault published')
    assert 'wrist force' in b.faults[-1].data and 'exceeds 30.0 N' in b.faults[-1].data
    for _ in range(15):                    # the force decays below the limit: the latch stays
        cmd = b.tick(q_moved, wrench=np.zeros(3))
    np.testing.assert_allclose(cmd.position, q_moved, atol=1e-12)       # no spring pre-load
    assert np.allclose(cmd.velocity, 0.0)
    # New motion targets alone do not clear it: manipulation must acknowledge with 'hold' first.
    b.targets('reach')
    cmd = b.tick(q_moved)
    np.testing.assert_allclose(cmd.position, q_moved, atol=1e-12)
    assert b.faults[-1].data != ''
    b.targets('hold', q_moved)
    b.targets('reach', q_moved)
    ros.wait_until(lambda: b.faults[-1].data == '', 5.0, 'fault cleared')
    cmd = b.tick(q_moved)
    assert b.states[-1].phase == 'reach'


def test_a_planning_failure_latches_a_fault_and_holds_the_measured_pose(ros) -> None:
    """The control core raising in a cycle (here: a singular arm, injected) is a fault like a force limit:
    reported once with the reason, the measured pose held compliantly with zero velocity; a second failure while
    latched keeps the first reason and pose."""
    from coman_valve_ros.core.errors import SingularConfiguration
    b = Bench(ros)
    b.targets('reach', Q0 + 0.02)
    b.tick()
    planner = b.node.loop.planner
    real_cycle = planner.cycle
    fails = {'n': 0}

    def failing(q, phase, *args, **kwargs):
        if phase != 'hold':                 # the hold still plans
            fails['n'] += 1
            raise SingularConfiguration('left', 1e-9, 'injected')
        return real_cycle(q, phase, *args, **kwargs)

    planner.cycle = failing
    q_meas = Q0 + 0.01
    cmd = b.tick(q_meas)
    ros.wait_until(lambda: b.faults[-1].data != '', 5.0, 'fault published')
    first = b.faults[-1].data
    assert first.startswith('impedance planning failed') and 'left' in first and fails['n'] == 1
    np.testing.assert_allclose(cmd.position, q_meas, atol=1e-12)
    assert np.allclose(cmd.velocity, 0.0) and b.states[-1].phase == 'hold'
    assert b.node.loop.fault == first
    # latched: later cycles plan the hold (no failure); a failure now would not replace the cause
    assert not b.node.loop.latch_fault('another reason', Q0)
    cmd = b.tick(Q0 + 0.03)
    np.testing.assert_allclose(cmd.position, q_meas, atol=1e-12)
    assert b.node.loop.fault == first and fails['n'] == 1
    assert sum(1 for f in b.faults if f.data) == 1                 # reported once
    planner.cycle = real_cycle


def test_a_trip_whose_hold_fails_to_plan_with_the_wrench_is_still_reported(ros) -> None:
    """The cycle's safety check latches a wrist-force fault, then planning the hold with the measured wrench
    raises; the retry without the wrench plans it. The fault must reach manipulation with the force reason
    (the latch alone would hold the arm while manipulation went on with its motion)."""
    from coman_valve_ros.core.errors import SingularConfiguration
    b = Bench(ros)
    b.targets('reach')
    b.tick()
    planner = b.node.loop.planner
    real_cycle = planner.cycle

    def failing(q, phase, desired, wrenches, **kwargs):
        if phase == 'hold' and wrenches is not None:
            raise SingularConfiguration('right', 1e-9, 'injected: loaded realized stiffness')
        return real_cycle(q, phase, desired, wrenches, **kwargs)

    planner.cycle = failing
    for _ in range(12):
        cmd = b.tick(Q0, wrench=np.array([0.0, 0.0, 60.0]))
    ros.wait_until(lambda: any(f.data for f in b.faults), 5.0, 'fault published')
    reported = [f.data for f in b.faults if f.data]
    assert len(reported) == 1 and 'wrist force' in reported[0] and 'exceeds 30.0 N' in reported[0], reported
    assert b.node.loop.fault == reported[0] and b.states[-1].phase == 'hold'
    np.testing.assert_allclose(cmd.position, Q0, atol=1e-12)
    planner.cycle = real_cycle


def test_rotate_profile_and_update_law_raise_k_x(ros) -> None:
    b = Bench(ros, eps_x=0.005)
    b.targets('rotate', x_offset=0.03, reset=True)    # desired 3 cm ahead along hand x: e_x = 0.03 m
    b.tick()
    s0 = b.states[-1]
    assert s0.left.frame_id == names.FRAME_LEFT_HAND and s0.right.frame_id == names.FRAME_RIGHT_HAND
    desired = np.array(s0.left.desired_stiffness).reshape(6, 6)
    np.testing.assert_allclose(np.diag(desired)[1:], [100.0, 100.0, 50.0, 50.0, 50.0])
    for _ in range(10):
        b.tick()
    s = b.states[-1]
    assert abs(s.e_x - 0.03) < 1e-3 and s.adapting
    assert s.k_x_d > s0.k_x_d + 10.0             # Eq. (6): k_x grows while e_x > eps_x
    # A parameter set mid-Rotate (one that rebuilds the loop, one that does not) keeps the adapted k_x and the
    # force filter; before, every parameter change restarted k_x at k_rotate[0].
    filt = b.node.loop._force_filt.copy()
    for prm in (Parameter('wrist_force_limit', value=29.0), Parameter('state_rate', value=1000.0)):
        assert b.node.set_parameters([prm])[0].successful
        k_before = b.states[-1].k_x_d
        b.tick()
        assert b.states[-1].k_x_d >= k_before and b.states[-1].adapting, prm.name
    assert b.node.loop.limits.wrist_force_limit == 29.0
    np.testing.assert_allclose(b.node.loop._force_filt, filt, atol=1e-9)   # zero wrench: it stays where it was
    # Out of Rotate k_x_d is the stiffness in force along hand x (k_fixed, 200 N/m in every torso direction),
    # not the value the last Rotate adapted to.
    adapted = b.states[-1].k_x_d
    b.targets('release')
    b.tick()
    st = b.states[-1]
    assert adapted > 220.0 and st.phase == 'release' and st.k_x_d == pytest.approx(200.0) and not st.adapting
    assert st.e_x == 0.0
    assert b.node.set_parameters([Parameter('k_fixed', value=[300.0, 200.0, 200.0, 50.0, 50.0, 50.0])])[0].successful
    b.tick()
    x_hands = [np.array(getattr(b.states[-1], a).desired_stiffness).reshape(6, 6) for a in ('left', 'right')]
    assert all(x[0, 0] == 300.0 for x in x_hands)           # the fixed profile is diagonal in torso
    L, R = _fk(b.kin, Q0)
    expect = np.mean([300.0 * T[0, 0] ** 2 + 200.0 * (T[1, 0] ** 2 + T[2, 0] ** 2) for T in (L, R)])
    assert b.states[-1].k_x_d == pytest.approx(expect, rel=1e-6)
    # A new Rotate restarts the adaptation at the profile's k_x.
    b.targets('rotate', x_offset=0.0, reset=True)
    b.tick()
    assert b.states[-1].k_x_d == 200.0 and not b.states[-1].adapting


def test_bad_targets_are_rejected_and_last_good_kept(ros) -> None:
    b = Bench(ros)
    b.targets('hold')
    good = b.tick()
    bad = ArmTargets(phase='hold', joint_names=['LShSag'], position=[0.0], velocity=[0.0])
    b.pub_tg.publish(bad)
    nan = ArmTargets(phase='dance', joint_names=list(ARM_JOINTS), position=[0.0] * 14, velocity=[0.0] * 14)
    b.pub_tg.publish(nan)
    ros.spin_for(0.05)
    cmd = b.tick()
    np.testing.assert_allclose(cmd.position, good.position)
    assert b.states[-1].phase == 'hold'
    # finite but outside the joint range (the sim would clamp it and drive the arm to the limit): refused too
    far = Q0.copy()
    far[ARM_JOINTS.index('LElbj')] = 50.0
    b.targets('reach', far)
    cmd = b.tick()
    np.testing.assert_allclose(cmd.position, good.position)
    assert b.states[-1].phase == 'hold'


def test_non_finite_or_incomplete_joint_states_keep_the_last_command(ros) -> None:
    """A NaN in any joint the model reads (here the waist, not an arm joint) is refused before planning; it
    used to raise out of the callback (the fault path re-planned with the same NaN) and kill the node."""
    b = Bench(ros)
    b.targets('hold')
    b.tick()
    n = len(b.cmds)
    for names_, pos in ((list(ARM_JOINTS) + ['WaistLat'], [*Q0.tolist(), float('nan')]),
                        (list(ARM_JOINTS)[1:], Q0.tolist()[1:]),                   # an arm joint missing
                        (list(ARM_JOINTS), Q0.tolist()[:13])):                     # lengths differ
        js = JointState(name=names_, position=pos)
        js.header.stamp.sec = 2
        b.pub_js.publish(js)
        ros.spin_for(0.1)                   # one at a time: the planner keeps only the latest joint_states
    assert len(b.cmds) == n                                   # no command answered them, and the node lives
    assert b.faults[-1].data == ''                            # a bad reading is dropped, not a planning fault
    cmd = b.tick()
    np.testing.assert_allclose(cmd.position, Q0)


def test_time_going_back_restarts_the_planner_clocks(ros) -> None:
    b = Bench(ros, state_rate=10.0)                 # one ImpedanceState per 0.1 s of sim time
    b.targets('hold')
    for _ in range(3):
        b.tick()
    n = len(b.states)
    b.t = 0.5                                        # a sim reset / bag loop: time goes back 0.5 s
    b.tick()
    b.tick()
    assert len(b.states) > n                         # the state stream goes on (it waited for the old timeline)
    assert b.node.loop.targets.stamp <= b.t + 1e-9


def test_time_jumping_far_ahead_restarts_the_clocks_instead_of_one_huge_step(ros) -> None:
    """Wall-clock stamps after sim time (or another robot's): one Eq. (6) step of c_x dt with dt = 1e9 s threw
    k_x to k_x_max at once."""
    b = Bench(ros, eps_x=0.005)
    b.targets('rotate', x_offset=0.03, reset=True)
    for _ in range(3):
        b.tick()
    k_before = b.states[-1].k_x_d
    b.t += 1.7e9                                     # a wall-clock stamp
    b.tick()
    assert b.states[-1].k_x_d < k_before + 50.0 < 3000.0, b.states[-1].k_x_d
    b.tick()                                          # and it goes on adapting from there, at the normal rate
    assert k_before < b.states[-1].k_x_d < k_before + 100.0


def test_invalid_parameter_is_refused(ros) -> None:
    b = Bench(ros)
    res = b.node.set_parameters([Parameter('mapping', value='magic')])
    assert not res[0].successful and 'mapping' in res[0].reason
    res = b.node.set_parameters([Parameter('k_rotate', value=[1.0, 2.0])])
    assert not res[0].successful
    assert b.node.set_parameters([Parameter('mapping', value='realized')])[0].successful
    b.targets('hold')
    b.tick()
    b.tick()
    assert b.states[-1].mapping == 'realized'


def test_wrench_read_from_cdr_bytes_matches_the_deserialized_message() -> None:
    """The planner reads the wrist wrenches straight from the serialized bytes: every frame_id length (the
    alignment of the doubles after it changes) gives the message's six numbers; a truncated buffer is refused
    (by the decoder and then the deserializer) instead of being read past its end, and the reason logged."""
    from rclpy.serialization import serialize_message

    from coman_valve_ros.nodes.common import decode_raw
    from coman_valve_ros.transport import cdr

    errors: list[str] = []

    class _Node:  # decode_raw's view of a node: its logger
        def get_logger(self):
            return type('L', (), {'error': staticmethod(lambda text, **_: errors.append(text))})()

    dec = cdr.Decoder(cdr.WRENCH_STAMPED)

    def wrench_from_cdr(raw: bytes) -> np.ndarray | None:  # what impedance_planner_node._on_wrench reads
        msg = decode_raw(_Node(), raw, dec, WrenchStamped)
        return None if msg is None else np.array(msg['wrench'])

    rng = np.random.default_rng(5)
    for n in range(12):
        m = WrenchStamped()
        m.header.frame_id = 'f' * n
        m.header.stamp.sec, m.header.stamp.nanosec = int(rng.integers(0, 2 ** 31)), int(rng.integers(0, 10 ** 9))
        v = rng.normal(scale=50.0, size=6)
        (m.wrench.force.x, m.wrench.force.y, m.wrench.force.z,
         m.wrench.torque.x, m.wrench.torque.y, m.wrench.torque.z) = v.tolist()
        raw = serialize_message(m)
        np.testing.assert_array_equal(wrench_from_cdr(raw), v)
    assert wrench_from_cdr(raw[:20]) is None
    assert len(errors) == 1 and 'WrenchStamped dropped' in errors[0]


def test_diagnostics_report_cycles_and_target_age(ros) -> None:
    """/diagnostics: cycles, ArmTargets received and the age of the targets each command used, in joint_states
    ticks (joint_states stamp - ArmTargets stamp, which manipulation_node sets to the joint_states it answered)."""
    from diagnostic_msgs.msg import DiagnosticArray
    diags = ros.collect(DiagnosticArray, names.DIAGNOSTICS)
    b = Bench(ros, diagnostics_period=0.3)
    b.tick()
    b.tick()
    b.targets('reach')          # stamped 0: replaced below by a properly stamped one
    stamp_t = b.t - 0.005       # the joint_states before the last one: two ticks old at the next tick
    msg = ArmTargets(phase='reach', joint_names=list(ARM_JOINTS), position=[float(v) for v in Q0],
                     velocity=[0.0] * 14)
    msg.header.frame_id = names.FRAME_TORSO
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(stamp_t), int(round((stamp_t % 1) * 1e9))
    L, R = _fk(b.kin, Q0)
    for T, pose in ((L, msg.left_hand), (R, msg.right_hand)):
        pose.position.x, pose.position.y, pose.position.z = (float(v) for v in T[:3, 3])
        o = pose.orientation
        o.x, o.y, o.z, o.w = matrix_to_quaternion(T[:3, :3])
    b.pub_tg.publish(msg)
    ros.spin_for(0.05)
    n0 = len(diags)
    b.tick()

    def window() -> dict[str, float] | None:   # the first window after n0 with a cycle in it
        for d in diags[n0:]:
            values = {kv.key: float(kv.value) for s in d.status for kv in s.values}
            if 'target_age_ticks_median' in values:
                return values
        return None
    ros.wait_until(lambda: window() is not None, 5.0, 'a diagnostics window with the last cycle')
    values = window()
    assert diags[-1].status[0].name == 'impedance_planner_node: targets'
    assert values['cycles_per_s'] > 0.0 and values['arm_targets_per_s'] > 0.0
    assert values['joint_states_period_ms'] == pytest.approx(5.0, abs=1e-6)
    assert values['target_age_ticks_median'] == 2.0 and values['fraction_targets_within_1_tick'] == 0.0


def test_idle_answers_every_joint_states_and_runs_whole_cycles_at_idle_cycle_rate(ros) -> None:
    """Nothing commanded: every joint_states is answered (the keepalive, with its stamp: lockstep goes on), but
    the whole cycle runs only idle_cycle_rate times per second of sim time; once targets arrive, every tick."""
    b = Bench(ros, idle_cycle_rate=20.0)           # one whole cycle per 0.05 s = per 10 ticks of 5 ms
    calls: list[float] = []
    real_answer = b.node.loop.answer

    def counting(q, t, *args, **kwargs):
        calls.append(t)
        return real_answer(q, t, *args, **kwargs)

    b.node.loop.answer = counting
    for _ in range(40):
        cmd = b.tick()
        assert len(cmd.position) == 0 and list(cmd.name) == list(ARM_JOINTS)
    assert 3 <= len(calls) <= 5, calls               # 0.2 s of sim time at 20 Hz (+ the first joint_states)
    assert all(b2 - a2 >= 0.05 - 1e-6 for a2, b2 in zip(calls, calls[1:]))
    b.targets('hold')
    n = len(calls)
    for _ in range(5):
        assert len(b.tick().position) == 14
    assert len(calls) == n + 5


def test_idle_safety_checks_still_trip(ros) -> None:
    """The idle whole cycles keep the wrist force check: 60 N sustained while nothing is commanded latches the
    fault (and the planner then holds the measured pose compliantly)."""
    b = Bench(ros)                                     # default idle_cycle_rate
    b.tick()
    for _ in range(60):
        cmd = b.tick(wrench=np.array([0.0, 0.0, 60.0]))
        if b.faults[-1].data:
            break
    ros.wait_until(lambda: b.faults[-1].data != '', 5.0, 'fault published while idle')
    assert 'wrist force' in b.faults[-1].data
    cmd = b.tick()
    np.testing.assert_allclose(cmd.position, Q0, atol=1e-12)


def test_no_keepalive_when_the_sim_clock_is_paced(ros) -> None:
    """A paced sim waits for no answer: while nothing is commanded the planner stays silent; commands go out as
    soon as something is commanded; back in lockstep the keepalive resumes."""
    from coman_valve_ros.nodes.qos import LATCHED as latched
    b = Bench(ros)
    b.tick()                                           # unknown mode: answered
    mode = ros.make_node('clock_mode_source').create_publisher(String, names.SIM_CLOCK_MODE, latched)
    mode.publish(String(data='paced'))
    ros.wait_until(lambda: b.node._sim_paced, 5.0, 'planner saw the paced clock')
    n = len(b.cmds)
    for _ in range(12):
        b.t += 0.005
        js = JointState(name=list(ARM_JOINTS), position=[float(v) for v in Q0], velocity=[0.0] * 14,
                        effort=[0.0] * 14)
        js.header.stamp.sec, js.header.stamp.nanosec = int(b.t), int(round((b.t % 1) * 1e9))
        b.pub_js.publish(js)
        ros.spin_for(0.02)
    assert len(b.cmds) == n                            # 12 idle joint_states (whole cycles among them), no answer
    b.targets('hold')
    assert len(b.tick().position) == 14                # commanded: every joint_states answered, paced or not
    mode.publish(String(data='lockstep'))
    ros.wait_until(lambda: not b.node._sim_paced, 5.0, 'planner saw the lockstep clock')
