"""impedance_planner_node: per-phase arm impedance (paper Sec. III-B, Eqs. (1)-(8)) -> joint impedance commands.

Data path: ArmTargets (phase, q_d, qd_d, desired hand poses; from manipulation_node) + joint_states + wrist
wrenches -> :class:`coman_valve_ros.core.impedance.ImpedancePlanner` -> JointImpedanceCommand for the 14 arm
joints (legs, waist, neck are never commanded here: the simulator holds them) and ImpedanceState.

* Reach / Grasp / Release / Disengage / Hold: fixed compliant Cartesian stiffness in torso (200 N/m, 50 Nm/rad),
  joint stiffness by Eq. (1) (``mapping: paper``) or the realized-stiffness fit (``mapping: realized``).
* Rotate: diagonal stiffness in each hand frame (Eq. (2), [200 100 100] N/m, 50 Nm/rad), Eqs. (3)-(5), with the
  update law Eq. (6) raising k_x_d from the measured e_x of both hands (restarted on every new Rotate).
* Damping: Eqs. (7)-(8) with the arm's Cartesian inertia, projected to the joints.
* One command per joint_states message, stamped with that message's stamp: in lockstep that is what advances
  the simulator (an empty command answers while nothing is commanded, unless ``/coman/sim/clock_mode`` says
  paced). Idle, a whole cycle (its safety checks) runs ``idle_cycle_rate`` times per second (sim time).
* Safety: joint stiffness clipped to [k_joint_min, k_joint_max]; a wrist force along hand y or z above
  ``wrist_force_limit`` or a joint effort above ``effort_limit_fraction`` x the URDF limit trips a fault: the
  planner at once holds the measured pose with the compliant fixed profile (zero velocity), publishes the reason
  on ``/coman/impedance/fault`` (std_msgs/String, latched; '' = no fault) for manipulation_node, and clears the
  fault only after manipulation_node acknowledged it (a ``hold`` ArmTargets) and then starts a new motion.
* /diagnostics (every ``diagnostics_period`` wall seconds): cycles and ArmTargets per second and the age of the
  targets each command was planned from (joint_states stamp minus the ArmTargets stamp, which is the stamp of
  the joint_states manipulation_node answered): how fresh the set-points reaching the robot are.
"""
from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rcl_interfaces.msg import SetParametersResult
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from coman_valve_msgs.msg import ArmTargets, ImpedanceState, JointImpedanceCommand

from coman_valve_ros import names
from coman_valve_ros.core.errors import all_finite
from coman_valve_ros.core.impedance import MAPPINGS, ImpedanceConfig
from coman_valve_ros.core.kinematics import ARMS, DualArmKinematics
from coman_valve_ros.core.rotations import quaternion_to_matrix
from coman_valve_ros.interfaces import ClockMode
from coman_valve_ros.manipulation.impedance_loop import (K_JOINT_MAX, K_JOINT_MIN, Answer,
                                                         ImpedanceLoop, JointCommand, SafetyLimits, TargetError,
                                                         Targets, read_joint_states)
from coman_valve_ros.nodes.common import (LatestMessage, declare_specs, decode_raw, prefer_sim_time, run_node,
                                          spec_values, time_jump)
from coman_valve_ros.nodes.planner_outputs import CommandEncoder, ImpedanceStateEncoder
from coman_valve_ros.nodes.qos import LATCHED, LATEST, STREAM_OUT
from coman_valve_ros.params import ParamSpec, array_problem, build, by_name, choice_problem, from_field
from coman_valve_ros.transport import cdr

