"""sim_node: plays the robot (comanInterface + DSP boards) and the world, in PyBullet.

Topics (names from coman_valve_ros.names; QoS RELIABLE unless noted):
  publishes  /clock, /coman/joint_states (31 joints + LSoftHandSynergy/RSoftHandSynergy),
             /coman/wrist/{left,right}/wrench (sensor frame {left,right}_ft_sensor, see sim/README.md),
             /coman/imu (frame base), camera colour rgb8 / depth 32FC1 / camera_info (BEST_EFFORT, depth 5:
             subscribe with qos_profile_sensor_data), /coman/base/step_status,
             ground truth /coman/sim/ground_truth/{valve,base_pose} (tests and benchmarks only),
             /coman/sim/watchdog (std_msgs/String, latched: 'ok' | 'disabled' | 'tripped: <reason> ...'),
             /coman/sim/clock_mode (std_msgs/String, latched: 'paced' | 'lockstep')
  subscribes /coman/joint_impedance_cmd, /coman/hands/command, /coman/base/step
  services   /coman/sim/reset (ResetWorld), /coman/sim/set_valve_dynamics (SetValveDynamics)

Clock modes (``paced``: real_time_factor x wall time; ``lockstep``: waits for the controller's answer to each
tick) and the controller watchdog are described in sim/README.md; their policies are pure modules
(simulation/pacing.py, command_intake.py, watchdog.py), the parameters simulation/parameters.py. The sim owns
time: its own timer runs on the steady (wall) clock whatever use_sim_time says.
"""
from __future__ import annotations

import time
from typing import Any

from builtin_interfaces.msg import Time as TimeMsg
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from coman_valve_msgs.msg import BaseStep, JointImpedanceCommand, SoftHandCommand
from coman_valve_msgs.srv import ResetWorld, SetValveDynamics
from coman_valve_ros import names
from coman_valve_ros.interfaces import BaseStepStatusCode, ClockMode
from coman_valve_ros.nodes.common import declare_specs, decode_raw, run_node
from coman_valve_ros.nodes.qos import COMMANDS, with_depth
from coman_valve_ros.nodes.sim_outputs import SimOutputs
from coman_valve_ros.params import by_name, choice_problem
from coman_valve_ros.simulation.command_intake import Acceptance, CommandIntake, Gate, PublisherPoll
from coman_valve_ros.simulation.impedance import CommandRejected, ImpedanceCommand
from coman_valve_ros.simulation.link_stats import ControllerLinkStats, link_health
from coman_valve_ros.simulation.pacing import PacedClock, Schedule, Throttle
from coman_valve_ros.simulation.parameters import (CAMERA_RUNTIME_FIELDS, PARAMETERS, STREAM_RATES, default_valve,
                                                   watchdog_config, world_config)
from coman_valve_ros.simulation.softhand import hand_command_problem
from coman_valve_ros.simulation.valve import ValveConfigError
from coman_valve_ros.simulation.watchdog import CommandWatchdog
from coman_valve_ros.simulation.world import ComanWorld, ResetRequest, reset_options
from coman_valve_ros.transport import cdr

SPECS = by_name(PARAMETERS)
#: commands in: every one counts (depth 20, as the streams out)
COMMANDS_IN = with_depth(COMMANDS, 20)


def _stamp(t: float) -> TimeMsg:
    sec, nsec = divmod(int(round(t * 1e9)), 1_000_000_000)
    return TimeMsg(sec=sec, nanosec=nsec)


