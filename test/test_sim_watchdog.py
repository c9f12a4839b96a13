"""Controller watchdog of the simulator: a dead controller leaves the robot compliant and still.

Pure rules (CommandWatchdog), the controller's compliant hold, the physics of the hold (ComanWorld stepped
directly) and sim_node end to end (paced as fast as possible: the sim-time timeout; lockstep: the command
publisher disappears).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message

from coman_valve_msgs.msg import JointImpedanceCommand
from coman_valve_ros import names
from coman_valve_ros.simulation.impedance import ImpedanceCommand, JointBounds, JointImpedanceController
from coman_valve_ros.simulation.watchdog import CommandWatchdog, WatchdogConfig, WatchdogConfigError
from coman_valve_ros.simulation.world import TORQUE_JOINTS, ComanWorld, ResetOptions, WorldConfig
from sensor_msgs.msg import JointState
from std_msgs.msg import String

ARMS = (*names.LEFT_ARM_JOINTS, *names.RIGHT_ARM_JOINTS)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


# ------------------------------------------------------------------------------------------ pure rules
def test_rules_timeout_resume_and_not_before_first_command():
    wd = CommandWatchdog(WatchdogConfig(command_timeout=0.25))
    assert wd.check(100.0) == '' and wd.status() == 'ok'          # never commanded: the initial hold stays
    assert not wd.command_accepted(1.0)
    assert wd.check(1.2, publishers=1) == ''
    reason = wd.check(1.25, publishers=1)
    assert reason == 'no joint impedance command for 0.25 s'
    assert wd.tripped and wd.trip_time == 1.25
    assert wd.status().startswith('tripped: no joint impedance command for 0.25 s')
    assert wd.check(5.0, publishers=0) == ''                       # latched: one trip, one log
    # computed from a state at or before the trip: stale; a state published after it: a resume
    assert wd.stale(1.2499) and wd.stale(1.25) and not wd.stale(1.255) and not wd.stale(7.0)
    assert wd.command_accepted(5.0)                                 # resume clears it
    assert wd.status() == 'ok' and not wd.tripped
    assert not wd.command_accepted(5.001)                           # only the first one is a "resume"
    wd.reset()                                                      # world reset: disarmed again
    assert wd.check(100.0, publishers=0) == ''


def test_rules_publisher_gone_and_lockstep_unanswered():
    wd = CommandWatchdog(WatchdogConfig(command_timeout=10.0))
    wd.command_accepted(0.0)
    assert wd.check(0.1, publishers=0) == ''           # never saw a publisher poll > 0 (e.g. a one-shot pub)
    assert wd.check(0.1, publishers=2) == ''
    assert wd.check(0.105, publishers=0) == 'joint impedance command publisher gone'
    # Delivered with no publisher left: queued by the dead one, stale whatever its stamp.
    assert 'publisher is gone' in wd.stale(0.11, publishers=0) and 'publisher is gone' in wd.stale(9.0, publishers=0)
    assert 'not after the trip' in wd.stale(0.1, publishers=1) and 'not after the trip' in wd.stale(0.105, 1)
    assert wd.stale(0.11, publishers=1) == '' and wd.stale(0.11) == ''
    wd.command_accepted(0.2)
    assert wd.check(0.3, publishers=0) == ''           # a resumed controller must be seen again first
    assert wd.check(0.3, publishers=1, lockstep_unanswered=2.0).startswith('lockstep: no joint impedance')


def test_zero_timeout_disables_and_config_is_validated():
    wd = CommandWatchdog(WatchdogConfig(command_timeout=0.0))
    wd.command_accepted(0.0)
    assert wd.check(1e6, publishers=1) == '' and wd.check(1e6, publishers=0) == ''
    assert wd.check(1e6, lockstep_unanswered=2.0) == ''
    assert wd.status() == 'disabled'
    for bad in ({'command_timeout': -1.0}, {'hold_stiffness': math.nan}, {'hold_damping': -0.1}):
        with pytest.raises(WatchdogConfigError):
            CommandWatchdog(WatchdogConfig(**bad))


def test_controller_hold_only_commanded_joints_clamped_gains():
    n = 3
    b = JointBounds(k_min=np.full(n, 5.0), k_max=np.array([1000.0, 30.0, 1000.0]), d_min=np.zeros(n),
                    d_max=np.array([20.0, 2.0, 20.0]), effort=np.full(n, 50.0), q_min=np.full(n, -1.0),
                    q_max=np.full(n, 1.0))
    c = JointImpedanceController(('a', 'b', 'c'), b, np.zeros(n), np.full(n, 500.0), np.full(n, 10.0))
    c.apply(ImpedanceCommand(['a', 'b'], np.array([0.5, 0.5]), np.array([1.0, 1.0]), np.array([800.0, 20.0]),
                             np.array([8.0, 1.0]), np.array([3.0, 3.0])))
    held = c.compliant_hold(np.array([0.2, 1.5, 0.7]), k_hold=40.0, d_hold=4.0)
    assert held.tolist() == [True, True, False]
    np.testing.assert_array_equal(c.q_d, [0.2, 1.0, 0.0])          # measured (in the limits); 'c' untouched
    np.testing.assert_array_equal(c.k, [40.0, 20.0, 500.0])        # min(K, hold); already softer stays
    np.testing.assert_array_equal(c.d, [4.0, 2.0, 10.0])           # hold damping, clamped to d_max
    np.testing.assert_array_equal(c.qd_d, [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(c.tau_ff, [0.0, 0.0, 0.0])


def test_soft_resume_moves_the_set_point_from_the_held_pose_to_the_command():
    n = 2
    b = JointBounds(k_min=np.zeros(n), k_max=np.full(n, 1000.0), d_min=np.zeros(n), d_max=np.full(n, 20.0),
                    effort=np.full(n, 500.0), q_min=np.full(n, -2.0), q_max=np.full(n, 2.0))
    c = JointImpedanceController(('a', 'b'), b, np.zeros(n), np.full(n, 100.0), np.zeros(n))
    held = np.array([0.1, -0.1])
    c.compliant_hold(held, k_hold=40.0, d_hold=0.0)
    # The resumed command: stiff, its set-point 0.5 rad away from where the arm is held.
    c.apply(ImpedanceCommand(['a', 'b'], np.array([0.6, 0.4]), np.zeros(n), np.full(n, 800.0), np.zeros(n),
                             np.zeros(n)))
    c.soft_resume(held, 4)
    zeros = np.zeros(n)
    taus = [c.torque(held, zeros, zeros).copy() for _ in range(5)]
    # 800 Nm/rad x 0.5 rad = 400 Nm at once without the ramp; with it a quarter of that per step.
    np.testing.assert_allclose(taus[0], 800.0 * 0.25 * 0.5 * np.ones(n))
    np.testing.assert_allclose(taus[3], 800.0 * 0.5 * np.ones(n))
    np.testing.assert_allclose(taus[4], taus[3])           # ramp over: the plain command
    assert np.all(np.diff(np.stack(taus)[:4], axis=0) > 0)
    # A second trip in the middle of the next ramp holds where the arm is: the ramp is cancelled, it does not
    # blend the new hold back toward the first held pose.
    c.soft_resume(held, 10)
    c.torque(held, zeros, zeros)
    here = np.array([0.3, 0.2])
    c.compliant_hold(here, k_hold=40.0, d_hold=0.0)
    assert c.resume_step() is None
    np.testing.assert_allclose(c.torque(here, zeros, zeros), zeros, atol=1e-12)


# ------------------------------------------------------------------------------------ physics of the hold
def _stiff_target(ctrl: JointImpedanceController) -> np.ndarray:
    """Arm set-points 0.3 rad from the current q_d, toward the middle of each joint's range [rad]."""
    ix = [ctrl.index[j] for j in ARMS]
    q0, lo, hi = ctrl.q_d[ix], ctrl.bounds.q_min[ix], ctrl.bounds.q_max[ix]
    return q0 + 0.3 * np.where(q0 - lo > hi - q0, -1.0, 1.0)