#: every parameter of the node (besides use_sim_time); the planning loop's defaults are ImpedanceConfig's and
#: SafetyLimits' (the joint stiffness bounds: K_JOINT_MIN, K_JOINT_MAX)
PARAMETERS: tuple[ParamSpec, ...] = (
    from_field(ImpedanceConfig, 'mapping', "joint stiffness mapping: 'paper' (Eq. (1)/(5)) or 'realized' (fit of "
               'the realized stiffness, beyond the paper)', choices=MAPPINGS),
    from_field(ImpedanceConfig, 'fit_weights', "weights of the realized fit per direction of K_d's frame "
               '(translation x y z; rotation = 1 / characteristic length)', '- x3, 1/m x3'),
    from_field(ImpedanceConfig, 'use_wrench', 'include the measured wrist wrench in the realized stiffness '
               '(Chen & Kao)'),
    from_field(ImpedanceConfig, 'fit_under_load', 'realized fit under the measured contact load (2 GN steps)'),
    from_field(ImpedanceConfig, 'contact_wrench_only', 'K_g from the contact load only (weight below the F/T out)'),
    ParamSpec('state_rate', 100.0, 'ImpedanceState rate (sim time; it is the heaviest message: 3 x 2 x 36 doubles)',
              'Hz', (1.0, 2000.0)),
    ParamSpec('idle_cycle_rate', 50.0, 'whole cycles (the safety checks) per second while nothing is commanded; '
              'the other joint_states get the keepalive from their stamp alone', 'Hz', (1.0, 2000.0)),
    ParamSpec('keepalive', True, 'answer joint_states with an empty command while nothing is commanded, unless '
              'the sim says its clock is paced (the answer drives lockstep)'),
    ParamSpec('diagnostics_period', 1.0, '/diagnostics period (cycle and ArmTargets rates, target age); 0 = off',
              's wall', (0.0, 60.0), read_only=True),
    from_field(ImpedanceConfig, 'k_fixed', 'Reach/Grasp/Release/Disengage/Hold stiffness, diagonal in torso',
               'N/m x3, Nm/rad x3'),
    from_field(ImpedanceConfig, 'k_rotate', 'Rotate stiffness, diagonal in each hand frame, Eq. (2)',
               'N/m x3, Nm/rad x3'),
    ParamSpec('k_joint_min', K_JOINT_MIN, 'lower joint stiffness bound per arm joint, shoulder->wrist', 'Nm/rad'),
    ParamSpec('k_joint_max', K_JOINT_MAX, 'upper joint stiffness bound per arm joint (controller stability), '
              'shoulder->wrist', 'Nm/rad'),
    from_field(ImpedanceConfig, 'xi', 'damping ratio of Eq. (8)', '-', range=(0.0, 2.0)),
    from_field(ImpedanceConfig, 'd_min', 'lower joint damping bound', 'Nm s/rad', name='d_joint_min',
               range=(0.0, 100.0)),
    from_field(ImpedanceConfig, 'd_max', 'upper joint damping bound', 'Nm s/rad', name='d_joint_max',
               range=(0.0, 500.0)),
    from_field(ImpedanceConfig, 'max_modal_mass', 'cap of the modal masses in Eq. (8)', 'kg', range=(0.01, 1e6)),
    from_field(ImpedanceConfig, 'eps_x', 'Eq. (6) dead band on e_x', 'm', range=(0.0, 0.5)),
    from_field(ImpedanceConfig, 'c_x_per_s', 'Eq. (6) gain per second of adaptation (a cycle of dt applies '
               'c_x_per_s x dt; the paper\'s per-iteration c_x at 1 kHz is c_x_per_s / 1000)',
               'N/m per m of e_x per s', range=(0.0, 1e7)),
    from_field(ImpedanceConfig, 'k_x_max', 'Eq. (6) saturation of k_x_d', 'N/m', range=(1.0, 1e5)),
    from_field(SafetyLimits, 'wrist_force_limit', 'fault above this wrist force along hand y or z', 'N',
               range=(0.1, 1000.0)),
    from_field(SafetyLimits, 'force_filter', 'low-pass time constant of the force check (after a 5-sample median)',
               's', name='wrist_force_filter', range=(0.0, 1.0)),
    from_field(SafetyLimits, 'effort_fraction', 'fault when |effort| exceeds this fraction of the URDF limit', '-',
               name='effort_limit_fraction', range=(0.05, 2.0)),
    from_field(SafetyLimits, 'effort_duration', 'how long the effort must exceed the limit to fault', 's',
               name='effort_limit_duration', range=(0.0, 5.0)),
    from_field(SafetyLimits, 'target_timeout', 'ArmTargets older than this: hold q_d with zero velocity',
               's sim', range=(0.01, 60.0)),
)
_SPECS = by_name(PARAMETERS)
#: the parameters the planning loop is built from (a change rebuilds it; the others are only re-read)
LOOP_PARAMS = frozenset(_SPECS) - {'state_rate', 'idle_cycle_rate', 'keepalive', 'diagnostics_period'}
#: the array parameters: their lengths (rclpy checks types and number ranges, not these)
ARRAY_SIZES = {'k_fixed': 6, 'k_rotate': 6, 'fit_weights': 6, 'k_joint_min': 7, 'k_joint_max': 7}
#: parameter names this node had once: an override of one is refused by name rather than silently ignored
RENAMED = {'c_x': 'c_x_per_s'}


