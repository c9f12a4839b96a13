"""Acceptance tests of the pure simulation (issue 3): impedance, valve, commands, grasp, determinism.

The world is stepped directly (no ROS): ComanWorld.step() runs the 1 kHz joint impedance law.
"""
from __future__ import annotations

import numpy as np
import pytest

from coman_valve_ros import names
from coman_valve_ros.simulation.impedance import CommandRejected, ImpedanceCommand
from coman_valve_ros.model import coman_urdf_path
from coman_valve_ros.simulation.valve import ValveParams
from coman_valve_ros.simulation.world import ComanWorld, ResetOptions, WorldConfig, valve_from_request

ARM = names.LEFT_ARM_JOINTS
# Arm bent so the Jacobian is well conditioned (no joint near a limit).
BENT = {'LShSag': -0.6, 'LShLat': 0.3, 'LShYaw': 0.2, 'LElbj': -1.2, 'LForearmPlate': 0.1, 'LWrj1': 0.1,
        'LWrj2': 0.1}


def _cmd(q: dict[str, float], k: float | list[float], d: float = 5.0, stamp: float = 0.0) -> ImpedanceCommand:
    n = list(q)
    kk = np.full(len(n), k) if np.isscalar(k) else np.asarray(k, dtype=float)
    return ImpedanceCommand(n, np.array([q[j] for j in n]), np.zeros(len(n)), kk, np.full(len(n), d),
                            np.zeros(len(n)), stamp)


@pytest.fixture(scope='module')
def world():
    w = ComanWorld(WorldConfig(valve=None))
    yield w
    w.close()