def _stiff_cmd(q: np.ndarray, k: float = 800.0, d: float = 8.0) -> ImpedanceCommand:
    n = len(ARMS)
    return ImpedanceCommand(list(ARMS), q, np.zeros(n), np.full(n, k), np.full(n, d), np.zeros(n))


@pytest.fixture(scope='module')
def world():
    w = ComanWorld(WorldConfig(valve=None))
    yield w
    w.close()


def _arm_trace(world: ComanWorld, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    sel = [names.ROBOT_JOINTS.index(j) for j in ARMS]
    pos, vel = [], []
    for _ in range(int(round(seconds * 100))):
        world.step(10)
        s = world.joint_state()
        pos.append(s.position[sel])
        vel.append(s.velocity[sel])
    return np.array(pos), np.array(vel)


def test_world_hold_after_stiff_command_is_compliant_and_still(world):
    world.reset(ResetOptions(valve=None))
    ctrl = world.controller
    ix = [ctrl.index[j] for j in ARMS]
    world.set_hands(0.7, 0.3)
    world.set_command(_stiff_cmd(_stiff_target(ctrl)))
    world.step(1000)
    k_before = ctrl.k[ix].copy()
    assert k_before.min() >= 300.0                                    # really stiff (clamped to k_max)
    q_trip = world.hold_compliant(40.0, 4.0)
    assert np.all(ctrl.k[ix] <= 40.0) and np.all(ctrl.d[ix] == 4.0)
    np.testing.assert_array_equal(ctrl.q_d[ix], q_trip[ix])
    waist = [ctrl.index[j] for j in names.WAIST_JOINTS]
    assert np.all(ctrl.k[waist] == 800.0)                             # never commanded: initial hold kept
    pos, vel = _arm_trace(world, 2.0)
    drift = np.abs(pos - q_trip[ix]).max()
    print(f'hold after a settled stiff command: drift {drift * 1e3:.2f} mrad, |qd| max {np.abs(vel).max():.4f}')
    assert drift < 3e-3 and np.abs(vel).max() < 0.05
    # The SoftHands keep their closure (opening could drop what they hold).
    assert world.hands['left'].sigma == pytest.approx(0.7, abs=0.01)
    assert world.hands['right'].sigma == pytest.approx(0.3, abs=0.01)


def test_world_hold_mid_swing_stops_short_of_the_stiff_set_point(world):
    world.reset(ResetOptions(valve=None))
    ctrl = world.controller
    ix = [ctrl.index[j] for j in ARMS]
    q0 = ctrl.q_d[ix].copy()
    target = _stiff_target(ctrl)
    world.set_command(_stiff_cmd(target))
    world.step(20)                                                    # the arms are swinging fast now
    q_trip = world.hold_compliant(40.0, 4.0)[ix]
    pos, vel = _arm_trace(world, 2.0)
    # Without the hold every joint would get all the way (0.3 rad) to the stiff set-point.
    progress = (pos - q0) * np.sign(target - q0)
    print(f'hold mid-swing: at most {progress.max():.3f} of the 0.3 rad, overshoot {np.abs(pos - q_trip).max():.3f}')
    assert progress.max() < 0.25
    assert np.abs(pos[-1] - q_trip).max() < 2e-3 and np.abs(vel[-20:]).max() < 0.02


def test_world_soft_resume_ramps_the_simulated_arm(world):
    """The fused torque law of ComanWorld.step (not only JointImpedanceController.torque) follows the soft
    resume: a stiff command 0.3 rad away from the held pose swings the arm much slower with the ramp."""
    peaks = {}
    for ramp in (0, 500):
        world.reset(ResetOptions(valve=None))
        ctrl = world.controller
        world.set_command(_stiff_cmd(ctrl.q_d[[ctrl.index[j] for j in ARMS]].copy()))
        world.step(200)
        held = world.hold_compliant(40.0, 4.0)
        world.step(200)
        world.set_command(_stiff_cmd(_stiff_target(ctrl)))
        ctrl.soft_resume(held, ramp)
        _, vel = _arm_trace(world, 0.3)
        peaks[ramp] = float(np.abs(vel).max())
        assert ctrl._resume_from is None or ramp > 300          # a 500-step ramp is still running at 0.3 s
    print(f'peak arm speed after a hold: {peaks[0]:.2f} rad/s snapping, {peaks[500]:.2f} rad/s with the ramp')
    assert peaks[500] < 0.5 * peaks[0]


# --------------------------------------------------------------------------------------------- sim_node
class _FakeController:
    """Answers every joint_states with ``self.cmd`` (while ``self.on``) on its own node."""

    def __init__(self, ros) -> None:
        self.node = ros.make_node('fake_impedance_controller')
        self.pub = self.node.create_publisher(JointImpedanceCommand, names.JOINT_IMPEDANCE_CMD, 10)
        self.on = True
        self.last_sent = -1.0
        self.q: np.ndarray | None = None
        self.k, self.d = 800.0, 8.0
        self.node.create_subscription(JointState, names.JOINT_STATES, self._on_js, 10)

    def _on_js(self, msg: JointState) -> None:
        if not self.on or self.q is None:
            return
        c = JointImpedanceCommand()
        c.header.stamp = msg.header.stamp
        c.name = list(ARMS)
        c.position = self.q.tolist()
        c.stiffness = [self.k] * len(ARMS)
        c.damping = [self.d] * len(ARMS)
        self.pub.publish(c)
        self.last_sent = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def _sim(ros, **params):
    from coman_valve_ros.nodes.sim_node import SimNode
    overrides = [Parameter('camera_enabled', value=False)] + [Parameter(k, value=v) for k, v in params.items()]
    return ros.add(SimNode(context=ros.context, parameter_overrides=overrides))


def test_sim_node_timeout_trips_holds_still_resumes_and_can_be_disabled(ros):
    ctl = _FakeController(ros)
    status = ros.collect(String, names.SIM_WATCHDOG, LATCHED)
    js = ros.collect(JointState, names.JOINT_STATES, QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE))
    sim = _sim(ros, clock_mode='paced', real_time_factor=0.0)
    measured: list[tuple[float, np.ndarray]] = []
    hold = sim.world.hold_compliant

    def spy(*args, **kwargs):
        measured.append((sim.world.time, sim.world.joint_state().position.copy()))
        return hold(*args, **kwargs)
    sim.world.hold_compliant = spy
    ctrl = sim.world.controller
    ix = [ctrl.index[j] for j in ARMS]
    sel = [names.ROBOT_JOINTS.index(j) for j in ARMS]
    ros.wait_until(lambda: status and status[-1].data == 'ok', 10.0, 'watchdog ok at start')
    ctl.q = _stiff_target(ctrl)
    ros.wait_until(lambda: ctl.last_sent >= 1.0, 30.0, '1 s of stiff commands')
    ctl.on = False                                                    # the controller goes silent
    ros.wait_until(lambda: status[-1].data.startswith('tripped'), 10.0, 'watchdog trip')
    assert status[-1].data.startswith('tripped: no joint impedance command for 0.25 s'), status[-1].data
    t_trip = sim.watchdog.trip_time
    # 0.25 s of sim time after the last command was received (checked every 2-step paced chunk); the sim
    # runs ahead of the in-process controller at real_time_factor 0, so its last stamp is a little older.
    assert 0.25 - 1e-9 <= t_trip - sim.watchdog.last_command_time <= 0.25 + 0.0025
    assert 0.25 <= t_trip - ctl.last_sent < 0.5, (t_trip, ctl.last_sent)
    assert np.all(ctrl.k[ix] <= 40.0)
    # The set-point is the measured q at the trip: the joint_states of that instant (no step in between).
    # The set-point is the q measured (PyBullet, independently of the hold) at the trip instant.
    assert len(measured) == 1 and measured[0][0] == t_trip
    q_trip = measured[0][1][sel]
    np.testing.assert_array_equal(ctrl.q_d[ix], q_trip)
    ros.wait_until(lambda: _ns(js[-1].header.stamp) * 1e-9 >= t_trip + 2.0, 30.0, '2 s of sim after the trip')
    after = [m for m in js if t_trip < _ns(m.header.stamp) * 1e-9 <= t_trip + 2.0]
    # (a reader this slow loses much of the 500 Hz stream: the sim runs at real_time_factor 0 in its executor,
    # and the writer keeps 20 samples; 19 arrived once under a full 2-core load) - spread over the whole window
    assert len(after) >= 10 and _ns(after[-1].header.stamp) * 1e-9 > t_trip + 1.0, len(after)
    pos = np.array([np.asarray(m.position)[sel] for m in after])
    vel = np.array([np.asarray(m.velocity)[sel] for m in after])
    print(f'node hold: drift {np.abs(pos - q_trip).max() * 1e3:.2f} mrad, |qd| max {np.abs(vel).max():.4f} rad/s')
    assert np.abs(pos - q_trip).max() < 3e-3 and np.abs(vel).max() < 0.05

    # Hold gains changed while holding apply to the hold in effect (K never rises during a hold).
    assert sim.set_parameters([Parameter('watchdog.hold_damping', value=6.0)])[0].successful
    np.testing.assert_allclose(ctrl.d[ix], np.clip(6.0, ctrl.bounds.d_min[ix], ctrl.bounds.d_max[ix]))
    assert np.all(ctrl.k[ix] <= 40.0) and sim.watchdog.tripped
    # A command for the left arm only does not end the hold of both (status would say 'ok', the right held).
    left = ros.make_node('left_arm_only').create_publisher(JointImpedanceCommand, names.JOINT_IMPEDANCE_CMD, 10)
    ros.wait_until(lambda: left.get_subscription_count() > 0, 5.0, 'left-arm publisher matched')
    partial = JointImpedanceCommand(name=list(names.LEFT_ARM_JOINTS), position=q_trip[:7].tolist(),
                                    stiffness=[300.0] * 7, damping=[4.0] * 7)
    partial.header.stamp.sec, partial.header.stamp.nanosec = js[-1].header.stamp.sec, js[-1].header.stamp.nanosec
    n_status = len(status)
    left.publish(partial)
    ros.spin_for(0.2)
    # the same trip throughout: no 'ok' in between (a resume would be followed by a new timeout trip)
    assert sim.watchdog.tripped and sim.watchdog.trip_time == t_trip and np.all(ctrl.k[ix] <= 40.0)
    assert all(m.data.startswith('tripped') for m in status[n_status - 1:]), [m.data for m in status[n_status - 1:]]
    # A full command stamped ahead of sim time (wall clock, a bag) answers no tick: no resume either.
    ahead = JointImpedanceCommand(name=list(ARMS), position=q_trip.tolist(), stiffness=[300.0] * len(ARMS),
                                  damping=[4.0] * len(ARMS))
    ahead.header.stamp.sec = js[-1].header.stamp.sec + 1000
    left.publish(ahead)
    ros.spin_for(0.2)
    assert sim.watchdog.tripped and sim.watchdog.trip_time == t_trip and np.all(ctrl.k[ix] <= 40.0)

    ctl.q, ctl.k, ctl.d, ctl.on = q_trip, 100.0, 4.0, True           # the controller comes back
    ros.wait_until(lambda: status[-1].data == 'ok', 10.0, 'watchdog cleared')
    ros.wait_until(lambda: np.all(ctrl.k[ix] == 100.0), 5.0, 'resumed commands followed')

    assert sim.set_parameters([Parameter('watchdog.command_timeout', value=0.0)])[0].successful
    assert not sim.set_parameters([Parameter('watchdog.hold_stiffness', value=-1.0)])[0].successful
    ros.wait_until(lambda: status[-1].data == 'disabled', 5.0, 'watchdog disabled')
    ctl.on = False
    t_off = sim.world.time
    ros.wait_until(lambda: sim.world.time > t_off + 0.6, 30.0, '0.6 s of sim without commands')
    assert not sim.watchdog.tripped and status[-1].data == 'disabled'
    assert np.all(ctrl.k[ix] == 100.0)                                # disabled: the last command stays


