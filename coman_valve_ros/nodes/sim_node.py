"""sim_node: plays the robot (comanInterface + DSP boards) and the world, in PyBullet.

Topics (names from coman_valve_ros.names; QoS RELIABLE unless noted):
  publishes  /clock, /coman/joint_states (31 joints + LSoftHandSynergy/RSoftHandSynergy),
             /coman/wrist/{left,right}/wrench (sensor frame {left,right}_ft_sensor, see sim/README.md),
             /coman/imu (frame base), camera colour rgb8 / depth 32FC1 / camera_info (BEST_EFFORT, depth 5:
             subscribe with qos_profile_sensor_data), /coman/base/step_status,
             ground truth /coman/sim/ground_truth/{valve,base_pose} (tests and benchmarks only),
             /coman/sim/watchdog (std_msgs/String, latched: 'ok' | 'disabled' | 'tripped: <reason> ...')
  subscribes /coman/joint_impedance_cmd, /coman/hands/command, /coman/base/step
  services   /coman/sim/reset (ResetWorld), /coman/sim/set_valve_dynamics (SetValveDynamics)

Clock modes (parameter ``clock_mode``):
  * ``paced``: the sim advances in chunks of physics_rate / joint_states_rate physics steps (2 at the
    defaults -> joint_states at 500 Hz sim time) to track ``real_time_factor`` x wall time
    (0 = as fast as possible).
  * ``lockstep``: one tick = ``steps_per_tick`` physics steps (5 -> 200 Hz ticks, joint_states and
    wrenches published once per tick). After publishing a tick the sim waits for a
    JointImpedanceCommand whose header.stamp >= that tick's stamp, but only while a publisher of
    /coman/joint_impedance_cmd is matched (alone, it free-runs); after ``lockstep_timeout`` wall seconds
    it advances anyway (throttled warning). Controllers: stamp your command with the header.stamp of the
    joint_states it answers. Timers and callbacks never block, so the sim can share a
    SingleThreadedExecutor with other nodes. Same seed + lockstep = bit-identical trajectories.

Controller watchdog (``watchdog.*``, simulation/watchdog.py): once a first valid command arrived, if none
follows for ``command_timeout`` sim seconds, the command publisher disappears, or (lockstep) a tick stays
unanswered for ``lockstep_timeout``, the commanded joints hold the measured posture compliantly (K <=
hold_stiffness, D = hold_damping, tau_ff = 0, gravity compensated; SoftHands keep their closure) until valid
commands resume; lockstep free-runs while tripped. See sim/README.md.

The sim owns time: its own timer runs on the steady (wall) clock whatever use_sim_time says.
"""
from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import CameraInfo, Image, Imu, JointState
from std_msgs.msg import String

from coman_valve_msgs.msg import BaseStep, BaseStepStatus, JointImpedanceCommand, SoftHandCommand, \
    ValveGroundTruth
from coman_valve_msgs.srv import ResetWorld, SetValveDynamics
from coman_valve_ros import names
from coman_valve_ros.interfaces import BaseStepStatusCode
from coman_valve_ros.nodes.common import decode_raw, declare_specs, spin_events
from coman_valve_ros.nodes.qos import COMMANDS, LATCHED, STREAM_OUT, with_depth
from coman_valve_ros.params import by_name, choice_problem
from coman_valve_ros.simulation.command_intake import Acceptance, CommandIntake, Gate, PublisherPoll
from coman_valve_ros.simulation.impedance import CommandRejected, ImpedanceCommand
from coman_valve_ros.simulation.link_stats import ControllerLinkStats
from coman_valve_ros.simulation.parameters import PARAMETERS, default_valve, watchdog_config, world_config
from coman_valve_ros.simulation.valve import ValveConfigError
from coman_valve_ros.simulation.watchdog import CommandWatchdog
from coman_valve_ros.simulation.world import ComanWorld, ResetRequest, reset_options
from coman_valve_ros.transport import cdr