def parameter_problem(values: dict[str, Any]) -> str:
    """'' or why the parameter ``values`` (``{name: value}``) cannot be used: a choice, an array's length or
    positivity, and the cross-parameter rules (rclpy enforces the types and the number ranges)."""
    problem = next(filter(None, (array_problem(n, values[n], size) for n, size in ARRAY_SIZES.items())), '')
    problem = problem or choice_problem(_SPECS, 'mapping', values['mapping'])
    if problem:
        return problem
    if any(float(a) > float(b) for a, b in zip(values['k_joint_min'], values['k_joint_max'])):
        return 'k_joint_min must be <= k_joint_max for every joint'
    if float(values['d_joint_min']) > float(values['d_joint_max']):
        return 'd_joint_min must be <= d_joint_max'
    if float(list(values['k_rotate'])[0]) > float(values['k_x_max']):
        return 'k_rotate[0] must be <= k_x_max'
    return ''


class ImpedancePlannerNode(Node):
    """Turns ArmTargets into JointImpedanceCommand with the paper's impedance planning (see module doc)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('impedance_planner_node', **kwargs)
        prefer_sim_time(self)
        renamed = [f'{old} (now {new})' for old, new in RENAMED.items() if old in self._parameter_overrides]
        if renamed:
            raise ValueError(f'impedance_planner_node: renamed parameters given: {", ".join(renamed)}')
        values = declare_specs(self, PARAMETERS)
        bad = parameter_problem(values)
        if bad:
            raise ValueError(f'impedance_planner_node: invalid parameters: {bad}')
        self._dirty = False           # a parameter of the planning loop changed: rebuild it at the next cycle
        self._refresh_due = False     # a parameter the cycle caches changed: re-read them at the next cycle
        self._refresh()
        self.add_on_set_parameters_callback(self._validate)

        self._kin = DualArmKinematics.from_urdf()
        self.loop = self._build_loop()
        self._wrench: dict[str, np.ndarray] = {}
        self._t_js = 0.0   # stamp of the latest joint_states [s]: the loop's clock (sim time)
        self._wall_js = 0.0     # when it was received [s, monotonic]
        self._cycles_seen = False   # a joint_states was taken (the first one may be at any time)
        self._t_cycle = -math.inf   # stamp of the latest whole cycle [s] (idle: see _idle_answer)
        self._t_state = -math.inf
        # The 1 kHz streams go as bytes (transport/cdr.py): joint_states and ArmTargets are decoded straight
        # into numpy, the outputs encoded from templates (planner_outputs); rclpy's deserializer is the fallback.
        self._cmd_enc = CommandEncoder()
        self._js_dec = cdr.Decoder(cdr.JOINT_STATE)
        self._targets_dec = cdr.Decoder(cdr.ARM_TARGETS)
        self._wrench_dec = {a: cdr.Decoder(cdr.WRENCH_STAMPED) for a in ARMS}   # one per sender (frame id)
        self._state_enc = ImpedanceStateEncoder()

        self._pub_cmd = self.create_publisher(JointImpedanceCommand, names.JOINT_IMPEDANCE_CMD, STREAM_OUT)
        self._pub_state = self.create_publisher(ImpedanceState, names.IMPEDANCE_STATE, STREAM_OUT)
        self._pub_fault = self.create_publisher(String, names.IMPEDANCE_FAULT, LATCHED)
        # ArmTargets carries the whole target every tick; its one-off flags are implied by the phase change or
        # repeated by the stream (ImpedanceLoop.set_targets): the newest sample is all that counts, like a sensor's
        self.create_subscription(ArmTargets, names.ARM_TARGETS, self._on_targets, LATEST, raw=True)
        self.create_subscription(JointState, names.JOINT_STATES, self._on_joint_states, LATEST, raw=True)
        # A paced sim does not wait for answers: no keepalive then (unknown mode, e.g. another robot: answer).
        self._sim_paced = False
        self.create_subscription(String, names.SIM_CLOCK_MODE, self._on_clock_mode, LATCHED)
        # Wrenches: the newest sample each cycle (LatestMessage): a callback per 500 Hz message and arm was two
        # thirds of this node's executor work. Raw: the six numbers read from the CDR bytes (transport/cdr.py).
        self._wrench_readers = {arm: LatestMessage(self, WrenchStamped, names.WRIST_WRENCH[arm], LATEST, raw=True)
                                for arm in ARMS}
        self._pub_fault.publish(String(data=''))
        self._targets_stamp: float | None = None   # header stamp of the latest ArmTargets [s]
        self._diag = {'cycles': 0, 'targets': 0, 'ages': [], 'wall': time.monotonic()}
        # joint_states period [s]: the smallest stamp step seen (a planner that falls behind skips samples, so
        # a plain last difference would read a multiple of it); kept across windows, as the robot's rate is fixed
        self._js_period = math.inf
        period = float(values['diagnostics_period'])
        if period > 0.0:
            self._pub_diag = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, 10)
            self.create_timer(period, self._publish_diagnostics, clock=Clock(clock_type=ClockType.STEADY_TIME))

    # ------------------------------------------------------------------------------------ parameters
    def _build_loop(self) -> ImpedanceLoop:
        values = spec_values(self, PARAMETERS)
        cfg = build(ImpedanceConfig, values, PARAMETERS, k_min=np.array(values['k_joint_min'], float),
                    k_max=np.array(values['k_joint_max'], float))
        loop = ImpedanceLoop(self._kin, cfg, build(SafetyLimits, values, PARAMETERS))
        old = getattr(self, 'loop', None)
        if old is not None:   # a parameter change mid-motion: the running state goes on
            loop.carry_over(old)
        return loop

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        values = spec_values(self, PARAMETERS)
        for prm in params:
            values[prm.name] = prm.value
        bad = parameter_problem(values)
        if bad:
            return SetParametersResult(successful=False, reason=bad)
        # Takes effect at the next cycle: a loop parameter rebuilds the planning loop, which takes over the
        # running state (targets, fault latch, Eq. (6) k_x, force filter, effort timer: ImpedanceLoop.carry_over);
        # cached values such as keepalive and state_rate are re-read then.
        if any(prm.name in LOOP_PARAMS for prm in params):
            self._dirty = True
        self._refresh_due = True
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------------------------ inputs
    def _on_targets(self, raw: bytes) -> None:
        msg = decode_raw(self, raw, self._targets_dec, ArmTargets)
        if msg is None:
            return
        if msg['frame_id'] not in ('', names.FRAME_TORSO):
            self.get_logger().warning(f"ArmTargets rejected: frame {msg['frame_id']!r} is not torso",
                                      throttle_duration_sec=2.0)
            return
        try:
            desired = {a: _pose(msg[f'{a}_hand']) for a in ARMS}
            tg = Targets.build(msg['joint_names'], msg['position'], msg['velocity'], desired, msg['phase'],
                               self._t_js, bool(msg['reset_stiffness_adaptation']))
            note = self.loop.set_targets(tg)      # (checks the set-points against the joint range and speed)
        except (TargetError, ValueError) as exc:
            # The targets in force stay; without fresh ones they go stale and are held (target_timeout).
            self.get_logger().warning(f'ArmTargets rejected: {exc}', throttle_duration_sec=2.0)
            return
        self._diag['targets'] += 1
        self._targets_stamp = msg['sec'] + msg['nanosec'] * 1e-9
        if note:
            self.get_logger().info(note)
            self._pub_fault.publish(String(data=''))

    def _on_clock_mode(self, msg: String) -> None:
        self._sim_paced = msg.data == ClockMode.PACED

    def _on_wrench(self, arm: str, raw: bytes) -> None:
        msg = decode_raw(self, raw, self._wrench_dec[arm], WrenchStamped)
        if msg is None:
            return
        w = np.array(msg['wrench'], dtype=float)   # a copy: the sample views the message bytes
        if all_finite(w):
            self._wrench[arm] = w

    # ------------------------------------------------------------------------------------ the cycle
    def _on_joint_states(self, raw: bytes) -> None:
        """One cycle per joint_states: decode, check (read_joint_states), ImpedanceLoop.answer, publish."""
        if self._idle_answer(raw):
            return
        msg = decode_raw(self, raw, self._js_dec, JointState)
        if msg is None:
            return
        sample = read_joint_states(msg['name'], msg['position'], msg['effort'])
        if sample.q is None:
            self.get_logger().error(f'joint_states dropped: {sample.problem}; keeping the last command',
                                    throttle_duration_sec=2.0)
            return
        if sample.effort is None and self.loop.targets is not None:
            self.get_logger().warning(f"joint_states without one effort per joint ({len(msg['effort'])} for "
                                      f"{len(msg['name'])}): the joint effort limit is not checked",
                                      throttle_duration_sec=5.0)
        if self._dirty:
            self._dirty = False
            self.loop = self._build_loop()
        if self._refresh_due:
            self._refresh_due = False
            self._refresh()
        sec, nsec = msg['sec'], msg['nanosec']
        t = sec + nsec * 1e-9
        self._follow_clock(t)
        for arm, reader in self._wrench_readers.items():
            raw_wrench = reader.take()
            if raw_wrench is not None:
                self._on_wrench(arm, raw_wrench)
        answer = self.loop.answer(sample.q, t, sample.effort, self._wrench if len(self._wrench) == 2 else None)
        self._t_cycle = t
        self._publish_answer(answer, sec, nsec, t)

    def _idle_answer(self, raw: bytes) -> bool:
        """Nothing commanded, no fault: answer joint_states from its stamp alone (the keepalive that drives
        lockstep) and leave the whole cycle, whose answer would be the same, to ``idle_cycle_rate``. Its safety
        checks still run at that rate. True when this joint_states was answered so."""
        if self.loop.targets is not None or self.loop.fault or not self._cycles_seen or self._dirty:
            return False
        try:
            sec, nsec = cdr.peek_stamp(raw)
        except cdr.CdrError:
            return False            # the whole cycle reports it
        t = sec + nsec * 1e-9
        if not 0.0 <= t - self._t_cycle < self._idle_period - 1e-9:
            return False            # due, or time went back (a reset: the whole cycle restarts the clocks)
        self._follow_clock(t)
        if self._keepalive and not self._sim_paced:
            self._pub_cmd.publish(self._cmd_enc.keepalive(sec, nsec))
        return True

    def _follow_clock(self, t: float) -> None:
        """Take the joint_states stamp ``t`` [s] as the loop's clock. A sim reset or a bag loop (back), wall-clock
        stamps or another robot (far ahead): restart every clock of the loop from here (state throttle, target
        age, effort timer, filter step). Back, they would wait until time caught up with the old timeline; ahead,
        one step of c_x_per_s dt would throw k_x to k_x_max and the force filter would take a raw sample."""
        wall = time.monotonic()
        what = time_jump(self._t_js, t, 1e-9, wall - self._wall_js) if self._cycles_seen else ''
        if what:
            self.get_logger().warning(f'joint_states time {what} (reset robot or replayed bag?): planner clocks '
                                      'restarted')
            self.loop.restart_clock(t)
            self._t_state = -math.inf
        elif t > self._t_js:
            self._js_period = min(self._js_period, t - self._t_js)
        self._t_js, self._wall_js = t, wall
        self._cycles_seen = True

    def _publish_answer(self, answer: Answer, sec: int, nsec: int, t: float) -> None:
        """The command answering joint_states stamped (sec, nsec) = ``t`` [s], the fault report, the state."""
        if answer.error:
            # Not even the hold plans here: no command this cycle. The simulated robot keeps the last one
            # and its watchdog holds compliantly if this lasts (a real robot's DSPs likewise).
            self.get_logger().error(answer.error, throttle_duration_sec=1.0)
            self._pub_fault.publish(String(data=answer.fault))
            return
        if answer.fault:
            self.get_logger().error(f'SAFETY: {answer.fault}; holding the measured pose compliantly')
            self._pub_fault.publish(String(data=answer.fault))
        cmd = answer.command
        if cmd is None:
            if self._keepalive and not self._sim_paced:
                self._pub_cmd.publish(self._cmd_enc.keepalive(sec, nsec))
            return
        self._publish_command(cmd, sec, nsec)
        self._diag['cycles'] += 1
        if self._targets_stamp is not None:
            self._diag['ages'].append(t - self._targets_stamp)
        if cmd.cycle is not None and t - self._t_state >= self._state_period - 1e-9:
            self._t_state = t
            self._publish_state(cmd, sec, nsec)

    def _publish_diagnostics(self) -> None:
        d, now = self._diag, time.monotonic()
        window = max(now - d['wall'], 1e-9)
        ages = np.asarray(d['ages'], dtype=float)
        period = self._js_period
        values = {'cycles_per_s': d['cycles'] / window, 'arm_targets_per_s': d['targets'] / window,
                  'joint_states_period_ms': period * 1e3}
        if ages.size:
            # in ticks: 1 = the targets answered the previous joint_states (the best a separate process can do)
            ticks = np.round(ages / period) if math.isfinite(period) else ages * math.nan
            values.update({'target_age_ms_median': float(np.median(ages)) * 1e3,
                           'target_age_ms_p99': float(np.percentile(ages, 99)) * 1e3,
                           'target_age_ticks_median': float(np.median(ticks)),
                           'target_age_ticks_p99': float(np.percentile(ticks, 99)),
                           'fraction_targets_within_1_tick': float(np.mean(ticks <= 1.0))})
        self._diag = {'cycles': 0, 'targets': 0, 'ages': [], 'wall': now}
        st = DiagnosticStatus(name='impedance_planner_node: targets', hardware_id='coman_sim',
                              level=DiagnosticStatus.OK,
                              message=f"{values['cycles_per_s']:.0f} cycles/s, "
                                      f"{values['arm_targets_per_s']:.0f} ArmTargets/s")
        st.values = [KeyValue(key=k, value=f'{v:.6g}') for k, v in values.items()]
        msg = DiagnosticArray(status=[st])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._pub_diag.publish(msg)

    def _refresh(self) -> None:
        """Cache the parameters the 1 kHz callback reads (get_parameter costs microseconds per call)."""
        self._keepalive = bool(self.get_parameter('keepalive').value)
        self._state_period = 1.0 / float(self.get_parameter('state_rate').value)
        self._idle_period = 1.0 / float(self.get_parameter('idle_cycle_rate').value)

    def _publish_command(self, cmd: JointCommand, sec: int, nanosec: int) -> None:
        # stamp = the joint_states stamp: lockstep, the sim waits for the command answering its tick
        self._pub_cmd.publish(self._cmd_enc.command(cmd, sec, nanosec))

    def _publish_state(self, cmd: JointCommand, sec: int, nanosec: int) -> None:
        self._pub_state.publish(self._state_enc.encode(cmd, sec, nanosec))

    def destroy_node(self) -> None:
        for reader in self._wrench_readers.values():
            reader.destroy()
        super().destroy_node()


def _pose(pose7: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """geometry_msgs/Pose as 7 numbers (position x y z [m], orientation x y z w) -> (p, R); a non-finite
    position is left to Targets.build, which names the hand."""
    qx, qy, qz, qw = pose7[3:7].tolist()
    return np.array(pose7[:3], dtype=float), quaternion_to_matrix(qx, qy, qz, qw)


def main(args: list[str] | None = None) -> None:
    run_node(ImpedancePlannerNode, args)


if __name__ == '__main__':
    main()
