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
from collections.abc import Sequence
from typing import Any

import numpy as np
import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType,
                                SetParametersResult)
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import CameraInfo, Image, Imu, JointState
from std_msgs.msg import String

from coman_valve_msgs.msg import BaseStep, BaseStepStatus, JointImpedanceCommand, SoftHandCommand, \
    ValveGroundTruth
from coman_valve_msgs.srv import ResetWorld, SetValveDynamics
from coman_valve_ros import names
from coman_valve_ros.nodes.common import decode_raw, spin_events
from coman_valve_ros.simulation.camera import CameraParams
from coman_valve_ros.simulation.impedance import CommandRejected, ImpedanceCommand
from coman_valve_ros.simulation.link_stats import ControllerLinkStats
from coman_valve_ros.simulation.softhand import HandParams
from coman_valve_ros.simulation.valve import ValveConfigError, ValveParams, facing_rotation
from coman_valve_ros.simulation.walker import EXECUTING, WalkerLimits
from coman_valve_ros.simulation.watchdog import CommandWatchdog, WatchdogConfig
from coman_valve_ros.simulation.world import (DEFAULT_D, DEFAULT_D_MAX, DEFAULT_K, DEFAULT_K_MAX,
                                              DEFAULT_POSTURE, TORQUE_JOINTS, ComanWorld, ResetOptions,
                                              WorldConfig, valve_from_request)
from coman_valve_ros.transport import cdr

# name: (default, description, (min, max) or choices or None, read_only)
#: |x|, |y| of a robot start or valve position a ResetWorld may ask for [m], as the robot_start parameters
WORLD_HALF_SIZE = 50.0

