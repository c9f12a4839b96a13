"""manipulation_node: the paper's valveTurnModule (Sec. II-C, III-A, Fig. 6) as a ROS 2 node.

Ports (names from :mod:`coman_valve_ros.names`):

* ``/coman/manipulation/switch`` (std_msgs/String ``start`` | ``stop``): start enables the module (or acknowledges
  a fault); stop halts the motion at once and holds the current pose compliantly (phase ``hold``).
* ``/coman/valve/data`` (ValveData, torso frame): accepted while the hands are not in contact with the valve.
* ``/coman/manipulation/command`` (ManipulationCommand): reach / grasp / rotate [angle] / release / disengage.
* ``/coman/manipulation/state`` (ManipulationState, latched): state, last command, accepted?, reason, angles.
* ``/coman/impedance/fault`` (std_msgs/String, latched, from impedance_planner_node): non-empty = a safety limit
  tripped (the planner already went compliant); the module enters ``fault``.

Output: ArmTargets (``/coman/manipulation/arm_targets``, ``control_rate``; the planner turns them into joint
impedance commands) and SoftHandCommand: the phase motions of motion.py, a compliant hold after stop/fault.

Clock: the control loop is ticked by joint_states (like a ros2_control controller by its hardware read), from
the first port that makes it stream: a tick runs when a stamp reaches the next control instant, and ArmTargets
carry the stamp of the joint_states they answer. Before that, only the newest joint_states is read, when a port
needs the measured arm. The node clock (sim time) stamps only the state and hand commands.
"""
from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from rclpy.parameter import Parameter
from rcl_interfaces.msg import SetParametersResult
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from coman_valve_msgs.msg import ArmTargets, ManipulationCommand, ManipulationState, SoftHandCommand, ValveData

from coman_valve_ros import names, params
from coman_valve_ros.interfaces import ManipulationCommandWord
from coman_valve_ros.manipulation.grasp_monitor import GraspMonitor, plan_regrasp
from coman_valve_ros.manipulation.inputs import ArmJointReader, ControlClock, WristWrenches, valve_from_data
from coman_valve_ros.manipulation.motion import (MotionConfig, MotionPlanner, MotionPlanningError, PhaseMotion,
                                                 ValveEstimate)
from coman_valve_ros.manipulation.parameters import PARAMETERS, parameter_problem
from coman_valve_ros.manipulation.state_machine import Answer, State, StateMachineError, ValveTurnStateMachine
from coman_valve_ros.manipulation.targets import ArmTargetsWriter, fill_state
from coman_valve_ros.nodes.common import (LatestMessage, declare_specs, decode_raw, prefer_sim_time, run_node,
                                          time_jump)
from coman_valve_ros.nodes.qos import COMMANDS, ESTIMATES, LATCHED, LATEST, STREAM_OUT
from coman_valve_ros.transport import cdr

#: a gap between joint_states longer than this [s sim] pauses a running motion instead of advancing it: 20 ticks at
#: 200 Hz, well beyond the few samples a busy node skips, and below the planner's target_timeout (0.5 s)
MOTION_PAUSE = 0.1