def test_sim_node_lockstep_controller_gone_trips_and_free_runs(ros):
    ctl = _FakeController(ros)
    status = ros.collect(String, names.SIM_WATCHDOG, LATCHED)
    sim = _sim(ros, clock_mode='lockstep', lockstep_wait_for_controller=True)
    ctl.q = _stiff_target(sim.world.controller)
    ros.wait_until(lambda: ctl.last_sent >= 0.3, 30.0, 'stiff lockstep commands')
    assert not sim.watchdog.tripped
    ros.executor.remove_node(ctl.node)                                # the controller dies
    ros.nodes.remove(ctl.node)
    ctl.node.destroy_node()
    ros.wait_until(lambda: status and status[-1].data.startswith('tripped'), 10.0, 'watchdog trip')
    assert status[-1].data.startswith('tripped: joint impedance command publisher gone'), status[-1].data
    t_trip = sim.watchdog.trip_time
    ros.wait_until(lambda: sim.world.time > t_trip + 0.5, 20.0, 'lockstep free-runs after the trip')
    ix = [sim.world.controller.index[j] for j in ARMS]
    assert np.all(sim.world.controller.k[ix] <= 40.0)
    assert np.abs(sim.world.joint_state().velocity[[names.ROBOT_JOINTS.index(j) for j in ARMS]]).max() < 0.05
    assert [j for j in TORQUE_JOINTS if sim.world.controller.commanded[sim.world.controller.index[j]]] == list(ARMS)
    assert sim.watchdog.tripped and status[-1].data.startswith('tripped: joint impedance command publisher gone')
    # A stiff command answering a state after the trip, but delivered with no publisher matched (queued by the
    # dead controller, as a race on a loaded host delivers it): ignored, the hold stays.
    late = JointImpedanceCommand(name=list(ARMS), position=ctl.q.tolist(), stiffness=[800.0] * len(ARMS),
                                 damping=[8.0] * len(ARMS))
    late.header.stamp.sec, late.header.stamp.nanosec = divmod(int(round((t_trip + 0.01) * 1e9)), 1_000_000_000)
    sim._on_cmd(serialize_message(late))
    assert sim.watchdog.tripped and np.all(sim.world.controller.k[ix] <= 40.0)