__all__ = ['PARAMETERS', 'SimNode', 'main']

SPECS = by_name(PARAMETERS)
#: commands in: every one counts (depth 20, as the streams out)
COMMANDS_IN = with_depth(COMMANDS, 20)
#: runtime-settable camera parameters -> CameraParams field
_CAMERA_FIELDS = {'depth_min_range': 'min_range', 'depth_max_range': 'max_range',
                  'depth_noise_std_1m': 'depth_noise_std_1m', 'depth_dropout': 'depth_dropout'}


def _stamp(t: float) -> TimeMsg:
    ns = int(round(t * 1e9))
    return TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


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
        self._create_codecs()
        self._create_interfaces()
        self._create_schedule(values)
        self._wait_start = 0.0
        self._cmd_publishers = PublisherPoll(self.sub_cmd.get_publisher_count)
        self._wall_anchor = time.monotonic()
        self._sim_anchor = self.world.time
        self._rejected = 0
        self._warned: dict[str, float] = {}
        self.ticks = 0
        self.watchdog = CommandWatchdog(watchdog_config(values))
        self.intake = CommandIntake(self.watchdog)
        self._lockstep_unanswered: float | None = None    # lockstep timeout [s wall] that just expired
        self._publish_watchdog()
        self._create_timers(float(values['diagnostics_period']))
        self.get_logger().info(
            f'sim_node up: {self.mode} clock, physics {self.physics_hz:.0f} Hz, camera '
            f'{"on" if values["camera_enabled"] else "off"} '
            f'({self.world.config.camera.width}x{self.world.config.camera.height})')

    def _create_codecs(self) -> None:
        # The 1 kHz streams are published as bytes from templates (transport/cdr.py: rclpy's message
        # conversion was the largest cost of a tick) and the commands taken as bytes; the wire format is the same.
        self._joint_names = list(self.world.joint_state().names)
        n = len(self._joint_names)
        self._js_enc = cdr.Encoder(cdr.JOINT_STATE, '', {'position': n, 'velocity': n, 'effort': n},
                                   name=self._joint_names)
        self._wrench_enc = {side: cdr.Encoder(cdr.WRENCH_STAMPED, f'{side}_ft_sensor') for side in ('left', 'right')}
        self._imu_enc = cdr.Encoder(cdr.IMU, names.FRAME_BASE)
        self._cmd_dec = cdr.Decoder(cdr.JOINT_IMPEDANCE_COMMAND)

    def _create_interfaces(self) -> None:
        self.pub_js = self.create_publisher(JointState, names.JOINT_STATES, STREAM_OUT)
        self.pub_clock = self.create_publisher(ClockMsg, names.CLOCK, STREAM_OUT)
        self.pub_wrench = {s: self.create_publisher(WrenchStamped, names.WRIST_WRENCH[s], STREAM_OUT)
                           for s in ('left', 'right')}
        self.pub_imu = self.create_publisher(Imu, names.IMU, STREAM_OUT)
        self.pub_rgb = self.create_publisher(Image, names.CAMERA_COLOR, qos_profile_sensor_data)
        self.pub_depth = self.create_publisher(Image, names.CAMERA_DEPTH, qos_profile_sensor_data)
        self.pub_info = self.create_publisher(CameraInfo, names.CAMERA_INFO, qos_profile_sensor_data)
        self.pub_status = self.create_publisher(BaseStepStatus, names.BASE_STEP_STATUS, STREAM_OUT)
        self.pub_gt_valve = self.create_publisher(ValveGroundTruth, names.GROUND_TRUTH_VALVE, STREAM_OUT)
        self.pub_gt_base = self.create_publisher(PoseStamped, names.GROUND_TRUTH_BASE, STREAM_OUT)
        # Latched: a supervisor joining late still sees whether the robot is in the watchdog hold.
        self.pub_watchdog = self.create_publisher(String, names.SIM_WATCHDOG, LATCHED)
        self.sub_cmd = self.create_subscription(JointImpedanceCommand, names.JOINT_IMPEDANCE_CMD, self._on_cmd,
                                                COMMANDS_IN, raw=True)
        self.create_subscription(SoftHandCommand, names.HANDS_COMMAND, self._on_hands, COMMANDS_IN)
        self.create_subscription(BaseStep, names.BASE_STEP, self._on_step, COMMANDS_IN)
        self.create_service(ResetWorld, names.SIM_RESET, self._on_reset)
        self.create_service(SetValveDynamics, names.SIM_SET_VALVE_DYNAMICS, self._on_set_valve)

    def _create_schedule(self, values: dict[str, Any]) -> None:
        """Next publication [s sim] and period [s sim] of each slower stream (0 = with every tick)."""
        self._next = {'clock': 0.0, 'wrench': 0.0, 'imu': 0.0, 'gt': 0.0, 'cam': 0.0, 'status': 0.0}
        clock_rate, wrench_rate = float(values['clock_rate']), float(values['wrench_rate'])
        self._period = {'clock': 1.0 / clock_rate if clock_rate > 0.0 else 0.0,
                        'wrench': 1.0 / wrench_rate if wrench_rate > 0.0 else 0.0,
                        'imu': 1.0 / float(values['imu_rate']), 'gt': 1.0 / float(values['ground_truth_rate']),
                        'cam': 1.0 / float(values['camera_rate']),
                        'status': 1.0 / float(values['step_status_rate'])}
        self._camera_on = bool(values['camera_enabled'])

    def _create_timers(self, diag_period: float) -> None:
        # The sim owns time: its loop runs on the steady clock, never on /clock.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = self.create_timer(0.001, self._on_timer, clock=steady)
        # Lockstep: while waiting for the controller the fast timer is cancelled (its wake-ups would cost
        # executor time); this slow one handles the timeout and a controller that went away.
        self._slow_timer = self.create_timer(0.01, self._on_slow_timer, clock=steady)
        self.link_stats = ControllerLinkStats()
        if diag_period > 0.0:
            self.pub_diag = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, 10)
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
        elif name == 'camera_rate' and hasattr(self, '_period'):
            self._period['cam'] = 1.0 / float(value)
            self._next['cam'] = min(self._next['cam'], self.world.time + self._period['cam'])
        elif name == 'clock_mode':
            # Restart the pacing and the lockstep wait from now: an old anchor would freeze a paced sim until
            # wall time caught up, an old wait start would time out (and trip the watchdog) at once.
            self.mode = value
            self._wall_anchor, self._sim_anchor = time.monotonic(), self.world.time
            self._wait_start = time.monotonic()
        elif name == 'real_time_factor':
            self._wall_anchor, self._sim_anchor = time.monotonic(), self.world.time
        elif name.startswith('watchdog.') and name != 'watchdog.resume_ramp':   # read at each resume
            self._apply_watchdog(name, float(value))
        elif name == 'camera_render_ground':
            self.world.set_ground_visible(bool(value))
        elif name in _CAMERA_FIELDS:
            setattr(self.world.config.camera, _CAMERA_FIELDS[name], float(value))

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
        if self.mode == 'lockstep':
            self._run_lockstep(budget_end)
            return
        rtf = float(self.params['real_time_factor'])
        now = time.monotonic()
        chunk_t = self.paced_chunk * self.dt
        if rtf <= 0.0:
            target = math.inf                      # as fast as possible
        else:
            target = self._sim_anchor + rtf * (now - self._wall_anchor)
            if target - self.world.time > 0.25:    # fell behind: do not try to catch up forever
                self._warn_throttled('rtf', 5.0, f'cannot keep real_time_factor {rtf:g}; running slower')
                self._wall_anchor, self._sim_anchor = now, self.world.time
                target = self.world.time + chunk_t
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
        if self.mode == 'lockstep':
            if self._timer.is_canceled():
                self._run_lockstep(time.monotonic() + 0.015)
        elif self._timer.is_canceled():
            self._timer.reset()

    def _blocked(self) -> bool:
        """Lockstep: is the last tick still unanswered by a matched controller?"""
        now = time.monotonic()
        timeout = float(self.params['lockstep_timeout'])
        gate = self.intake.lockstep_gate(now - self._wait_start, timeout,
                                         bool(self.params['lockstep_wait_for_controller']), self._controller_ready,
                                         lambda: self._cmd_publishers.count(now))
        if gate is Gate.TIMED_OUT:
            self._warn_throttled('lockstep', 2.0, f'lockstep: no JointImpedanceCommand stamped >= '
                                 f'{self.intake.last_tick_ns * 1e-9:.3f} s within {timeout:g} s wall; advancing anyway')
            self._lockstep_unanswered = timeout     # the controller is stuck or dead: the watchdog holds
        return gate is Gate.WAIT

    def _controller_ready(self) -> bool:
        return self.sub_cmd.get_publisher_count() > 0 and self.pub_js.get_subscription_count() > 0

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
        self.get_logger().warn(
            f'WATCHDOG tripped at sim time {self.world.time:.3f} s: {reason}. Holding the measured posture '
            f'compliantly (K <= {cfg.hold_stiffness:g} Nm/rad, D {cfg.hold_damping:g} Nm s/rad, gravity '
            f'compensated) on {len(joints)} commanded joints; SoftHands keep their closure. The next valid '
            f'JointImpedanceCommand is followed again.')
        self._publish_watchdog()

    def _publish_watchdog(self) -> None:
        self.pub_watchdog.publish(String(data=self.watchdog.status()))

    def _warn_throttled(self, key: str, period: float, text: str) -> None:
        # Own throttle: rclpy's throttled logging inspects the caller's frame on every call (slow in a loop).
        now = time.monotonic()
        if now - self._warned.get(key, -math.inf) >= period:
            self._warned[key] = now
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
        nxt = self._next
        if t + 1e-9 >= nxt['clock']:
            nxt['clock'] = t + self._period['clock']
            self.pub_clock.publish(cdr.encode_clock(sec, nsec))
        self._publish_state(sec, nsec)
        self.link_stats.tick(ns, time.monotonic())
        if t + 1e-9 >= min(nxt['gt'], nxt['cam'] if self._camera_on else math.inf) or w.step_events or w.walker.busy:
            stamp = TimeMsg(sec=sec, nanosec=nsec)
        if t + 1e-9 >= nxt['imu']:
            nxt['imu'] = t + self._period['imu']
            self._publish_imu(sec, nsec)
        if t + 1e-9 >= nxt['gt']:
            nxt['gt'] = t + self._period['gt']
            self._publish_ground_truth(stamp)
        if self._camera_on and t + 1e-9 >= nxt['cam']:
            nxt['cam'] = t + self._period['cam']
            self._publish_camera(stamp)
        for line in w.events:
            # Two call sites: rclpy's logger refuses a call site whose severity changes between calls.
            if line.startswith('warning'):
                self.get_logger().warn(line)
            else:
                self.get_logger().info(line)
        w.events.clear()
        for ev in w.step_events:
            self._publish_status(stamp, ev.step_id, ev.status, ev.reason, ev.done)
        w.step_events.clear()
        if w.walker.busy and t + 1e-9 >= nxt['status']:
            nxt['status'] = t + self._period['status']
            self._publish_status(stamp, w.walker.active.step_id, BaseStepStatusCode.EXECUTING, '', w.walker.done())

    # ------------------------------------------------------------------------------ publishers
    def _publish_state(self, sec: int, nsec: int) -> None:
        # Serialized from templates (transport/cdr.py): up to 1 kHz, see sim/README.md for the measured cost.
        s = self.world.joint_state()
        self.pub_js.publish(self._js_enc.encode(sec, nsec, position=s.position, velocity=s.velocity,
                                                effort=s.effort))
        t = self.world.time
        if t + 1e-9 < self._next['wrench']:
            return
        self._next['wrench'] = t + self._period['wrench']
        for side in ('left', 'right'):
            self.pub_wrench[side].publish(self._wrench_enc[side].encode(sec, nsec, wrench=self.world.wrench(side)))

    def _publish_imu(self, sec: int, nsec: int) -> None:
        s = self.world.imu()
        self.pub_imu.publish(self._imu_enc.encode(sec, nsec, orientation=s.orientation,
                                                  angular_velocity=s.angular_velocity,
                                                  linear_acceleration=s.linear_acceleration))

    def _publish_ground_truth(self, stamp: TimeMsg) -> None:
        pos, quat = self.world.base_pose()
        b = PoseStamped()
        b.header.stamp = stamp
        b.header.frame_id = names.FRAME_WORLD
        b.pose.position.x, b.pose.position.y, b.pose.position.z = (float(x) for x in pos)
        b.pose.orientation.x, b.pose.orientation.y, b.pose.orientation.z, b.pose.orientation.w = (
            float(x) for x in quat)
        self.pub_gt_base.publish(b)
        v = ValveGroundTruth()
        v.header.stamp = stamp
        v.header.frame_id = names.FRAME_WORLD
        valve = self.world.valve
        v.present = valve is not None
        if valve is not None:
            v.pose.position.x, v.pose.position.y, v.pose.position.z = (float(x) for x in valve.position)
            q = valve.quaternion()
            v.pose.orientation.x, v.pose.orientation.y, v.pose.orientation.z, v.pose.orientation.w = (
                float(x) for x in q)
            v.radius = float(valve.params.radius)
            v.angle = float(valve.angle)
            v.velocity = float(valve.velocity)
            v.friction_torque = float(valve.params.friction_torque)
            v.spring_stiffness = float(valve.params.spring_stiffness)
            v.viscous_damping = float(valve.params.viscous_damping)
        self.pub_gt_valve.publish(v)

    def _publish_camera(self, stamp: TimeMsg) -> None:
        f = self.world.render_camera()
        k = f.intrinsics
        rgb = Image()
        rgb.header.stamp = stamp
        rgb.header.frame_id = names.FRAME_CAMERA
        rgb.height, rgb.width, rgb.encoding, rgb.is_bigendian, rgb.step = k.height, k.width, 'rgb8', 0, 3 * k.width
        rgb.data = f.rgb.tobytes()
        depth = Image()
        depth.header = rgb.header
        depth.height, depth.width, depth.encoding, depth.is_bigendian, depth.step = (
            k.height, k.width, '32FC1', 0, 4 * k.width)
        depth.data = np.ascontiguousarray(f.depth, dtype='<f4').tobytes()
        info = CameraInfo()
        info.header = rgb.header
        info.height, info.width = k.height, k.width
        info.distortion_model = 'plumb_bob'
        info.d = [0.0] * 5
        info.k = [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0]
        info.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        info.p = [k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
        self.pub_rgb.publish(rgb)
        self.pub_depth.publish(depth)
        self.pub_info.publish(info)

    def _publish_status(self, stamp: TimeMsg, step_id: int, status: int, reason: str,
                        done: tuple[float, float, float]) -> None:
        m = BaseStepStatus()
        m.header.stamp = stamp
        m.step_id = int(step_id)
        m.status = int(status)
        m.reason = reason
        m.forward_done, m.lateral_done, m.rotate_done = (float(x) for x in done)
        self.pub_status.publish(m)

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
        if self.mode == 'lockstep':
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

    def _soft_start(self, acceptance: Acceptance, held_q: np.ndarray | None) -> None:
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
        st = DiagnosticStatus(name='sim_node: controller link', hardware_id='coman_sim',
                              message=f"{stats['ticks_per_s']:.0f} ticks/s, {stats['fraction_answered']:.0%} answered")
        # OK while every tick gets its command; WARN when some go unanswered (a late controller is held to
        # its last command, and in lockstep it slows the sim down instead).
        st.level = DiagnosticStatus.OK if stats['fraction_answered'] >= 0.99 or stats['ticks_per_s'] == 0 \
            else DiagnosticStatus.WARN
        st.values = [KeyValue(key=k, value=f'{v:.6g}') for k, v in stats.items()]
        st.values.append(KeyValue(key='rejected_commands', value=str(self._rejected)))
        msg = DiagnosticArray(status=[st])
        msg.header.stamp = _stamp(self.world.time)
        self.pub_diag.publish(msg)

    @property
    def rejected_commands(self) -> int:
        return self._rejected

    def _on_hands(self, msg: SoftHandCommand) -> None:
        vals = (msg.left_closure, msg.right_closure)
        if not all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in vals) or not math.isfinite(msg.max_grip_force):
            self.get_logger().warn(f'SoftHandCommand rejected: closures {vals} must be in [0, 1] and '
                                   f'max_grip_force finite ({msg.max_grip_force})', throttle_duration_sec=1.0)
            return
        self.world.set_hands(msg.left_closure, msg.right_closure, msg.max_grip_force)

    def _on_step(self, msg: BaseStep) -> None:
        stamp = _stamp(self.world.time)
        for ev in self.world.request_step(msg.step_id, msg.forward, msg.lateral, msg.rotate, msg.duration,
                                          msg.stop):
            if ev.reason:
                self.get_logger().info(f'BaseStep {ev.step_id}: status {ev.status} ({ev.reason})')
            self._publish_status(stamp, ev.step_id, ev.status, ev.reason, ev.done)
        self._next['status'] = self.world.time

    def _on_reset(self, req: ResetWorld.Request, res: ResetWorld.Response) -> ResetWorld.Response:
        p, o, s = req.valve_pose.position, req.valve_pose.orientation, req.robot_start
        request = ResetRequest(
            robot_start=(s.x, s.y, s.theta), remove_valve=bool(req.remove_valve), valve_position=(p.x, p.y, p.z),
            valve_orientation=(o.x, o.y, o.z, o.w), valve_radius=req.valve_radius, stand_height=req.stand_height,
            friction_torque=req.friction_torque, spring_stiffness=req.spring_stiffness,
            viscous_damping=req.viscous_damping, seed=int(req.seed))
        try:
            options = reset_options(request, self._default_valve, self._default_valve_xy, self.world.dt)
            if self.world.walker.busy:
                active = self.world.walker.active
                self._publish_status(_stamp(self.world.time), active.step_id, BaseStepStatusCode.ABORTED,
                                     'world reset', self.world.walker.done())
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
        self._next = {k: self.world.time for k in self._next}
        valve = options.valve
        res.success = True
        res.message = ('world reset: ' + (f'valve r={valve.radius:.3f} m at '
                                          f'{tuple(round(x, 3) for x in valve.position)}' if valve else 'no valve')
                       + f', robot at {options.robot_start}, seed {req.seed}')
        self.get_logger().info(res.message)
        return res

    def _on_set_valve(self, req: SetValveDynamics.Request, res: SetValveDynamics.Response):
        try:
            self.world.set_valve_dynamics(float(req.friction_torque), float(req.spring_stiffness),
                                          float(req.viscous_damping))
            p = self.world.valve.params
            res.success = True
            res.message = (f'valve friction {p.friction_torque:g} Nm, spring {p.spring_stiffness:g} Nm/rad, '
                           f'damping {p.viscous_damping:g} Nm s/rad')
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
    rclpy.init(args=args)
    node = SimNode()
    try:
        spin_events(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