def _pin_jacobian(q_world: dict[str, float]) -> np.ndarray:
    """3x7 linear Jacobian of the left hand origin (world-aligned) w.r.t. the left arm joints."""
    pin = pytest.importorskip('pinocchio')
    model = pin.buildModelFromUrdf(coman_urdf_path())
    data = model.createData()
    q = pin.neutral(model)
    for name, v in q_world.items():
        q[model.joints[model.getJointId(name)].idx_q] = v
    fid = model.getFrameId('left_hand')
    j = pin.computeFrameJacobian(model, data, q, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    cols = [model.joints[model.getJointId(n)].idx_v for n in ARM]
    return j[:3, cols]


def _deflection(world: ComanWorld, k: float, force: np.ndarray) -> tuple[np.ndarray, dict[str, float]]:
    world.reset(ResetOptions(valve=None))
    world.set_command(_cmd(BENT, k, d=4.0))
    # The waist and neck stay as stiff as allowed so that only the arm deflects.
    world.set_command(_cmd({'WaistLat': 0.0, 'WaistSag': 0.0, 'WaistYaw': 0.0}, 1500.0, d=30.0))
    world.step(1500)
    q0 = world.joint_state()
    world.set_external_force('left_hand', force)
    world.step(2500)
    world.set_external_force('left_hand', None)
    q1 = world.joint_state()
    sel = [q0.names.index(n) for n in ARM]
    at = {n: float(q0.position[q0.names.index(n)]) for n in (*ARM, *names.WAIST_JOINTS)}
    return q1.position[sel] - q0.position[sel], at


def test_impedance_deflection_matches_compliance_and_halves_with_double_k(world):
    force = np.array([0.0, 3.0, -6.0])      # [N] world frame at the left hand origin
    dq, at = _deflection(world, 150.0, force)
    jac = _pin_jacobian(at)
    expected = (jac.T @ force) / 150.0
    err = np.linalg.norm(dq - expected) / np.linalg.norm(expected)
    assert err < 0.10, (dq, expected, err)
    dq2, _ = _deflection(world, 300.0, force)
    ratio = np.linalg.norm(dq2) / np.linalg.norm(dq)
    assert abs(ratio - 0.5) < 0.05, ratio


def test_initial_posture_is_held_with_gravity_compensation(world):
    world.reset(ResetOptions(valve=None))
    s0 = world.joint_state()
    world.step(1000)
    s1 = world.joint_state()
    sel = [s0.names.index(n) for n in (*ARM, *names.RIGHT_ARM_JOINTS, *names.WAIST_JOINTS)]
    assert np.max(np.abs(s1.position[sel] - s0.position[sel])) < 2e-3
    assert np.max(np.abs(s1.velocity[sel])) < 1e-2


def test_bad_commands_are_rejected_and_last_good_kept(world):
    world.reset(ResetOptions(valve=None))
    good = _cmd({'LElbj': -0.8}, 200.0)
    world.set_command(good)
    before = (world.controller.q_d.copy(), world.controller.k.copy())
    bad = [
        _cmd({'LElbow': -0.5}, 200.0),                                         # unknown name
        _cmd({'LElbj': float('nan')}, 200.0),                                  # NaN
        ImpedanceCommand(['LElbj', 'RElbj'], np.array([-0.5]), np.zeros(2), np.full(2, 100.0),
                         np.ones(2), np.zeros(2)),                              # length mismatch
        _cmd({'LElbj': -0.5, 'RElbj': -0.5}, [100.0, float('inf')]),            # inf stiffness
        _cmd({'LFingerMainProx': 0.5}, 1.0),                                    # fingers: not a robot joint
    ]
    for cmd in bad:
        with pytest.raises(CommandRejected) as info:
            world.set_command(cmd)
        assert info.value.reason
        np.testing.assert_array_equal(world.controller.q_d, before[0])
        np.testing.assert_array_equal(world.controller.k, before[1])
    # Out-of-bounds gains are clamped (and reported), not rejected.
    rep = world.set_command(_cmd({'LWrj1': 0.0}, 1e6, d=1e3))
    assert rep.stiffness_clamped == ['LWrj1'] and rep.damping_clamped == ['LWrj1']
    i = world.controller.index['LWrj1']
    assert world.controller.k[i] == world.controller.bounds.k_max[i]


def test_max_gains_are_stable(world):
    """At the configured upper bounds the explicit 1 kHz impedance must not oscillate or blow up."""
    world.reset(ResetOptions(valve=None))
    b = world.controller.bounds
    n = list(world.controller.joints)
    world.set_command(ImpedanceCommand(n, world.controller.q_d.copy(), np.zeros(len(n)), b.k_max.copy(),
                                       b.d_max.copy(), np.zeros(len(n))))
    world.set_external_force('right_hand', np.array([5.0, 0.0, 0.0]))
    world.step(300)
    world.set_external_force('right_hand', None)
    world.step(700)
    s = world.joint_state()
    assert np.all(np.isfinite(s.position))
    assert np.max(np.abs(s.velocity[:31])) < 0.05


def _valve_world_torque(world: ComanWorld, torque: float, steps: int) -> None:
    axis = world.valve.rotation[:, 2]
    import pybullet as pb
    for _ in range(steps):
        pb.applyExternalTorque(world.valve.body, 0, (torque * axis).tolist(), pb.WORLD_FRAME,
                               physicsClientId=world.cid)
        world.step(1)


def test_valve_friction_and_spring(world):
    world.reset(ResetOptions(valve=ValveParams(friction_torque=2.0, spring_stiffness=0.0, viscous_damping=0.0)))
    _valve_world_torque(world, 1.5, 500)            # below the friction torque: stays still
    assert abs(world.valve.angle) < 1e-3
    _valve_world_torque(world, 3.0, 500)            # above: turns, accelerated by (3 - 2) Nm / I
    inertia = world.valve.params.wheel_mass * world.valve.params.radius ** 2
    expected = 0.5 * (1.0 / inertia) * 0.5 ** 2
    assert world.valve.angle > 0.5 * expected, (world.valve.angle, expected)
    world.set_valve_dynamics(0.1, 5.0, 0.3)         # spring returns it (to within friction / k)
    world.step(4000)
    assert abs(world.valve.angle) < 0.1 / 5.0 + 0.01, world.valve.angle


def test_valve_request_faces_robot_and_validates():
    base = ValveParams()
    v = valve_from_request(np.array([0.6, 0.2, 0.0]), None, 0.9, (0.0, 0.0, 0.0), base)
    z = np.asarray(v.rotation)[:, 2]
    to_robot = -np.array([0.6, 0.2]) / np.linalg.norm([0.6, 0.2])
    np.testing.assert_allclose(z[:2], to_robot, atol=1e-9)
    assert v.position[2] == 0.9
    with pytest.raises(ValueError):
        ValveParams(radius=0.5).validate()
    with pytest.raises(ValueError, match='position'):
        ValveParams(position=(float('nan'), 0.0, 0.85)).validate()


def test_grasp_constraint_only_when_closed_on_the_rim():
    """Arms forward, valve rim through both palms: closing grasps, the arms then turn the valve."""
    w = ComanWorld(WorldConfig(valve=None))
    try:
        fwd = {'LShSag': -1.5708, 'LShLat': 0.0, 'LElbj': 0.0, 'RShSag': -1.5708, 'RShLat': 0.0, 'RElbj': 0.0}
        for n, v in fwd.items():
            w.config.posture[n] = v
        w.reset(ResetOptions(valve=None))
        pl, rl = w.link_pose('left_hand')
        pr, _ = w.link_pose('right_hand')
        hub = (pl + pr) / 2
        radius = float(np.linalg.norm(pl - pr) / 2)
        valve = valve_from_request(hub, None, 0.0, (0.0, 0.0, 0.0),
                                   ValveParams(radius=radius, friction_torque=0.5))
        w.reset(ResetOptions(valve=valve))
        w.step(200)
        assert not w.grasped('left') and not w.grasped('right')     # open hands: no grasp
        w.set_hands(1.0, 1.0, 60.0)
        w.step(800)
        assert w.grasped('left') and w.grasped('right'), w.events
        # Turn with the arms' joint impedance: left hand down, right hand up = positive rotation about the
        # valve z (= -x world) against 0.5 Nm friction; both grasps must hold.
        w.set_command(_cmd({'LShSag': -1.5708 + 0.1, 'RShSag': -1.5708 - 0.1}, 200.0, d=4.0))
        w.step(1500)
        assert w.valve.angle > 0.15, w.valve.angle
        assert w.grasped('left') and w.grasped('right'), w.events
        w.set_hands(0.0, 0.0)
        w.step(600)
        assert not w.grasped('left') and not w.grasped('right')
    finally:
        w.close()


def test_hand_far_from_rim_does_not_grasp(world):
    world.reset(ResetOptions())                    # default valve, 1 m ahead: out of reach
    world.set_hands(1.0, 1.0)
    world.step(600)
    assert not world.grasped('left') and not world.grasped('right')


def test_pure_world_is_deterministic():
    def run() -> np.ndarray:
        w = ComanWorld(WorldConfig())
        try:
            w.set_command(_cmd(BENT, 150.0))
            w.set_hands(0.7, 0.3)
            out = []
            for _ in range(40):
                w.step(5)
                out.append(w.joint_state().position.copy())
            out.append(w.render_camera().depth.ravel()[::97].astype(float))
            return np.concatenate(out)
        finally:
            w.close()
    a, b = run(), run()
    assert np.array_equal(a, b, equal_nan=True)


def test_wrench_sign_and_imu_at_rest(world):
    """Hanging hand: the sensor feels the distal weight along +z (sensor z points to the fingers at zero
    wrist angles); an environment push on the hand along +x world shows up as +x force."""
    world.reset(ResetOptions(valve=None))
    arm0 = {n: 0.0 for n in ARM}
    world.set_command(_cmd(arm0, 300.0, d=5.0))
    world.step(2000)
    f0 = world.wrench('left')
    distal = 0.91                                     # [kg] sensor link + wrist + hand + fingers (URDF)
    assert abs(f0[2] - distal * 9.81) < 0.3, f0
    assert np.linalg.norm(f0[:2]) < 0.3
    world.set_external_force('left_hand', np.array([4.0, 0.0, 0.0]))
    world.step(1500)
    f1 = world.wrench('left')
    # joint_state() reads the F/T joints with the others; wrench() reuses that reading only while no step ran
    world.joint_state()
    assert np.array_equal(world.wrench('left'), f1)
    world.set_external_force('left_hand', np.array([40.0, 0.0, 0.0]))
    world.step(1)                                     # a new physics state: a fresh reading, not the cached one
    f_fresh = world.wrench('left')
    assert np.linalg.norm(f_fresh[:3] - f1[:3]) > 1.0, (f_fresh, f1)
    world.joint_state()
    np.testing.assert_array_equal(world.wrench('left'), f_fresh)
    world.step(1500)
    world.set_external_force('left_hand', np.array([4.0, 0.0, 0.0]))
    world.step(1500)
    f1 = world.wrench('left')
    world.set_external_force('left_hand', None)
    _, r_sensor = world.link_pose('left_ft_sensor')
    f1_world = r_sensor @ f1[:3]
    f0_world = r_sensor @ f0[:3]
    assert abs((f1_world - f0_world)[0] - 4.0) < 0.4, (f1_world, f0_world)
    imu = world.imu()
    np.testing.assert_allclose(imu.linear_acceleration, [0.0, 0.0, 9.81], atol=1e-9)


def test_walker_respects_limits():
    from coman_valve_ros.interfaces import BaseStepStatusCode
    from coman_valve_ros.simulation.walker import BaseWalker, WalkerLimits
    ACCEPTED, DONE, REJECTED = BaseStepStatusCode.ACCEPTED, BaseStepStatusCode.DONE, BaseStepStatusCode.REJECTED
    lim = WalkerLimits(max_linear_velocity=0.2, max_linear_acceleration=0.5)
    w = BaseWalker(lim)
    w.reset((0.0, 0.0, 0.0))
    assert w.request(1, 0.3, 0.0, 0.0, 0.1)[0].status == ACCEPTED
    assert w.request(2, 0.1, 0.0, 0.0, 0.1)[0].status == REJECTED        # busy
    vmax = amax = 0.0
    events = []
    for _ in range(10000):
        events += w.update(0.001)
        vmax = max(vmax, float(np.hypot(*w.velocity[:2])))
        amax = max(amax, float(np.hypot(*w.acceleration[:2])))
        if events:
            break
    assert events and events[0].status == DONE
    assert vmax <= 0.2 + 1e-6 and amax <= 0.5 + 1e-6
    np.testing.assert_allclose(w.pose, [0.3, 0.0, 0.0], atol=1e-12)
    assert w.request(3, float('nan'), 0.0, 0.0, 1.0)[0].status == REJECTED


def test_closed_hand_across_the_rim_does_not_grasp():
    """Palm centre on the rim but the hand rolled 90 deg about its approach axis (the tube runs along the
    fingers' closing direction y instead of along x_hand): the alignment condition refuses the grasp."""
    w = ComanWorld(WorldConfig(valve=None))
    try:
        fwd = {'LShSag': -1.5708, 'LElbj': 0.0, 'LForearmPlate': 1.5708, 'RShSag': -1.5708, 'RElbj': 0.0,
               'RForearmPlate': -1.5708}
        w.config.posture.update(fwd)
        w.reset(ResetOptions(valve=None))
        pl, _ = w.link_pose('left_hand')
        pr, _ = w.link_pose('right_hand')
        valve = valve_from_request((pl + pr) / 2, None, 0.0, (0.0, 0.0, 0.0),
                                   ValveParams(radius=float(np.linalg.norm(pl - pr) / 2)))
        w.reset(ResetOptions(valve=valve))
        w.set_hands(1.0, 1.0)
        w.step(800)
        assert not w.grasped('left') and not w.grasped('right')
        assert w.hands['left'].sigma > 0.9
    finally:
        w.close()


def test_valve_position_ahead_of_torso(world):
    from coman_valve_ros.simulation.world import valve_position_ahead_of_torso
    start = (0.5, -0.3, 0.7)
    world.reset(ResetOptions(robot_start=start, valve=None))
    p = valve_position_ahead_of_torso(start, 0.4, 0.84)
    torso, r = world.link_pose('torso')
    np.testing.assert_allclose(r.T @ (p - torso), [0.4, 0.0, 0.84 - torso[2]], atol=1e-6)


def test_walking_acceleration_is_felt_by_the_arms(world):
    world.reset(ResetOptions(valve=None))
    world.set_command(_cmd({'LShSag': -0.3, 'LElbj': -1.0}, 20.0, d=1.0))    # a soft arm
    world.step(3000)  # settle from the initial posture (arms down) before the step starts
    s0 = world.joint_state()
    i = s0.names.index('LShSag')
    world.request_step(1, 0.4, 0.0, 0.0, 0.5)            # lengthened to 3 s by the speed limit
    dev = []
    for _ in range(62):
        world.step(50)
        dev.append(world.joint_state().position[i] - s0.position[i])
    dev = np.array(dev)
    assert dev[:30].max() > 0.004          # accelerating forward: the arm lags (swings back, ShSag > 0)
    assert dev[30:].min() < -0.004         # braking: it swings forward
    np.testing.assert_allclose(world.base_pose()[0][:2], [0.4, 0.0], atol=1e-6)


def test_valve_intersecting_the_robot_is_reported(world):
    world.reset(ResetOptions(valve=None))
    hand, _ = world.link_pose('left_hand')
    v = valve_from_request(hand, None, 0.6, (0.0, 0.0, 0.0), ValveParams(radius=0.15))   # hub in the palm
    world.reset(ResetOptions(valve=v))
    assert any('intersects the robot' in e for e in world.events), world.events


def test_command_apply_per_joint_in_any_order_with_ignored_legs_and_clamps(world):
    """JointImpedanceController.apply (vectorised over the named joints, cached per name order) takes over
    exactly the named joints in the command's order, reports clamps and ignored (leg) joints in that order,
    and leaves the other joints alone - also for a second command with the same names and new values."""
    world.reset(ResetOptions(valve=None))
    c = world.controller
    b = c.bounds
    leg = next(n for n in names.ROBOT_JOINTS if n not in c.index)       # accepted but not torque-driven
    order = ['RElbj', leg, 'LWrj1', 'LShSag', 'RWrj2']
    for trial in range(2):
        q0, k0, d0 = c.q_d.copy(), c.k.copy(), c.d.copy()
        i = [c.index[n] if n in c.index else None for n in order]
        pos = np.array([b.q_max[i[0]] + 1.0, 0.0, 0.1 * trial, b.q_min[i[3]] - 1.0, -0.2])
        stf = np.array([50.0 + trial, 10.0, 1e6, 60.0, b.k_min[i[4]]])
        dmp = np.array([1.0, 1.0, 2.0, 1e4, 3.0 + trial])
        vel, eff = np.arange(5.0), -np.arange(5.0)
        rep = world.set_command(ImpedanceCommand(order, pos, vel, stf, dmp, eff, 0.0))
        assert rep.ignored == [leg]
        assert rep.position_clamped == ['RElbj', 'LShSag']
        assert rep.stiffness_clamped == ['LWrj1']
        assert rep.damping_clamped == ['LShSag']
        for j in range(len(order)):
            if i[j] is None:
                continue
            assert c.q_d[i[j]] == min(max(pos[j], b.q_min[i[j]]), b.q_max[i[j]])
            assert c.k[i[j]] == min(max(stf[j], b.k_min[i[j]]), b.k_max[i[j]])
            assert c.d[i[j]] == min(max(dmp[j], b.d_min[i[j]]), b.d_max[i[j]])
            assert c.qd_d[i[j]] == vel[j] and c.tau_ff[i[j]] == eff[j] and c.commanded[i[j]]
        rest = np.setdiff1d(np.arange(len(c.joints)), [x for x in i if x is not None])
        np.testing.assert_array_equal(c.q_d[rest], q0[rest])
        np.testing.assert_array_equal(c.k[rest], k0[rest])
        np.testing.assert_array_equal(c.d[rest], d0[rest])


def test_controller_fast_path_equals_field_by_field_path():
    """JointImpedanceController.apply's [5, n] path (a name order seen before, full fields) gives exactly what
    the field-by-field path gives: set-points, gains, clamp reports, ignored names."""
    from coman_valve_ros.simulation.impedance import JointBounds, JointImpedanceController

    joints = ('a', 'b', 'c', 'd')
    n = len(joints)
    b = JointBounds(k_min=np.full(n, 5.0), k_max=np.full(n, 500.0), d_min=np.full(n, 0.5), d_max=np.full(n, 20.0),
                    effort=np.full(n, 50.0), q_min=np.full(n, -1.0), q_max=np.full(n, 1.0))
    ctrls = [JointImpedanceController(joints, b, np.zeros(n), np.full(n, 100.0), np.ones(n), accepted_names=('leg',))
             for _ in range(2)]
    rng = np.random.default_rng(2)
    order = ['c', 'leg', 'a', 'd', 'b']
    fast_used = 0
    for i in range(200):
        m = len(order)
        cmd = ImpedanceCommand(order, rng.uniform(-1.5, 1.5, m), rng.normal(size=m), rng.uniform(0.0, 700.0, m),
                               rng.uniform(0.0, 30.0, m), rng.normal(size=m), float(i))
        fast = ctrls[0]._apply_full(cmd)
        rep_fast = fast if fast is not None else ctrls[0].apply(cmd)
        fast_used += fast is not None
        ctrls[1].validate(cmd)
        ctrls[1]._apply_full = lambda c: None            # the field-by-field path only
        rep_slow = ctrls[1].apply(cmd)
        for f in ('q_d', 'qd_d', 'k', 'd', 'tau_ff', 'commanded'):
            np.testing.assert_array_equal(getattr(ctrls[0], f), getattr(ctrls[1], f), err_msg=f)
        assert rep_fast == rep_slow
        assert ctrls[0].last_stamp == ctrls[1].last_stamp == float(i)
    assert fast_used >= 199                                  # all but the first command (its order is new)
    # a bad command is left to the field-by-field path, which names the culprit; nothing is taken over
    before = ctrls[0].q_d.copy()
    bad = ImpedanceCommand(order, np.array([0.1, 0.0, np.nan, 0.0, 0.0]), np.zeros(5), np.full(5, 50.0),
                           np.ones(5), np.zeros(5), 999.0)
    assert ctrls[0]._apply_full(bad) is None
    with pytest.raises(CommandRejected, match='position of a is not finite'):
        ctrls[0].apply(bad)
    np.testing.assert_array_equal(ctrls[0].q_d, before)