PARAMS: dict[str, tuple[Any, str, Any, bool]] = {
    'clock_mode': ('paced', "'paced' (real-time factor) or 'lockstep' (driven by the controller)",
                   ('paced', 'lockstep'), False),
    'real_time_factor': (1.0, 'paced mode: sim seconds per wall second; 0 = as fast as possible',
                         (0.0, 100.0), False),
    'steps_per_tick': (5, 'lockstep: physics steps per control tick (5 at 1 kHz = 200 Hz)', (1, 100), True),
    'lockstep_timeout': (2.0, '[s wall] lockstep: advance anyway if no command answers a tick', (0.001, 600.0),
                         False),
    'lockstep_wait_for_controller': (False, 'lockstep: do not start before a command publisher and a joint_states '
                                     'subscriber are matched (reproducible starts in tests)', None, False),
    'physics_rate': (1000.0, '[Hz] physics and joint impedance rate', (200.0, 5000.0), True),
    'joint_states_rate': (500.0, '[Hz sim] paced mode: joint_states/wrench/clock rate (lockstep: per tick)',
                          (10.0, 1000.0), True),
    'clock_rate': (0.0, '[Hz sim] /clock rate; 0 = with every joint_states tick. Lower it at high joint_states '
                   'rates: every /clock costs each sim-time node a delivery, and controllers are ticked by '
                   'joint_states stamps, not by /clock (nodes\' sim-time clocks then advance in steps of '
                   '1/clock_rate)', (0.0, 1000.0), True),
    'wrench_rate': (0.0, '[Hz sim] wrist F/T wrench rate; 0 = with every joint_states tick', (0.0, 1000.0), True),
    'imu_rate': (200.0, '[Hz sim] IMU rate', (1.0, 1000.0), True),
    'ground_truth_rate': (50.0, '[Hz sim] ground-truth topics rate', (1.0, 1000.0), True),
    'step_status_rate': (20.0, '[Hz sim] BaseStepStatus EXECUTING rate while walking', (1.0, 200.0), True),
    'camera_enabled': (True, 'render and publish the RGB-D camera', None, False),
    'camera_rate': (10.0, '[Hz sim] camera rate (settable at run time: a frame costs ~25 ms of this '
                    'process at 320x240, so a pilot lowers it while the camera is not needed)', (0.5, 30.0), False),
    'camera_width': (320, '[px] image width (640x480 renders ~4x slower, see sim/README.md)', (16, 1280), True),
    'camera_height': (240, '[px] image height', (16, 960), True),
    'camera_fov_vertical_deg': (45.0, '[deg] vertical field of view (Xtion-like 58x45 at 4:3)', (10.0, 120.0),
                                True),
    'camera_render_ground': (True, 'draw the floor in the camera images (false: white, NaN depth; ~3.5x '
                             'cheaper frames)', None, False),
    'depth_min_range': (0.4, '[m] nearer depth -> NaN', (0.0, 10.0), False),
    'depth_max_range': (4.0, '[m] farther depth -> NaN', (0.1, 20.0), False),
    'depth_noise_std_1m': (0.0015, '[m] depth noise std at 1 m (scales with z^2)', (0.0, 0.1), False),
    'depth_dropout': (0.01, 'probability that a valid depth pixel is NaN', (0.0, 0.99), False),
    'diagnostics_period': (1.0, '[s wall] /diagnostics period: controller link statistics (ticks and commands '
                           'per second, fraction of ticks answered, command age and latency); 0 = off',
                           (0.0, 60.0), True),
    'gui': (False, 'PyBullet GUI instead of DIRECT', None, True),
    'seed': (0, 'random seed (sensor noise) of the initial world; ResetWorld sets its own', (0, 2 ** 31 - 1),
             True),
    'robot_start.x': (0.0, '[m] initial base x in world', (-WORLD_HALF_SIZE, WORLD_HALF_SIZE), True),
    'robot_start.y': (0.0, '[m] initial base y in world', (-WORLD_HALF_SIZE, WORLD_HALF_SIZE), True),
    'robot_start.yaw': (0.0, '[rad] initial base yaw in world', (-math.pi, math.pi), True),
    'valve.present': (True, 'initial world has a valve', None, True),
    'valve.x': (1.0, '[m] default valve hub x in world', (-WORLD_HALF_SIZE, WORLD_HALF_SIZE), True),
    'valve.y': (0.0, '[m] default valve hub y in world', (-WORLD_HALF_SIZE, WORLD_HALF_SIZE), True),
    'valve.height': (0.85, '[m] default valve centre height', (0.6, 1.0), True),
    'valve.radius': (0.15, '[m] default rim radius', (0.08, 0.25), True),
    'valve.tube_radius': (0.012, '[m] rim tube radius', (0.005, 0.03), True),
    'valve.friction_torque': (2.0, '[Nm] default Coulomb friction', (0.0, 100.0), True),
    'valve.spring_stiffness': (0.0, '[Nm/rad] default torsional spring', (0.0, 1000.0), True),
    'valve.viscous_damping': (0.05, '[Nm s/rad] default viscous damping', (0.0, 100.0), True),
    'impedance.k_min': (0.0, '[Nm/rad] lower stiffness bound of every joint', (0.0, 100.0), True),
    'impedance.d_min': (0.0, '[Nm s/rad] lower damping bound of every joint', (0.0, 10.0), True),
    'hand.default_grip_force': (40.0, '[N] grip force bound when SoftHandCommand.max_grip_force <= 0',
                                (1.0, 200.0), True),
    'hand.max_grip_force': (100.0, '[N] upper bound on requested grip force', (1.0, 500.0), True),
    'hand.time_constant': (0.15, '[s] synergy first-order lag', (0.01, 5.0), True),
    'hand.grasp_threshold': (0.6, 'synergy at/above which a grasp can be made', (0.05, 1.0), True),
    'hand.release_threshold': (0.4, 'synergy below which a grasp is released', (0.0, 1.0), True),
    'hand.capture_distance': (0.02, '[m] max rim distance from the palm centre to grasp', (0.001, 0.1), True),
    'hand.break_distance': (0.04, '[m] grasp lost when its attachment points drift apart more', (0.005, 0.5),
                            True),
    'walk.max_linear_velocity': (0.25, '[m/s] base speed limit', (0.01, 2.0), True),
    'walk.max_linear_acceleration': (0.5, '[m/s^2] base acceleration limit', (0.01, 10.0), True),
    'walk.max_angular_velocity': (0.6, '[rad/s] base yaw rate limit', (0.01, 5.0), True),
    'walk.max_angular_acceleration': (1.5, '[rad/s^2] base yaw acceleration limit', (0.01, 20.0), True),
    'walk.max_step_forward': (0.5, '[m] larger |forward| per step is rejected', (0.01, 5.0), True),
    'walk.max_step_lateral': (0.3, '[m] larger |lateral| per step is rejected', (0.01, 5.0), True),
    'walk.max_step_rotate': (0.8, '[rad] larger |rotate| per step is rejected', (0.01, 3.2), True),
    'watchdog.command_timeout': (0.25, '[s sim] no valid JointImpedanceCommand for this long: hold the measured '
                                 'posture compliantly; 0 = watchdog off', (0.0, 60.0), False),
    'watchdog.hold_stiffness': (40.0, '[Nm/rad] watchdog hold: K = min(commanded K, this), then clamped to the '
                                "joint's bounds", (0.0, 1000.0), False),
    'watchdog.hold_damping': (4.0, "[Nm s/rad] watchdog hold damping (clamped to the joint's bounds)",
                              (0.0, 100.0), False),
    'watchdog.resume_ramp': (0.5, '[s sim] after a hold, and for the first command after a ResetWorld, the '
                              'set-point moves from the held (fresh) pose to the command over this time (soft '
                              'start); 0 = at once', (0.0, 10.0), False),
}
for _s, _v in DEFAULT_K_MAX.items():
    PARAMS[f'impedance.k_max.{_s}'] = (_v, f'[Nm/rad] stiffness upper bound of {_s}', (0.0, 10000.0), True)
    PARAMS[f'impedance.d_max.{_s}'] = (DEFAULT_D_MAX[_s], f'[Nm s/rad] damping upper bound of {_s}',
                                       (0.0, 500.0), True)
    PARAMS[f'impedance.k_default.{_s}'] = (DEFAULT_K[_s], f'[Nm/rad] initial stiffness of {_s}', (0.0, 10000.0),
                                           True)
    PARAMS[f'impedance.d_default.{_s}'] = (DEFAULT_D[_s], f'[Nm s/rad] initial damping of {_s}', (0.0, 500.0),
                                           True)