class SimNode(Node):
    """The simulated COMAN and its world."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('sim_node', **kwargs)
        # {name: value}: the read-only ones as declared, the others kept current by _apply_runtime (reading
        # them with get_parameter in the 1 kHz loop costs)
        self.params = declare_specs(self, PARAMETERS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        values = self.params
        self.physics_hz = float(values['physics_rate'])
        self.mode = str(values['clock_mode'])
        valve, self._default_valve, self._default_valve_xy = default_valve(values)
        self.world = ComanWorld(world_config(values, valve))
        self.dt = self.world.dt
        self.steps_per_tick = int(values['steps_per_tick'])
        self.paced_chunk = max(1, int(round(self.physics_hz / float(values['joint_states_rate']))))
        # Commands are taken as bytes and decoded from a template (transport/cdr.py), as the fast streams go out.
        self._cmd_dec = cdr.Decoder(cdr.JOINT_IMPEDANCE_COMMAND)
        self.out = SimOutputs(self, self.world.joint_state().names, float(values['diagnostics_period']) > 0.0)
        self.sub_cmd = self.create_subscription(JointImpedanceCommand, names.JOINT_IMPEDANCE_CMD, self._on_cmd,
                                                COMMANDS_IN, raw=True)
        self.create_subscription(SoftHandCommand, names.HANDS_COMMAND, self._on_hands, COMMANDS_IN)
        self.create_subscription(BaseStep, names.BASE_STEP, self._on_step, COMMANDS_IN)
        self.create_service(ResetWorld, names.SIM_RESET, self._on_reset)
        self.create_service(SetValveDynamics, names.SIM_SET_VALVE_DYNAMICS, self._on_set_valve)
        self._schedule = Schedule.of_rates({name: float(values[param]) for name, param in STREAM_RATES.items()})
        self._camera_on = bool(values['camera_enabled'])
        self._wait_start = 0.0
        self._cmd_publishers = PublisherPoll(self.sub_cmd.get_publisher_count)
        self._pacer = PacedClock(time.monotonic(), self.world.time)
        self._rejected = 0
        self._throttle = Throttle()
        self.ticks = 0
        self.watchdog = CommandWatchdog(watchdog_config(values))
        self.intake = CommandIntake(self.watchdog)
        self._lockstep_unanswered: float | None = None    # lockstep timeout [s wall] that just expired
        self._publish_watchdog()
        self.out.clock_mode(self.mode)
        self._create_timers(float(values['diagnostics_period']))
        self.get_logger().info(
            f'sim_node up: {self.mode} clock, physics {self.physics_hz:.0f} Hz, camera '
            f'{"on" if values["camera_enabled"] else "off"} '
            f'({self.world.config.camera.width}x{self.world.config.camera.height})')

    def _create_timers(self, diag_period: float) -> None:
        # The sim owns time: its loop runs on the steady clock, never on /clock.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = self.create_timer(0.001, self._on_timer, clock=steady)
        # Lockstep: while waiting for the controller the fast timer is cancelled (its wake-ups would cost
        # executor time); this slow one handles the timeout and a controller that went away.
        self._slow_timer = self.create_timer(0.01, self._on_slow_timer, clock=steady)
        self.link_stats = ControllerLinkStats()
        if diag_period > 0.0:
            self._diag_wall = time.monotonic()
            self.create_timer(diag_period, self._publish_diagnostics, clock=steady)

    # ------------------------------------------------------------------------------ parameters
    def _on_set_parameters(self, params) -> SetParametersResult:
        # rclpy has checked type, range and read-only against the descriptors; the choices are ours
        for p in params:
            problem = choice_problem(SPECS, p.name, p.value)
            if problem:
                return SetParametersResult(successful=False, reason=problem)
        if hasattr(self, 'world'):
            for p in params:
                self._apply_runtime(p.name, p.value)
        return SetParametersResult(successful=True)

    def _apply_runtime(self, name: str, value: Any) -> None:
        if name in self.params:
            self.params[name] = value
        if name == 'camera_enabled':
            self._camera_on = bool(value)
        elif name == 'camera_rate' and hasattr(self, '_schedule'):
            self._schedule.set_period('cam', 1.0 / float(value), self.world.time)
        elif name == 'clock_mode':
            # Restart the pacing and the lockstep wait from now: an old anchor would freeze a paced sim until
            # wall time caught up, an old wait start would time out (and trip the watchdog) at once.
            self.mode = value
            self._pacer.restart(time.monotonic(), self.world.time)
            self._wait_start = time.monotonic()
            self.out.clock_mode(value)
        elif name == 'real_time_factor':
            self._pacer.restart(time.monotonic(), self.world.time)
        elif name.startswith('watchdog.') and name != 'watchdog.resume_ramp':   # read at each resume
            self._apply_watchdog(name, float(value))
        elif name == 'camera_render_ground':
            self.world.set_ground_visible(bool(value))
        elif name in CAMERA_RUNTIME_FIELDS:
            setattr(self.world.config.camera, CAMERA_RUNTIME_FIELDS[name], float(value))

    def _apply_watchdog(self, name: str, value: float) -> None:
        setattr(self.watchdog.config, name.split('.', 1)[1], value)
        if self.watchdog.tripped and name in ('watchdog.hold_stiffness', 'watchdog.hold_damping'):
            # The hold in effect takes the new gains now (re-held where the arms are: no jump; K never rises)
            cfg = self.watchdog.config
            self.world.hold_compliant(cfg.hold_stiffness, cfg.hold_damping)
            self.get_logger().info(f'WATCHDOG: holding with K <= {cfg.hold_stiffness:g} Nm/rad, '
                                   f'D {cfg.hold_damping:g} Nm s/rad from now on')
        self._publish_watchdog()

    # ---------------------------------------------------------------------------------- loop
    def _on_timer(self) -> None:
        budget_end = time.monotonic() + 0.015      # leave the executor to other callbacks regularly
        if self.mode == ClockMode.LOCKSTEP:
            self._run_lockstep(budget_end)
            return
        rtf = float(self.params['real_time_factor'])
        chunk_t = self.paced_chunk * self.dt
        target, behind = self._pacer.target(rtf, time.monotonic(), self.world.time, chunk_t)
        if behind:                                 # fell behind: do not try to catch up forever
            self._warn_throttled('rtf', 5.0, f'cannot keep real_time_factor {rtf:g}; running slower')
        while self.world.time + chunk_t <= target + 1e-12 and time.monotonic() < budget_end:
            self._tick(self.paced_chunk)

    def _run_lockstep(self, budget_end: float) -> None:
        while time.monotonic() < budget_end:
            if self._blocked():
                if not self._timer.is_canceled():
                    self._timer.cancel()
                return
            self._tick(self.steps_per_tick)
            self._wait_start = time.monotonic()
        if self._timer.is_canceled():          # budget used up, not blocked: keep going on the fast timer
            self._timer.reset()

    def _on_slow_timer(self) -> None:
        if self.mode == ClockMode.LOCKSTEP:
            if self._timer.is_canceled():
                self._run_lockstep(time.monotonic() + 0.015)
        elif self._timer.is_canceled():
            self._timer.reset()

    def _blocked(self) -> bool:
        """Lockstep: is the last tick still unanswered by a matched controller?"""
        now = time.monotonic()
        timeout = float(self.params['lockstep_timeout'])
        gate = self.intake.lockstep_gate(
            now - self._wait_start, timeout, bool(self.params['lockstep_wait_for_controller']),
            lambda: self.sub_cmd.get_publisher_count() > 0 and self.out.joint_states.get_subscription_count() > 0,
            lambda: self._cmd_publishers.count(now))
        if gate is Gate.TIMED_OUT:
            self._warn_throttled('lockstep', 2.0, f'lockstep: no JointImpedanceCommand stamped >= '
                                 f'{self.intake.last_tick_ns * 1e-9:.3f} s within {timeout:g} s wall; advancing anyway')
            self._lockstep_unanswered = timeout     # the controller is stuck or dead: the watchdog holds
        return gate is Gate.WAIT

    def _check_watchdog(self) -> None:
        """Before each tick: trip into the compliant hold if the controller went silent or away."""
        unanswered, self._lockstep_unanswered = self._lockstep_unanswered, None
        wd = self.watchdog
        if not wd.watching:
            return
        reason = wd.check(self.world.time, self._cmd_publishers.count(time.monotonic()), unanswered)
        if not reason:
            return
        cfg = wd.config
        self.world.hold_compliant(cfg.hold_stiffness, cfg.hold_damping)
        joints = [n for n, c in zip(self.world.controller.joints, self.world.controller.commanded) if c]
        self.intake.tripped(joints)
        self.get_logger().warn(wd.hold_description(len(joints)))
        self._publish_watchdog()

    def _publish_watchdog(self) -> None:
        self.out.watchdog(self.watchdog.status())

    def _warn_throttled(self, key: str, period: float, text: str) -> None:
        if self._throttle.ready(key, period, time.monotonic()):
            self.get_logger().warn(text)

    def _tick(self, n: int) -> None:
        w = self.world
        self._check_watchdog()
        w.step(n)
        self.ticks += 1
        t = w.time
        ns = int(round(t * 1e9))
        sec, nsec = divmod(ns, 1_000_000_000)
        self.intake.tick(ns)
        stamp = None            # the Time message, built only for the slower topics that need one
        due = self._schedule
        if due.due('clock', t):
            self.out.clock(sec, nsec)
        self.out.joint_state(sec, nsec, w.joint_state())
        if due.due('wrench', t):
            self.out.wrenches(sec, nsec, w)
        self.link_stats.tick(ns, time.monotonic())
        if due.reached('gt', t) or (self._camera_on and due.reached('cam', t)) or w.step_events or w.walker.busy:
            stamp = TimeMsg(sec=sec, nanosec=nsec)
        if due.due('imu', t):
            self.out.imu(sec, nsec, w.imu())
        if due.due('gt', t):
            self.out.ground_truth(stamp, w)
        if self._camera_on and due.due('cam', t):
            self.out.camera(stamp, w.render_camera())
        for line in w.events:
            # Two call sites: rclpy's logger refuses a call site whose severity changes between calls.
            if line.startswith('warning'):
                self.get_logger().warn(line)
            else:
                self.get_logger().info(line)
        w.events.clear()
        for ev in w.step_events:
            self.out.status(stamp, ev.step_id, ev.status, ev.reason, ev.done)
        w.step_events.clear()
        if w.walker.busy and due.due('status', t):
            self.out.status(stamp, w.walker.active.step_id, BaseStepStatusCode.EXECUTING, '', w.walker.done())

    # ------------------------------------------------------------------------------ inputs
    def _on_cmd(self, raw: bytes) -> None:
        msg = decode_raw(self, raw, self._cmd_dec, JointImpedanceCommand)
        if msg is None:
            return
        stamp_ns = msg['sec'] * 1_000_000_000 + msg['nanosec']
        self.link_stats.command(stamp_ns, time.monotonic())
        ahead = self.intake.answer(stamp_ns)
        if ahead:
            self._warn_throttled('future', 2.0, ahead)
        refusal = self.intake.refusal(stamp_ns, msg['name'], self.sub_cmd.get_publisher_count)
        if refusal is not None:
            self._warn_throttled(refusal.kind, 1.0, refusal.text)
        else:
            self._follow(msg, stamp_ns)
        if self.mode == ClockMode.LOCKSTEP:
            self._run_lockstep(time.monotonic() + 0.015)

    def _follow(self, msg: dict, stamp_ns: int) -> None:
        """Hand a command the intake accepts to the world (it may still reject or clamp it)."""
        cmd = ImpedanceCommand(list(msg['name']), msg['position'], msg['velocity'], msg['stiffness'],
                               msg['damping'], msg['effort'], stamp_ns * 1e-9)
        held_q = self.world.controller.q_d.copy() if self.intake.needs_held_pose else None
        try:
            rep = self.world.set_command(cmd)
        except CommandRejected as exc:
            self._rejected += 1
            self.get_logger().warn(f'JointImpedanceCommand rejected ({exc.reason}); keeping the last good command '
                                   f'[{self._rejected} rejected so far]', throttle_duration_sec=1.0)
            return
        acceptance = self.intake.accepted(self.world.time)
        if acceptance.ramp:
            self._soft_start(acceptance, held_q)
        if rep.any():
            self.get_logger().warn(
                f'JointImpedanceCommand clamped: stiffness {rep.stiffness_clamped}, damping '
                f'{rep.damping_clamped}, position {rep.position_clamped}', throttle_duration_sec=2.0)

    def _soft_start(self, acceptance: Acceptance, held_q: Any) -> None:
        # One soft start for both cases: the command ending a watchdog hold, and the first command after a
        # ResetWorld (from the fresh posture: the controller may still be on its targets for the old world).
        ramp = float(self.params['watchdog.resume_ramp'])
        if held_q is not None:
            self.world.controller.soft_resume(held_q, int(round(ramp * self.physics_hz)))
        if acceptance.after_reset:
            self.get_logger().info(f'first command for this robot (start or world reset): set-point '
                                   f'ramped from the initial posture over {ramp:g} s')
        if acceptance.resumed:
            self.get_logger().info(f'WATCHDOG cleared at sim time {self.world.time:.3f} s: valid '
                                   f'JointImpedanceCommands again, following them (set-point ramped from '
                                   f'the held pose over {ramp:g} s)')
            self._publish_watchdog()

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        stats = self.link_stats.summary(now - self._diag_wall)
        self._diag_wall = now
        self.out.diagnostics(_stamp(self.world.time), *link_health(stats), stats, self._rejected)

    @property
    def rejected_commands(self) -> int:
        return self._rejected

    def _on_hands(self, msg: SoftHandCommand) -> None:
        problem = hand_command_problem(msg.left_closure, msg.right_closure, msg.max_grip_force)
        if problem:
            self.get_logger().warn(f'SoftHandCommand rejected: {problem}', throttle_duration_sec=1.0)
            return
        self.world.set_hands(msg.left_closure, msg.right_closure, msg.max_grip_force)

    def _on_step(self, msg: BaseStep) -> None:
        stamp = _stamp(self.world.time)
        for ev in self.world.request_step(msg.step_id, msg.forward, msg.lateral, msg.rotate, msg.duration,
                                          msg.stop):
            if ev.reason:
                self.get_logger().info(f'BaseStep {ev.step_id}: status {ev.status} ({ev.reason})')
            self.out.status(stamp, ev.step_id, ev.status, ev.reason, ev.done)
        self._schedule.next['status'] = self.world.time

    def _on_reset(self, req: ResetWorld.Request, res: ResetWorld.Response) -> ResetWorld.Response:
        try:
            options = reset_options(ResetRequest.of(req), self._default_valve, self._default_valve_xy, self.world.dt)
            if self.world.walker.busy:
                active = self.world.walker.active
                self.out.status(_stamp(self.world.time), active.step_id, BaseStepStatusCode.ABORTED, 'world reset',
                                self.world.walker.done())
            self.world.reset(options)
        except (ValueError, ValveConfigError) as exc:
            res.success = False
            res.message = f'reset refused: {exc}'
            self.get_logger().warn(res.message)
            return res
        self.intake.world_reset(int(round(self.world.time * 1e9)))     # (sim time goes on across a reset)
        # A fresh robot holds its initial posture until the next command arms the watchdog again.
        self.watchdog.reset()
        self._publish_watchdog()
        self._schedule.restart(self.world.time)
        res.success = True
        res.message = f'world reset: {options.describe()}'
        self.get_logger().info(res.message)
        return res

    def _on_set_valve(self, req: SetValveDynamics.Request, res: SetValveDynamics.Response):
        try:
            self.world.set_valve_dynamics(float(req.friction_torque), float(req.spring_stiffness),
                                          float(req.viscous_damping))
            res.success, res.message = True, self.world.valve.params.dynamics_text()
        except (RuntimeError, ValueError) as exc:
            res.success = False
            res.message = str(exc)
            self.get_logger().warn(f'set_valve_dynamics refused: {exc}')
        return res

    def destroy_node(self) -> None:
        try:
            self.world.close()
        finally:
            super().destroy_node()


def main(args: list[str] | None = None) -> None:
    run_node(SimNode, args)


if __name__ == '__main__':
    main()