class ManipulationNode(Node):
    """valveTurnModule: state machine + phase motions streaming ArmTargets (see module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('manipulation_node', **kwargs)
        prefer_sim_time(self)
        self._values = declare_specs(self, PARAMETERS)      # kept current by _on_params_set
        self.add_on_set_parameters_callback(self._validate_params)
        self.add_post_set_parameters_callback(self._on_params_set)
        p = self._values
        self._period = 1.0 / p['control_rate']     # control period [s]
        problem = parameter_problem(p, p['max_rotate_angle'], self._period, '')
        if problem:
            raise ValueError(f'manipulation_node: {problem}')
        self._sm = ValveTurnStateMachine(p['default_rotate_angle'], p['max_rotate_angle'])
        self._planner = MotionPlanner(self._motion_config())
        self._monitor = GraspMonitor(self._planner.config, p['grasp_min_grip_force'])
        self._arm = ArmJointReader(self._planner.arm_joint_names)   # the measured arm and grips
        # The 1 kHz streams go as bytes (transport/cdr.py): joint_states decoded straight into numpy, ArmTargets
        # encoded from a template per phase; rclpy's deserializer is the fallback.
        self._js_dec = cdr.Decoder(cdr.JOINT_STATE)
        self._targets = ArmTargetsWriter(self._planner.arm_joint_names, self._planner.hand_poses)
        self._valve: ValveEstimate | None = None
        self._valve_msg = ValveData()
        self._motion: PhaseMotion | None = None
        self._motion_t0 = 0.0
        self._hold_q: np.ndarray | None = None      # compliant hold set-point [rad] after stop/fault/completion
        self._closure = (0.0, 0.0)                  # last hand set-points
        self._last = Answer()
        self._last_id = 0                           # its ManipulationCommand.command_id (0: a switch word)
        self._received = 0                          # commands and switch words received
        self._ignored_valve_logged = False
        self._last_progress_pub = -1.0              # when the Rotate progress was last published [s]
        self._pub_state = self.create_publisher(ManipulationState, names.MANIPULATION_STATE, LATCHED)
        self._pub_targets = self.create_publisher(ArmTargets, names.ARM_TARGETS, STREAM_OUT)
        self._pub_hands = self.create_publisher(SoftHandCommand, names.HANDS_COMMAND, COMMANDS)
        self.create_subscription(String, names.MANIPULATION_SWITCH, self._on_switch, COMMANDS)
        self.create_subscription(ManipulationCommand, names.MANIPULATION_COMMAND, self._on_command, COMMANDS)
        self.create_subscription(ValveData, names.VALVE_DATA, self._on_valve, ESTIMATES)
        self._joint_states = LatestMessage(self, JointState, names.JOINT_STATES, LATEST, raw=True)
        self.create_subscription(String, names.IMPEDANCE_FAULT, self._on_fault, LATCHED)
        self._wrenches = WristWrenches()
        self._wrench_subs: list[Any] = []           # only while a Grasp runs, see _listen_to_wrenches
        self._timeline = ControlClock(self._period, MOTION_PAUSE)     # the joint_states timeline
        self._publish_state()

    # ------------------------------------------------------------------------------------ parameters
    def _motion_config(self) -> MotionConfig:
        return params.build(MotionConfig, self._values, PARAMETERS)

    def _validate_params(self, parameters: list[Parameter]) -> SetParametersResult:
        # rclpy already checked type, range and read-only; these are the rules between parameters.
        new = {prm.name: prm.value for prm in parameters}
        problem = parameter_problem(new, self._values['max_rotate_angle'], self._period,
                                    self._sm.state.value if self._sm.in_motion else '')
        if problem:
            return SetParametersResult(successful=False, reason=problem)
        if 'default_rotate_angle' in new:
            # Setting it re-defines the angle a 'rotate' with angle 0 turns, as a rotate command with an angle does.
            self._sm.rotate_angle = float(new['default_rotate_angle'])
        return SetParametersResult(successful=True)

    def _on_params_set(self, parameters: list[Parameter]) -> None:
        self._values.update({prm.name: prm.value for prm in parameters if prm.name in self._values})
        # Grasp supervision follows its parameters at once; motions take theirs at the next command.
        self._monitor.config = self._motion_config()
        self._monitor.min_grip_force = float(self._values['grasp_min_grip_force'])

    def _apply_runtime_params(self) -> None:
        # Motion parameters (CLIK gains included) take effect at the next planned motion, never in one.
        self._planner.config = self._motion_config()
        self._planner.set_clik_gains(self._values['clik_gain'], self._values['null_gain'],
                                     self._values['posture_gain'])

    # ------------------------------------------------------------------------------------ ports
    def _on_switch(self, msg: String) -> None:
        self._measure()
        word = msg.data.strip().lower()
        self._received, self._last_id = self._received + 1, 0
        d = self._sm.switch(word)
        if d.halt:
            self._halt()
        if d.accepted and word == 'start' and self._hold_q is None and self._arm.q is not None:
            self._hold_q = self._arm.q.copy()           # enabled: hold where the arms are
        self._report(word, d.accepted, d.reason)

    def _on_command(self, msg: ManipulationCommand) -> None:
        self._measure()
        cmd = msg.command.strip().lower()
        self._received, self._last_id = self._received + 1, int(msg.command_id)
        self._sm.max_rotate_angle = float(self._values['max_rotate_angle'])   # checked on this command
        angle_before = self._sm.rotate_angle
        d = self._sm.command(cmd, float(msg.angle))
        if not d.accepted:
            self._report(cmd, False, d.reason)
            return
        assert d.motion is not None
        self._apply_runtime_params()
        planning_started = time.monotonic()
        try:
            if self._arm.q is None:
                raise MotionPlanningError(d.motion, 'no joint_states received yet: cannot plan')
            # from the set-point in force (keeps the grasp squeeze across phases), else from the measured arm
            motion = self._planner.plan(d.motion, self._arm.q, None if self._hold_q is None else self._hold_q.copy(),
                                        self._valve, self._sm.rotate_angle, self._closure)
        except MotionPlanningError as exc:
            reason = exc.detail if self._arm.q is None else f'{cmd} could not be planned: {exc}'
            fail = self._sm.motion_failed(d.motion, reason, moved=False)
            self._sm.rotate_angle = angle_before          # a refused command re-defines nothing
            # Nothing moved: the hold in force (a grasp's squeeze) stays; only without one hold the measured pose.
            if self._hold_q is None:
                self._halt()
            else:
                self._planner.abandon(self._hold_q)
            self._report(cmd, False, fail.reason)
            return
        self._start_motion(cmd, motion, time.monotonic() - planning_started)

    def _start_motion(self, cmd: str, motion: PhaseMotion, planning_time: float) -> None:
        """Run the planned ``motion`` from the next tick (planned in ``planning_time`` [s wall])."""
        if motion.rotation is not None and motion.rotation != self._sm.rotate_angle:
            self.get_logger().warning(f'{cmd}: the end of a {math.degrees(self._sm.rotate_angle):.1f} deg arc is not '
                                      f'reachable from the grasp: turning {math.degrees(motion.rotation):.1f} deg')
            self._sm.rotate_angle = motion.rotation     # what this Rotate turns, and counts as turned
        self._motion = motion
        self._motion_t0 = self._now()
        self._hold_q = None
        self._listen_to_wrenches(motion.state == State.GRASPING)
        self._monitor.start()
        extra = f' ({self._planner.grasp_summary()})' if motion.state == State.REACHING else ''
        # (planning held the executor while the sim went on: the motion starts at the next tick)
        self.get_logger().info(f'{cmd}: {motion.state.value} for {motion.duration:.2f} s from '
                               f't={self._motion_t0:.3f}{extra}; planned in {planning_time:.3f} s')
        self._report(cmd, True, '')

    def _on_valve(self, msg: ValveData) -> None:
        valve, why = valve_from_data(msg, float(self._values['max_valve_radius']))
        ok, reason = self._sm.valve_data_allowed()
        if not ok:
            if not self._ignored_valve_logged:      # once per run of ignored estimates
                self.get_logger().info(reason)
                self._ignored_valve_logged = True
            return
        self._ignored_valve_logged = False
        d = self._sm.set_valve_data(valve is not None)
        if valve is None:
            self.get_logger().warning(f'valve data rejected: {why}', throttle_duration_sec=5.0)
            return
        if d.accepted:
            first, self._valve, self._valve_msg = self._valve is None, valve, msg
            if first:
                self._publish_state()

    def _on_joint_states(self, raw: bytes) -> None:
        msg = decode_raw(self, raw, self._js_dec, JointState)
        if msg is None:
            return
        read, problem = self._arm.read(msg['name'], msg['position'], msg['effort'])
        if problem:     # dropped, or the arm kept its last good value
            self.get_logger().error(problem, throttle_duration_sec=2.0)
        if not read:
            return
        clock, wall = self._timeline, time.monotonic()
        what = ('' if clock.t is None else
                time_jump(clock.t, msg['sec'] + msg['nanosec'] * 1e-9, self._period, wall - clock.wall))
        if what:
            self._on_time_jump(what)
        tick, pause = clock.advance(msg['sec'], msg['nanosec'], wall, running=self._motion is not None)
        self._motion_t0 += pause        # a running motion resumes where it was after a pause of this node
        if tick:
            self._tick()

    def _on_time_jump(self, what: str) -> None:
        # Back: a restarted robot, a looped bag; far ahead: wall-clock stamps, another robot, a bag over the sim. The
        # motion's clock is on another timeline (it would replay from its start, or jump to its end).
        self.get_logger().warn(f'joint_states time {what} (restarted robot or replayed bag?): control ticks '
                               'rescheduled, the arms held where they are measured')
        self._timeline.restart()
        self._last_progress_pub = -math.inf
        if self._motion is not None:
            self._fail_motion(self._last.command, f'{self._motion.state.value} stopped: time {what}')
        elif self._hold_q is not None:
            self._halt()            # the hold of the old timeline may be far from a restarted robot

    def _listen_to_wrenches(self, on: bool) -> None:
        """Subscribe to the wrist wrenches only while a Grasp runs (its approach contact check is their only use:
        otherwise two 1 kHz streams to take for nothing); earlier samples are dropped (fresh ones for the check)."""
        if on and not self._wrench_subs:
            self._wrenches.sample.clear()
            self._wrench_subs = [self.create_subscription(
                WrenchStamped, names.WRIST_WRENCH[side],
                lambda m, a=side: self._wrenches.take(a, m.wrench.force, m.wrench.torque), LATEST)
                for side in ('left', 'right')]
        elif not on and self._wrench_subs:
            for sub in self._wrench_subs:
                self.destroy_subscription(sub)
            self._wrench_subs = []
            self._wrenches.sample.clear()

    def _on_fault(self, msg: String) -> None:
        if not msg.data:
            return
        self._measure()
        d = self._sm.fault(msg.data)
        if d.accepted:
            self.get_logger().error(f'safety fault: {msg.data}; holding compliantly')
            self._halt()
            self._last_id = 0                       # not an answer to any command
            self._report('fault', False, d.reason)

    # ------------------------------------------------------------------------------------ streaming
    def _tick(self) -> None:
        if self._motion is not None:
            self._step_motion(self._motion)
        elif self._hold_q is not None:
            self._pub_targets.publish(self._targets.hold(*self._stamp(), self._hold_q))

    def _step_motion(self, motion: PhaseMotion) -> None:
        """One control tick of the running ``motion``: its set-point, grasp supervision, its end."""
        t = self._now() - self._motion_t0
        try:
            sp = motion.step(t, self._arm.q)
        except MotionPlanningError as exc:
            self._fail_motion(self._last.command, f'{motion.state.value} failed: {exc}')
            return
        if motion.in_approach(t):
            blocked = self._monitor.approach_blocked(self._wrenches.in_hands(self._planner, self._arm.q))
            if blocked:
                self._regrasp(motion, blocked)
                return
        else:
            self._monitor.reset_contact()
        self._sm.set_rotate_progress(sp.progress)
        self._send_hands(sp.closure)
        self._pub_targets.publish(self._targets.motion(motion.phase, *self._stamp(), sp.q_d, sp.qd_d, sp.left,
                                                       sp.right, motion.take_reset_flag()))
        done = motion.done(t)
        not_holding = self._monitor.not_holding(self._arm.grip) if done and motion.state == State.GRASPING else ''
        if not_holding:
            self._regrasp(motion, not_holding, felt=False)
        elif done:
            self.get_logger().info(f'{motion.state.value} done at t={self._now():.3f}')
            self._motion = None
            self._hold_q = sp.q_d.copy()
            self._listen_to_wrenches(False)
            try:
                self._sm.motion_done(motion.state)
            except StateMachineError as exc:  # a stop raced the completion: nothing to do
                self.get_logger().debug(str(exc))
            self._publish_state()
        elif motion.state == State.ROTATING and self._now() - self._last_progress_pub >= 0.1:
            self._last_progress_pub = self._now()       # the Rotate's progress, at most every 0.1 s
            self._publish_state()

    def _regrasp(self, motion: PhaseMotion, blocked: str, felt: bool = True) -> None:
        """Re-grasp further along the rim: ``felt`` = the approach felt an obstacle (remembered as a spoke),
        else the closed hands hold nothing (shift against the turn)."""
        grasp = ManipulationCommandWord.GRASP.value
        rg = self._monitor.next_regrasp(blocked, felt)
        if rg.refused:
            self._fail_motion(grasp, rg.refused, motion.state)
            return
        try:
            self._motion, direction = plan_regrasp(self._planner, rg, self._arm.q, self._sm.rotate_angle,
                                                   self._closure)
        except MotionPlanningError as exc:
            self._fail_motion(grasp, rg.unplannable(str(exc)), motion.state)
            return
        self._motion_t0 = self._now()
        self.get_logger().warning(rg.log_line(self._planner.grasp_shift, direction, self._planner.known_spokes()))

    def _stamp(self) -> tuple[int, int]:
        """ArmTargets answer the latest joint_states: its stamp (the node clock before the first one)."""
        stamp = self._timeline.stamp
        return stamp if stamp is not None else self.get_clock().now().seconds_nanoseconds()

    def _send_hands(self, closure: tuple[float, float]) -> None:
        if closure == self._closure:
            return
        self._closure = closure
        msg = SoftHandCommand(left_closure=float(closure[0]), right_closure=float(closure[1]),
                              max_grip_force=float(self._values['grip_force']))
        msg.header.stamp = self.get_clock().now().to_msg()
        self._pub_hands.publish(msg)

    # ------------------------------------------------------------------------------------ helpers
    def _now(self) -> float:
        """Control time [s]: the stamp of the latest joint_states (the node clock before the first one)."""
        t = self._timeline.t
        return t if t is not None else self.get_clock().now().nanoseconds * 1e-9

    def _halt(self) -> None:
        """Stop the motion at once; hold the measured pose compliantly (no spring pre-load)."""
        self._motion = None
        self._listen_to_wrenches(False)
        if self._arm.q is not None:
            self._hold_q = self._arm.q.copy()
        self._planner.abandon(self._hold_q)

    def _fail_motion(self, command: str, reason: str, state: State | None = None) -> None:
        """The motion (``state``, default: the running one) failed: halt, answer ``command`` refused for ``reason``."""
        assert state is not None or self._motion is not None
        fail = self._sm.motion_failed(state if state is not None else self._motion.state, reason)
        self._halt()
        self._report(command, False, fail.reason)

    def _measure(self) -> None:     # until joint_states are followed: the newest, for this port's decision
        if (raw := self._joint_states.take()) is not None:
            self._on_joint_states(raw)

    def _report(self, command: str, accepted: bool, reason: str) -> None:
        if self._motion is not None or self._hold_q is not None:     # streaming: ticked by every joint_states
            self._joint_states.follow(self._on_joint_states)
        self._last = Answer(command, accepted, reason)
        if accepted:
            self.get_logger().info(f'{command}: accepted -> {self._sm.state.value}')
        else:
            self.get_logger().warning(f'{command}: rejected ({reason}) in state {self._sm.state.value}')
        self._publish_state()

    def _publish_state(self) -> None:
        msg, geo = ManipulationState(), self._planner.geometry
        msg.header.stamp = self.get_clock().now().to_msg()
        fill_state(msg, self._sm, self._last, self._last_id, self._received, self._planner.turned_total,
                   self._valve is not None, self._valve_msg, None if geo is None else geo.grasp)
        self._pub_state.publish(msg)

    def destroy_node(self) -> None:
        self._joint_states.destroy()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    run_node(ManipulationNode, args)


if __name__ == '__main__':
    main()