def test_sim_node_lockstep_silent_controller_trips_free_runs_and_resumes(ros):
    ctl = _FakeController(ros)
    status = ros.collect(String, names.SIM_WATCHDOG, LATCHED)
    sim = _sim(ros, clock_mode='lockstep', lockstep_wait_for_controller=True, lockstep_timeout=0.1)
    ctl.q = _stiff_target(sim.world.controller)
    ros.wait_until(lambda: ctl.last_sent >= 0.2, 30.0, 'stiff lockstep commands')
    ctl.on = False                                 # hung: still matched, never answers (like a SIGKILLed process)
    ros.wait_until(lambda: status and status[-1].data.startswith('tripped'), 10.0, 'watchdog trip')
    assert status[-1].data.startswith('tripped: lockstep: no joint impedance command answered a tick within 0.1 s')
    t_trip = sim.watchdog.trip_time
    # Tripped, lockstep free-runs: 0.5 s of sim (100 ticks) would take 10 s at one tick per lockstep_timeout.
    ros.wait_until(lambda: sim.world.time > t_trip + 0.5, 5.0, 'free-run while tripped')
    # From here a loaded machine must not let a 0.1 s stall advance (and trip) the sim.
    assert sim.set_parameters([Parameter('lockstep_timeout', value=5.0)])[0].successful
    ctl.on = True
    ros.wait_until(lambda: status[-1].data == 'ok', 10.0, 'watchdog cleared by a fresh command')
    ros.wait_until(lambda: ctl.last_sent > t_trip + 0.6, 10.0, 'commands after the resume')
    ros.spin_for(0.3)
    # Lockstep waits for the controller again: every tick is answered (the sim is at most a tick ahead).
    assert sim.world.time - ctl.last_sent <= 0.005 + 1e-9, (sim.world.time, ctl.last_sent)