for _j in TORQUE_JOINTS:
    PARAMS[f'initial_posture.{_j}'] = (DEFAULT_POSTURE.get(_j, 0.0), f'[rad] initial position of {_j}',
                                       (-3.5, 3.5), True)

RELIABLE = QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _stamp(t: float) -> TimeMsg:
    ns = int(round(t * 1e9))
    return TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class SimNode(Node):
    """The simulated COMAN and its world."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('sim_node', **kwargs)
        for name, (default, description, bounds, read_only) in PARAMS.items():
            self._declare(name, default, description, bounds, read_only)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        g = self.get_parameter
        self.physics_hz = float(g('physics_rate').value)
        self.mode = str(g('clock_mode').value)
        self.world = ComanWorld(self._world_config())
        self.dt = self.world.dt
        self.steps_per_tick = int(g('steps_per_tick').value)
        self.paced_chunk = max(1, int(round(self.physics_hz / float(g('joint_states_rate').value))))
        self._joint_names = list(self.world.joint_state().names)
        # The 1 kHz streams are published as bytes from templates (transport/cdr.py: rclpy's message
        # conversion was the largest cost of a tick) and the commands taken as bytes; the wire format is the same.
        n = len(self._joint_names)
        self._js_enc = cdr.Encoder(cdr.JOINT_STATE, '', {'position': n, 'velocity': n, 'effort': n},
                                   name=self._joint_names)
        self._wrench_enc = {side: cdr.Encoder(cdr.WRENCH_STAMPED, f'{side}_ft_sensor') for side in ('left', 'right')}
        self._imu_enc = cdr.Encoder(cdr.IMU, names.FRAME_BASE)
        self._cmd_dec = cdr.Decoder(cdr.JOINT_IMPEDANCE_COMMAND)

        self.pub_js = self.create_publisher(JointState, names.JOINT_STATES, RELIABLE)
        self.pub_clock = self.create_publisher(ClockMsg, names.CLOCK, RELIABLE)
        self.pub_wrench = {s: self.create_publisher(WrenchStamped, names.WRIST_WRENCH[s], RELIABLE)
                           for s in ('left', 'right')}
        self.pub_imu = self.create_publisher(Imu, names.IMU, RELIABLE)
        self.pub_rgb = self.create_publisher(Image, names.CAMERA_COLOR, qos_profile_sensor_data)
        self.pub_depth = self.create_publisher(Image, names.CAMERA_DEPTH, qos_profile_sensor_data)
        self.pub_info = self.create_publisher(CameraInfo, names.CAMERA_INFO, qos_profile_sensor_data)
        self.pub_status = self.create_publisher(BaseStepStatus, names.BASE_STEP_STATUS, RELIABLE)
        self.pub_gt_valve = self.create_publisher(ValveGroundTruth, names.GROUND_TRUTH_VALVE, RELIABLE)
        self.pub_gt_base = self.create_publisher(PoseStamped, names.GROUND_TRUTH_BASE, RELIABLE)
        # Latched: a supervisor joining late still sees whether the robot is in the watchdog hold.
        self.pub_watchdog = self.create_publisher(String, names.SIM_WATCHDOG, LATCHED)
        self.sub_cmd = self.create_subscription(JointImpedanceCommand, names.JOINT_IMPEDANCE_CMD, self._on_cmd,
                                                RELIABLE, raw=True)
        self.create_subscription(SoftHandCommand, names.HANDS_COMMAND, self._on_hands, RELIABLE)
        self.create_subscription(BaseStep, names.BASE_STEP, self._on_step, RELIABLE)
        self.create_service(ResetWorld, names.SIM_RESET, self._on_reset)
        self.create_service(SetValveDynamics, names.SIM_SET_VALVE_DYNAMICS, self._on_set_valve)

        self._next = {'clock': 0.0, 'wrench': 0.0, 'imu': 0.0, 'gt': 0.0, 'cam': 0.0, 'status': 0.0}
        # Cached periods (get_parameter in the 1 kHz loop costs); camera_rate updates its own at run time.
        clock_rate = float(g('clock_rate').value)
        wrench_rate = float(g('wrench_rate').value)
        self._period = {'clock': 1.0 / clock_rate if clock_rate > 0.0 else 0.0,
                        'wrench': 1.0 / wrench_rate if wrench_rate > 0.0 else 0.0,
                        'imu': 1.0 / float(g('imu_rate').value), 'gt': 1.0 / float(g('ground_truth_rate').value),
                        'cam': 1.0 / float(g('camera_rate').value),
                        'status': 1.0 / float(g('step_status_rate').value)}
        self._camera_on = bool(g('camera_enabled').value)
        self._last_tick_ns: int | None = None
        self._last_cmd_ns = -1
        self._held_joints: list[str] = []   # the joints the watchdog's last trip holds
        # ResetWorld: sim time of the reset [ns] (commands stamped up to it answered the world before it) and
        # whether the first command for the fresh robot is still to come (it starts with the resume ramp)
        self._reset_ns = -1
        # True from the start too: a sim restarted under running controllers gets their old set-points first
        self._ramp_next_command = True
        self._wait_start = 0.0
        self._pub_count = 0
        self._pub_count_checked = -1.0
        self._wall_anchor = time.monotonic()
        self._sim_anchor = self.world.time
        self._rejected = 0
        self._warned: dict[str, float] = {}
        self.ticks = 0
        self.watchdog = CommandWatchdog(WatchdogConfig(
            command_timeout=float(g('watchdog.command_timeout').value),
            hold_stiffness=float(g('watchdog.hold_stiffness').value),
            hold_damping=float(g('watchdog.hold_damping').value)))
        self._lockstep_unanswered: float | None = None    # lockstep timeout [s wall] that just expired
        self._publish_watchdog()
        # The sim owns time: its loop runs on the steady clock, never on /clock.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = self.create_timer(0.001, self._on_timer, clock=steady)
        # Lockstep: while waiting for the controller the fast timer is cancelled (its wake-ups would cost
        # executor time); this slow one handles the timeout and a controller that went away.
        self._slow_timer = self.create_timer(0.01, self._on_slow_timer, clock=steady)
        self.link_stats = ControllerLinkStats()
        diag_period = float(g('diagnostics_period').value)
        if diag_period > 0.0:
            self.pub_diag = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, 10)
            self._diag_wall = time.monotonic()
            self.create_timer(diag_period, self._publish_diagnostics, clock=steady)
        self.get_logger().info(
            f'sim_node up: {self.mode} clock, physics {self.physics_hz:.0f} Hz, camera '
            f'{"on" if g("camera_enabled").value else "off"} '
            f'({self.world.config.camera.width}x{self.world.config.camera.height})')

    # ------------------------------------------------------------------------------ parameters
    def _declare(self, name: str, default: Any, description: str, bounds: Any, read_only: bool) -> None:
        kind = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
                float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}[type(default)]
        desc = ParameterDescriptor(description=description, type=kind, read_only=read_only)
        if isinstance(bounds, tuple) and len(bounds) == 2 and not isinstance(bounds[0], str):
            if kind == ParameterType.PARAMETER_INTEGER:
                desc.integer_range = [IntegerRange(from_value=int(bounds[0]), to_value=int(bounds[1]), step=1)]
            else:
                desc.floating_point_range = [FloatingPointRange(from_value=float(bounds[0]),
                                                                to_value=float(bounds[1]), step=0.0)]
        elif bounds is not None:
            desc.additional_constraints = f'one of {list(bounds)}'
        value = self.declare_parameter(name, default, desc).value
        reason = self._check(name, value)
        if reason:
            raise ValueError(f'parameter {name}: {reason}')

    @staticmethod
    def _check(name: str, value: Any) -> str:
        spec = PARAMS.get(name)
        if spec is None:
            return ''
        bounds = spec[2]
        if isinstance(bounds, tuple) and bounds and isinstance(bounds[0], str):
            return '' if value in bounds else f'{value!r} not in {list(bounds)}'
        if isinstance(bounds, tuple) and isinstance(value, (int, float)) and not isinstance(value, bool):
            if not (math.isfinite(float(value)) and bounds[0] <= value <= bounds[1]):
                return f'{value} outside [{bounds[0]}, {bounds[1]}]'
        return ''

    def _on_set_parameters(self, params) -> SetParametersResult:
        for p in params:
            reason = self._check(p.name, p.value)
            if reason:
                return SetParametersResult(successful=False, reason=f'{p.name}: {reason}')
        if hasattr(self, 'world'):
            for p in params:
                self._apply_runtime(p.name, p.value)
        return SetParametersResult(successful=True)

    def _apply_runtime(self, name: str, value: Any) -> None:
        cam = self.world.config.camera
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
            setattr(self.watchdog.config, name.split('.', 1)[1], float(value))
            if self.watchdog.tripped and name in ('watchdog.hold_stiffness', 'watchdog.hold_damping'):
                # The hold in effect takes the new gains now (re-held where the arms are: no jump; K never rises)
                cfg = self.watchdog.config
                self.world.hold_compliant(cfg.hold_stiffness, cfg.hold_damping)
                self.get_logger().info(f'WATCHDOG: holding with K <= {cfg.hold_stiffness:g} Nm/rad, '
                                       f'D {cfg.hold_damping:g} Nm s/rad from now on')
            self._publish_watchdog()
        elif name == 'camera_render_ground':
            self.world.set_ground_visible(bool(value))
        elif name == 'depth_min_range':
            cam.min_range = float(value)
        elif name == 'depth_max_range':
            cam.max_range = float(value)
        elif name == 'depth_noise_std_1m':
            cam.depth_noise_std_1m = float(value)
        elif name == 'depth_dropout':
            cam.depth_dropout = float(value)

    def _world_config(self) -> WorldConfig:
        g = lambda n: self.get_parameter(n).value  # noqa: E731
        rs = (float(g('robot_start.x')), float(g('robot_start.y')), float(g('robot_start.yaw')))
        valve = None
        if g('valve.present'):
            pos = np.array([g('valve.x'), g('valve.y'), g('valve.height')], dtype=float)
            valve = ValveParams(position=tuple(pos), rotation=tuple(map(tuple, facing_rotation(pos, np.array(rs[:2])))),
                                radius=float(g('valve.radius')), tube_radius=float(g('valve.tube_radius')),
                                friction_torque=float(g('valve.friction_torque')),
                                spring_stiffness=float(g('valve.spring_stiffness')),
                                viscous_damping=float(g('valve.viscous_damping')))
        suffixes = list(DEFAULT_K_MAX)
        cam = CameraParams(width=int(g('camera_width')), height=int(g('camera_height')),
                           fov_vertical_deg=float(g('camera_fov_vertical_deg')),
                           min_range=float(g('depth_min_range')), max_range=float(g('depth_max_range')),
                           depth_noise_std_1m=float(g('depth_noise_std_1m')), depth_dropout=float(g('depth_dropout')),
                           render_ground=bool(g('camera_render_ground')))
        hand = HandParams(default_grip_force=float(g('hand.default_grip_force')),
                          max_grip_force=float(g('hand.max_grip_force')), time_constant=float(g('hand.time_constant')),
                          grasp_threshold=float(g('hand.grasp_threshold')),
                          release_threshold=float(g('hand.release_threshold')),
                          capture_distance=float(g('hand.capture_distance')),
                          break_distance=float(g('hand.break_distance')))
        walk = WalkerLimits(**{k: float(g(f'walk.{k}')) for k in (
            'max_linear_velocity', 'max_linear_acceleration', 'max_angular_velocity', 'max_angular_acceleration',
            'max_step_forward', 'max_step_lateral', 'max_step_rotate')})
        self._default_valve = valve or ValveParams(
            radius=float(g('valve.radius')), friction_torque=float(g('valve.friction_torque')),
            spring_stiffness=float(g('valve.spring_stiffness')), viscous_damping=float(g('valve.viscous_damping')))
        self._default_valve_xy = (float(g('valve.x')), float(g('valve.y')), float(g('valve.height')))
        return WorldConfig(
            physics_hz=float(g('physics_rate')), gui=bool(g('gui')), valve=valve, camera=cam, hand=hand, walker=walk,
            robot_start=rs, seed=int(g('seed')),
            k_min=float(g('impedance.k_min')), d_min=float(g('impedance.d_min')),
            k_max={s: float(g(f'impedance.k_max.{s}')) for s in suffixes},
            d_max={s: float(g(f'impedance.d_max.{s}')) for s in suffixes},
            k_default={s: float(g(f'impedance.k_default.{s}')) for s in suffixes},
            d_default={s: float(g(f'impedance.d_default.{s}')) for s in suffixes},
            posture={j: float(g(f'initial_posture.{j}')) for j in TORQUE_JOINTS})

    # ---------------------------------------------------------------------------------- loop
    def _on_timer(self) -> None:
        budget_end = time.monotonic() + 0.015      # leave the executor to other callbacks regularly
        if self.mode == 'lockstep':
            self._run_lockstep(budget_end)
            return
        rtf = float(self.get_parameter('real_time_factor').value)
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
        if self._last_tick_ns is None:
            if not self.get_parameter('lockstep_wait_for_controller').value:
                return False
            # Start only once the controller can hear the first tick and answer it.
            return not (self.sub_cmd.get_publisher_count() > 0 and self.pub_js.get_subscription_count() > 0)
        if self.watchdog.tripped:
            return False            # holding without a controller: free-run until a fresh command answers
        if self._command_publishers(now) == 0 or self._last_cmd_ns >= self._last_tick_ns:
            return False
        timeout = float(self.get_parameter('lockstep_timeout').value)
        if now - self._wait_start > timeout:
            self._warn_throttled('lockstep', 2.0,
                                 f'lockstep: no JointImpedanceCommand stamped >= {self._last_tick_ns * 1e-9:.3f} s '
                                 f'within {timeout:g} s wall; advancing anyway')
            self._lockstep_unanswered = timeout     # the controller is stuck or dead: the watchdog holds
            return False
        return True

    def _command_publishers(self, now: float) -> int:
        """Matched JointImpedanceCommand publishers, polled at most every 50 ms (always while 0: a new
        controller is noticed at once)."""
        if now - self._pub_count_checked > 0.05 or self._pub_count == 0:
            self._pub_count = self.sub_cmd.get_publisher_count()
            self._pub_count_checked = now
        return self._pub_count

    def _check_watchdog(self) -> None:
        """Before each tick: trip into the compliant hold if the controller went silent or away."""
        unanswered, self._lockstep_unanswered = self._lockstep_unanswered, None
        wd = self.watchdog
        if not wd.watching:
            return
        reason = wd.check(self.world.time, self._command_publishers(time.monotonic()), unanswered)
        if not reason:
            return
        cfg = wd.config
        self.world.hold_compliant(cfg.hold_stiffness, cfg.hold_damping)
        joints = [n for n, c in zip(self.world.controller.joints, self.world.controller.commanded) if c]
        self._held_joints = joints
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
        self._last_tick_ns = ns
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
            self._publish_status(stamp, w.walker.active.step_id, EXECUTING, '', w.walker.done())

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
        if self._last_tick_ns is None:
            pass                    # no tick published yet: nothing to answer
        elif stamp_ns > self._last_tick_ns:
            # Not an answer to any tick (a controller stamping wall time, or a bag): it must not unblock
            # lockstep until sim time gets there.
            self._warn_throttled('future', 2.0, f'JointImpedanceCommand stamped {stamp_ns * 1e-9:.3f} s, ahead of '
                                 f'sim time {self._last_tick_ns * 1e-9:.3f} s: does not answer a tick (lockstep '
                                 'waits on); stamp commands with the joint_states they answer')
        else:
            self._last_cmd_ns = max(self._last_cmd_ns, stamp_ns)   # any answer unblocks the tick
        if stamp_ns <= self._reset_ns:
            # Planned for the world before a ResetWorld (queued, or a controller that has not seen the fresh
            # robot yet): it answered that world's tick, but its set-point means nothing for this robot.
            self._warn_throttled('reset', 1.0, f'ignoring a JointImpedanceCommand stamped {stamp_ns * 1e-9:.3f} s, '
                                 f'at or before the world reset at {self._reset_ns * 1e-9:.3f} s')
            if self.mode == 'lockstep':
                self._run_lockstep(time.monotonic() + 0.015)
            return
        refused = self._resume_refused(stamp_ns, msg['name']) if self.watchdog.tripped else ''
        if refused:
            self._warn_throttled('stale', 1.0, f'WATCHDOG: ignoring a JointImpedanceCommand {refused} (still holding)')
            if self.mode == 'lockstep':
                self._run_lockstep(time.monotonic() + 0.015)
            return
        cmd = ImpedanceCommand(list(msg['name']), msg['position'], msg['velocity'], msg['stiffness'],
                               msg['damping'], msg['effort'], stamp_ns * 1e-9)
        held_q = self.world.controller.q_d.copy() if self.watchdog.tripped or self._ramp_next_command else None
        try:
            rep = self.world.set_command(cmd)
        except CommandRejected as exc:
            self._rejected += 1
            self.get_logger().warn(f'JointImpedanceCommand rejected ({exc.reason}); keeping the last good command '
                                   f'[{self._rejected} rejected so far]', throttle_duration_sec=1.0)
        else:
            # One soft start for both cases: the command ending a watchdog hold, and the first command after a
            # ResetWorld (from the fresh posture: the controller may still be on its targets for the old world).
            after_reset, self._ramp_next_command = self._ramp_next_command, False
            resumed = self.watchdog.command_accepted(self.world.time)
            if resumed or after_reset:
                ramp = float(self.get_parameter('watchdog.resume_ramp').value)
                if held_q is not None:
                    self.world.controller.soft_resume(held_q, int(round(ramp * self.physics_hz)))
                if after_reset:
                    self.get_logger().info(f'first command for this robot (start or world reset): set-point '
                                           f'ramped from the initial posture over {ramp:g} s')
                if resumed:
                    self.get_logger().info(f'WATCHDOG cleared at sim time {self.world.time:.3f} s: valid '
                                           f'JointImpedanceCommands again, following them (set-point ramped from '
                                           f'the held pose over {ramp:g} s)')
                    self._publish_watchdog()
            if rep.any():
                self.get_logger().warn(
                    f'JointImpedanceCommand clamped: stiffness {rep.stiffness_clamped}, damping '
                    f'{rep.damping_clamped}, position {rep.position_clamped}', throttle_duration_sec=2.0)
        if self.mode == 'lockstep':
            self._run_lockstep(time.monotonic() + 0.015)

    def _resume_refused(self, stamp_ns: int, joint_names: Sequence[str]) -> str:
        """While tripped: why this command must not end the hold ('' = it may). Stale (CommandWatchdog.stale;
        the publisher count is a graph query, made only while tripped), stamped ahead of sim time, or not naming
        every held joint (a command for some of them must not report 'ok' while the others stay held)."""
        stale = self.watchdog.stale(stamp_ns * 1e-9, self.sub_cmd.get_publisher_count())
        if stale:
            return stale
        if self._last_tick_ns is not None and stamp_ns > self._last_tick_ns:
            # answers no tick (wall-clock stamps, a bag): not proof of a controller following this robot
            return f'stamped {stamp_ns * 1e-9:.3f} s, ahead of sim time {self._last_tick_ns * 1e-9:.3f} s'
        missing = [n for n in self._held_joints if n not in joint_names]
        return f'that does not name the held joints {missing}' if missing else ''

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
        try:
            start = (float(req.robot_start.x), float(req.robot_start.y), float(req.robot_start.theta))
            if not all(math.isfinite(v) for v in start):
                raise ValueError('robot_start is not finite')
            # far out the renderer's float32 view matrix loses centimetres (64 m at 1e9 m): the camera is useless
            far = [f'{k} {v:g} m' for k, v in (('robot_start.x', start[0]), ('robot_start.y', start[1]),
                                                ('valve_pose.position.x', float(req.valve_pose.position.x)),
                                                ('valve_pose.position.y', float(req.valve_pose.position.y)))
                   if math.isfinite(v) and abs(v) > WORLD_HALF_SIZE]
            if far:
                raise ValueError(f'outside the +-{WORLD_HALF_SIZE:g} m world: {", ".join(far)}')
            valve = None
            if not req.remove_valve:
                # A NaN would fail the "given?" tests below and silently become the default: refuse it instead.
                p, o = req.valve_pose.position, req.valve_pose.orientation
                fields = {'valve_radius': (req.valve_radius,), 'friction_torque': (req.friction_torque,),
                          'spring_stiffness': (req.spring_stiffness,), 'viscous_damping': (req.viscous_damping,),
                          'stand_height': (req.stand_height,), 'valve_pose.position.x': (p.x,),
                          'valve_pose.position.y': (p.y,), 'valve_pose.position.z': (p.z,),
                          'valve_pose.orientation': (o.x, o.y, o.z, o.w)}
                bad = [k for k, vs in fields.items() if not all(math.isfinite(float(v)) for v in vs)]
                if bad:
                    raise ValueError(f'not finite: {", ".join(bad)}')
                # 0 means "the default" (ResetWorld.srv); a negative value is no radius or height at all
                negative = [f'{k} {float(getattr(req, k)):g}' for k in ('valve_radius', 'stand_height')
                            if float(getattr(req, k)) < 0.0]
                if negative:
                    raise ValueError(f'negative: {", ".join(negative)} m (0 = the default)')
                base = ValveParams(**{**self._default_valve.__dict__})
                base.position = self._default_valve_xy
                if req.valve_radius > 0.0:
                    base.radius = float(req.valve_radius)
                for field_name in ('friction_torque', 'spring_stiffness', 'viscous_damping'):
                    v = float(getattr(req, field_name))
                    if v >= 0.0:
                        setattr(base, field_name, v)
                valve = valve_from_request(np.array([p.x, p.y, p.z]), np.array([o.x, o.y, o.z, o.w]),
                                           float(req.stand_height), start, base)
                valve.validate()
                valve.check_stable(self.world.dt)
            if self.world.walker.busy:
                a = self.world.walker.active
                self._publish_status(_stamp(self.world.time), a.step_id, 4, 'world reset', self.world.walker.done())
            self.world.reset(ResetOptions(robot_start=start, valve=valve, seed=int(req.seed)))
            self._reset_ns = int(round(self.world.time * 1e9))     # (sim time goes on across a reset)
            self._ramp_next_command = True
            # A fresh robot holds its initial posture until the next command arms the watchdog again.
            self.watchdog.reset()
            self._publish_watchdog()
            self._next = {k: self.world.time for k in self._next}
            res.success = True
            res.message = ('world reset: ' + (f'valve r={valve.radius:.3f} m at '
                                              f'{tuple(round(x, 3) for x in valve.position)}' if valve else 'no valve')
                           + f', robot at {start}, seed {req.seed}')
            self.get_logger().info(res.message)
        except (ValueError, ValveConfigError) as exc:
            res.success = False
            res.message = f'reset refused: {exc}'
            self.get_logger().warn(res.message)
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
