"""manipulation_node: the paper's valveTurnModule (Sec. II-C, III-A, Fig. 6) as a ROS 2 node.

Ports (names from :mod:`coman_valve_ros.names`):

* ``/coman/manipulation/switch`` (std_msgs/String ``start`` | ``stop``): start enables the module (or acknowledges
  a fault); stop halts the motion at once and holds the current pose compliantly (phase ``hold``).
* ``/coman/valve/data`` (ValveData, torso frame): accepted while the hands are not in contact with the valve.
* ``/coman/manipulation/command`` (ManipulationCommand): reach / grasp / rotate [angle] / release / disengage.
* ``/coman/manipulation/state`` (ManipulationState, latched): state, last command, accepted?, reason, angles.
* ``/coman/impedance/fault`` (std_msgs/String, latched, from impedance_planner_node): non-empty = a safety limit
  tripped (the planner already went compliant); the module enters ``fault``.

Output: ArmTargets on ``/coman/manipulation/arm_targets`` at ``control_rate`` - quintic + CLIK for
Reach/Disengage, approach + SoftHand closing for Grasp, the valve arc for Rotate, opening for Release, a fixed
compliant hold after stop/fault - and SoftHandCommand on ``/coman/hands/command``. impedance_planner_node turns
ArmTargets into joint impedance commands.

Clock: the control loop is ticked by joint_states (like a ros2_control controller by its hardware read): a tick
runs when a joint_states stamp reaches the next control instant, so ``control_rate`` is at most the robot's
joint_states rate, every tick works on a fresh measurement, and ArmTargets carry the stamp of the joint_states
they answer (the planner's staleness check compares the two on one timeline). No timer, and no dependence on
how often /clock arrives: the simulator may publish /clock more slowly than joint_states (sim_node
``clock_rate``). The node clock (sim time) stamps only the state and hand commands.
"""
from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from coman_valve_msgs.msg import ArmTargets, ManipulationCommand, ManipulationState, SoftHandCommand, ValveData

from coman_valve_ros.nodes.common import (declare_float_parameters, decode_raw, prefer_sim_time, spin_events,
                                         time_jump)
from coman_valve_ros import names
from coman_valve_ros.transport import cdr
from coman_valve_ros.core.errors import all_finite
from geometry_msgs.msg import Pose, WrenchStamped

from coman_valve_ros.manipulation.motion import (MotionConfig, MotionPlanner, MotionPlanningError, PhaseMotion,
                                                 ValveEstimate, matrix_to_quaternion, valve_estimate)
from coman_valve_ros.manipulation.state_machine import State, StateMachineError, ValveTurnStateMachine

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     history=HistoryPolicy.KEEP_LAST)
COMMANDS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
# Valve estimates: best-effort subscription matches both reliable and best-effort publishers; only the latest counts.
ESTIMATES = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST)
# Publishers of the 1 kHz streams: reliable, and deep enough never to block. A reliable KEEP_LAST writer whose
# history is full of samples some reliable reader (the recorder, a test) has not acknowledged yet blocks
# publish() in Fast DDS (up to its max_blocking_time: 160-240 ms measured with depth 1 under load, which
# stalled the control tick); depth 20 rides out a 20 ms reader stall.
STREAM_OUT = QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
# 1 kHz sensor streams (joint_states, wrenches): only the newest sample is worth acting on. Best effort, depth 1:
# a node that fell behind answers the latest state instead of working through stale ones (lockstep has one
# tick in flight at a time, so it loses nothing), and no acknowledgements are exchanged for them.
LATEST = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST)

#: a gap between joint_states longer than this [s sim] pauses a running motion instead of advancing it: 20 ticks at
#: 200 Hz, well beyond the few samples a busy node skips, and below the planner's target_timeout (0.5 s)
MOTION_PAUSE = 0.1

# name: (default, description, (min, max)); defaults mirror config/manipulation.yaml.
FLOAT_PARAMS: dict[str, tuple[float, str, tuple[float, float]]] = {
    'control_rate': (200.0, 'ArmTargets streaming rate [Hz], ticked by joint_states stamps (at most their rate)',
                     (10.0, 2000.0)),
    'default_rotate_angle': (math.pi / 2, 'Rotate angle when the command gives 0 [rad]', (-math.pi, math.pi)),
    'max_rotate_angle': (math.pi, 'bound on |angle| of one Rotate [rad]', (0.05, 2 * math.pi)),
    'reach_speed': (0.12, 'mean Cartesian hand speed of Reach/Disengage quintics [m/s]', (0.01, 1.0)),
    'reach_min_duration': (1.5, 'shortest Reach/Disengage [s]', (0.1, 30.0)),
    'pregrasp_offset': (0.08, 'pre-grasp distance of the hands from the rim along the approach [m]', (0.0, 0.3)),
    'approach_duration': (1.5, 'Grasp: approach from pre-grasp to grasp pose [s]', (0.1, 30.0)),
    'close_duration': (1.0, 'Grasp: SoftHand closing ramp [s]', (0.05, 10.0)),
    'grasp_settle': (0.5, 'Grasp: wait after closing before grasped [s]', (0.0, 10.0)),
    'grasp_closure': (1.0, 'SoftHand synergy set-point when grasping [0..1]', (0.0, 1.0)),
    'grip_force': (0.0, 'SoftHand grip force bound [N]; <= 0 = simulator default', (-1.0, 500.0)),
    'rotate_speed': (0.5, 'mean valve angular speed of Rotate [rad/s]', (0.01, 3.0)),
    'rotate_settle': (2.0, 'Rotate: hold at the arc end before rotated (Eq. (6) keeps adapting) [s]', (0.0, 10.0)),
    'open_duration': (0.8, 'Release: SoftHand opening ramp [s]', (0.05, 10.0)),
    'release_settle': (0.3, 'Release: wait after opening [s]', (0.0, 10.0)),
    'disengage_retreat': (0.12, 'Disengage: retreat from the rim along -approach [m]', (0.0, 0.5)),
    'clik_gain': (20.0, 'CLIK task-error gain [1/s]', (0.1, 500.0)),
    'arc_centering': (0.5, 'grasp points moved back by this fraction of the planned rotation (0.5 = arc '
                      'centred on 3/9 o\'clock, 0 = start there) [-]', (-1.0, 1.0)),
    'approach_closure': (0.15, 'SoftHand pre-shape during Reach and the Grasp approach [0..1]', (0.0, 0.55)),
    'reach_standoff': (0.08, 'Reach passes this far behind the pre-grasp pose first [m]', (0.0, 0.3)),
    'grasp_squeeze': (-0.008, 'approach end beyond the rim centre line along hand z [m] (< 0: stop short, '
                      'the closing fingers pull the hand on)', (-0.02, 0.02)),
    'grasp_pitch': (0.17, 'hand tilt about its y axis at the grasp (+left/-right) to centre the wrist pitch '
                    'range on the Rotate arc [rad]', (-0.5, 0.5)),
    'null_gain': (0.5, 'CLIK Chan & Dubey joint-limit gradient gain [rad^2/s]', (0.0, 50.0)),
    'approach_contact_force': (6.0, 'Grasp approach: a wrist force change along hand y/z above this = blocked '
                               '(e.g. a finger on a spoke): re-grasp further along the rim [N]', (0.5, 100.0)),
    'regrasp_shift': (math.radians(15.0), 'how far along the rim a re-grasp moves the grasp points [rad]',
                      (0.05, 1.5)),
    'max_regrasps': (2.0, 're-grasps before Grasp gives up [-]', (0.0, 10.0)),
    'spoke_clearance': (math.radians(25.0), 'grasp points keep this angle from every spoke felt so far (spoke '
                        'memory, advanced by the measured turn) [rad]', (0.0, 1.5)),
    'max_grasp_shift': (math.radians(35.0), 'largest shift of the grasp points along the rim from the nominal '
                        '(arc_centering) plan to avoid spokes [rad]', (0.0, 1.5)),
    'max_valve_radius': (0.3, 'valve data with a larger radius is rejected [m]', (0.01, 1.0)),
    'grasp_min_grip_force': (1.0, 'Grasp ends only when both SoftHands report at least this grip (synergy joint '
                             'effort, the motor current analog: 0 when the hand closed on air) [N]; otherwise '
                             're-grasp further along the rim; 0 = no check', (0.0, 500.0)),
}


class ManipulationNode(Node):
    """valveTurnModule: state machine + phase motions streaming ArmTargets (see module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('manipulation_node', **kwargs)
        prefer_sim_time(self)
        declare_float_parameters(self, FLOAT_PARAMS, read_only={'control_rate'})  # the tick period is fixed
        self.declare_parameter('adapt_grasp_to_height', True, ParameterDescriptor(
            description='grasp valves above/below the torso height lower/higher on the rim, hands turned about '
                        'the rim tangent (motion.height_grasp_variant, what walking_node plans stances for); '
                        'false = always at 9/3 o\'clock'))
        self.add_on_set_parameters_callback(self._validate_params)
        p = self._params()

        self._sm = ValveTurnStateMachine(p['default_rotate_angle'], p['max_rotate_angle'])
        self._planner = MotionPlanner(self._motion_config(p))
        self._joint_names = self._planner.arm_joint_names
        self._names_list = list(self._joint_names)
        self._q_meas: np.ndarray | None = None      # measured arm joints [rad], planner order
        self._js_names: tuple[str, ...] = ()        # joint_states name order of the cached index maps
        self._js_idx: np.ndarray | None = None
        self._js_synergy: dict[str, int] = {}
        self._hold_poses: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None   # (q, left, right)
        # The 1 kHz streams go as bytes (transport/cdr.py): joint_states decoded straight into numpy, ArmTargets
        # encoded from a template per phase; rclpy's deserializer is the fallback.
        self._js_dec = cdr.Decoder(cdr.JOINT_STATE)
        self._targets_enc: dict[str, cdr.Encoder] = {}
        self._synergy = {'left': math.nan, 'right': math.nan}
        self._grip = {'left': math.nan, 'right': math.nan}    # synergy joint effort = grip force [N]
        self._valve: ValveEstimate | None = None
        self._valve_msg = ValveData()
        self._motion: PhaseMotion | None = None
        self._motion_t0 = 0.0
        self._hold_q: np.ndarray | None = None      # compliant hold set-point [rad] after stop/fault/completion
        self._closure = (0.0, 0.0)                  # last hand set-points
        self._last = ('', False, '')                # last command, accepted, reason
        self._last_id = 0                           # its ManipulationCommand.command_id (0: a switch word)
        self._received = 0                          # commands and switch words received
        self._ignored_valve_logged = False

        self._pub_state = self.create_publisher(ManipulationState, names.MANIPULATION_STATE, LATCHED)
        self._pub_targets = self.create_publisher(ArmTargets, names.ARM_TARGETS, STREAM_OUT)
        self._pub_hands = self.create_publisher(SoftHandCommand, names.HANDS_COMMAND, COMMANDS)
        self.create_subscription(String, names.MANIPULATION_SWITCH, self._on_switch, COMMANDS)
        self.create_subscription(ManipulationCommand, names.MANIPULATION_COMMAND, self._on_command, COMMANDS)
        self.create_subscription(ValveData, names.VALVE_DATA, self._on_valve, ESTIMATES)
        self.create_subscription(JointState, names.JOINT_STATES, self._on_joint_states, LATEST, raw=True)
        self.create_subscription(String, names.IMPEDANCE_FAULT, self._on_fault, LATCHED)
        self._wrench: dict[str, np.ndarray] = {}
        self._wrench_subs: list[Any] = []           # only while a Grasp runs, see _listen_to_wrenches
        self._contact_base: np.ndarray | None = None    # hand-frame wrist forces at the approach start [N]
        self._contact_ticks = 0
        self._regrasps = 0
        self._period = 1.0 / p['control_rate']     # control period [s]
        if self._clik_gain_problem(p['clik_gain']):
            raise ValueError(f"manipulation_node: {self._clik_gain_problem(p['clik_gain'])}")
        self._t_js: float | None = None             # stamp of the latest joint_states [s]: the control time
        self._wall_js = 0.0                         # when it was received [s, monotonic]
        self._stamp_js: tuple[int, int] | None = None   # ... as (sec, nanosec)
        self._next_tick = -math.inf                 # control instant of the next tick [s]
        self._publish_state()

    # ------------------------------------------------------------------------------------ parameters
    def _params(self) -> dict[str, float]:
        p = {n: float(self.get_parameter(n).value) for n in FLOAT_PARAMS}
        p['adapt_grasp_to_height'] = float(bool(self.get_parameter('adapt_grasp_to_height').value))
        return p

    @staticmethod
    def _motion_config(p: dict[str, float]) -> MotionConfig:
        return MotionConfig(
            reach_speed=p['reach_speed'], reach_min_duration=p['reach_min_duration'],
            pregrasp_offset=p['pregrasp_offset'], approach_duration=p['approach_duration'],
            close_duration=p['close_duration'], grasp_settle=p['grasp_settle'], grasp_closure=p['grasp_closure'],
            rotate_speed=p['rotate_speed'], rotate_settle=p['rotate_settle'], open_duration=p['open_duration'],
            release_settle=p['release_settle'], disengage_retreat=p['disengage_retreat'],
            clik_gain=p['clik_gain'], arc_centering=p['arc_centering'], approach_closure=p['approach_closure'],
            reach_standoff=p['reach_standoff'], grasp_squeeze=p['grasp_squeeze'], grasp_pitch=p['grasp_pitch'],
            null_gain=p['null_gain'], approach_contact_force=p['approach_contact_force'],
            regrasp_shift=p['regrasp_shift'], max_regrasps=int(p['max_regrasps']),
            spoke_clearance=p['spoke_clearance'], max_grasp_shift=p['max_grasp_shift'],
            adapt_grasp_to_height=bool(p['adapt_grasp_to_height']))

    def _clik_gain_problem(self, gain: float) -> str:
        """'' or why ``gain`` [1/s] cannot run at this control period: the streaming CLIK corrects
        (1 - gain x period) of the task error per tick; past 1 it overshoots, past 2 the set-points chatter at
        about the joint speed limit."""
        if gain * self._period < 1.0:
            return ''
        return (f'clik_gain {gain:g} 1/s x the control period {self._period:g} s must be < 1 (below '
                f'{1.0 / self._period:g} 1/s at this control_rate)')

    def _validate_params(self, params: list[Parameter]) -> SetParametersResult:
        for prm in params:
            if prm.name in FLOAT_PARAMS:
                v = prm.value
                if not isinstance(v, (int, float)) or not math.isfinite(float(v)):
                    return SetParametersResult(successful=False, reason=f'{prm.name} must be a finite number')
                if prm.name == 'default_rotate_angle' and float(v) == 0.0:
                    return SetParametersResult(successful=False, reason='default_rotate_angle must be non-zero')
        new = {prm.name: float(prm.value) for prm in params if prm.name in FLOAT_PARAMS}
        if 'clik_gain' in new and self._clik_gain_problem(new['clik_gain']):
            return SetParametersResult(successful=False, reason=self._clik_gain_problem(new['clik_gain']))
        if 'default_rotate_angle' in new and self._sm.in_motion:
            # it would re-define the angle of the Rotate running now, and what that Rotate counts as turned
            return SetParametersResult(successful=False, reason='default_rotate_angle cannot change while a motion '
                                       f'runs ({self._sm.state.value}); set it once it is done')
        if 'default_rotate_angle' in new:
            limit = new.get('max_rotate_angle', float(self.get_parameter('max_rotate_angle').value))
            if abs(new['default_rotate_angle']) > limit:
                return SetParametersResult(successful=False, reason=f"|default_rotate_angle| exceeds "
                                                                    f"max_rotate_angle {limit:g} rad")
            # Setting it re-defines the angle a 'rotate' with angle 0 turns, as a rotate command with an angle does.
            self._sm.rotate_angle = new['default_rotate_angle']
        return SetParametersResult(successful=True)

    def _apply_runtime_params(self) -> None:
        # Motion parameters take effect at the next planned motion (never in the middle of one: called once a
        # command is accepted, when no motion runs), the CLIK gains included.
        p = self._params()
        self._planner.config = self._motion_config(p)
        self._planner.set_clik_gains(p['clik_gain'], p['null_gain'])

    # ------------------------------------------------------------------------------------ ports
    def _on_switch(self, msg: String) -> None:
        word = msg.data.strip().lower()
        self._received, self._last_id = self._received + 1, 0
        d = self._sm.switch(word)
        if d.halt:
            self._halt()
        if d.accepted and word == 'start':
            self._enter_stable_hold()
        self._report(word, d.accepted, d.reason)

    def _on_command(self, msg: ManipulationCommand) -> None:
        cmd = msg.command.strip().lower()
        self._received, self._last_id = self._received + 1, int(msg.command_id)
        self._sm.max_rotate_angle = float(self.get_parameter('max_rotate_angle').value)   # checked on this command
        angle_before = self._sm.rotate_angle
        d = self._sm.command(cmd, float(msg.angle))
        if not d.accepted:
            self._report(cmd, False, d.reason)
            return
        assert d.motion is not None
        self._apply_runtime_params()
        if self._q_meas is None:
            fail = self._sm.motion_failed(d.motion, 'no joint_states received yet: cannot plan', moved=False)
            self._sm.rotate_angle = angle_before
            self._report(cmd, False, fail.reason)
            return
        planning_started = time.monotonic()
        try:
            motion = self._planner.plan(d.motion, self._q_meas, self._current_q_d(), self._valve,
                                        self._sm.rotate_angle, self._closure)
        except MotionPlanningError as exc:
            fail = self._sm.motion_failed(d.motion, f'{cmd} could not be planned: {exc}', moved=False)
            self._sm.rotate_angle = angle_before          # a refused command re-defines nothing
            # Nothing moved: the hold in force (a grasp's squeeze) stays; only without one hold the measured pose.
            if self._hold_q is None:
                self._halt()
            else:
                self._planner.abandon(self._hold_q)
            self._report(cmd, False, fail.reason)
            return
        if motion.rotation is not None and motion.rotation != self._sm.rotate_angle:
            self.get_logger().warning(f'{cmd}: the end of a {math.degrees(self._sm.rotate_angle):.1f} deg arc is not '
                                      f'reachable from the grasp: turning {math.degrees(motion.rotation):.1f} deg')
            self._sm.rotate_angle = motion.rotation     # what this Rotate turns, and counts as turned
        self._motion = motion
        self._motion_t0 = self._now()
        self._hold_q = None
        self._listen_to_wrenches(motion.state == State.GRASPING)
        self._regrasps = 0
        self._contact_base, self._contact_ticks = None, 0
        extra = ''
        if motion.state == State.REACHING:
            spokes = ', '.join(f'{math.degrees(a):.0f}' for a in self._planner.known_spokes())
            extra = f' (grasp shift {math.degrees(self._planner.grasp_shift):+.0f} deg; spokes felt at [{spokes}] deg)'
        # (while planning ran, this callback held the executor: joint_states queued, the sim went on; the motion
        # starts at the next tick, see _on_joint_states)
        self.get_logger().info(f'{cmd}: {motion.state.value} for {motion.duration:.2f} s from '
                               f't={self._motion_t0:.3f}{extra}; planned in '
                               f'{time.monotonic() - planning_started:.3f} s')
        self._report(cmd, True, '')

    def _on_valve(self, msg: ValveData) -> None:
        valve, why = self._convert_valve(msg)
        ok, reason = self._sm.valve_data_allowed()
        if not ok:
            if not self._ignored_valve_logged:
                self.get_logger().info(reason)
                self._ignored_valve_logged = True
            return
        self._ignored_valve_logged = False
        d = self._sm.set_valve_data(valve is not None)
        if valve is None:
            self.get_logger().warning(f'valve data rejected: {why}', throttle_duration_sec=5.0)
            return
        if d.accepted:
            first = self._valve is None
            self._valve, self._valve_msg = valve, msg
            if first:
                self._publish_state()

    def _on_joint_states(self, raw: bytes) -> None:
        msg = decode_raw(self, raw, self._js_dec, JointState)
        if msg is None:
            return
        if len(msg['position']) != len(msg['name']):
            self.get_logger().error(f"joint_states dropped: {len(msg['name'])} names but {len(msg['position'])} "
                                    'positions', throttle_duration_sec=2.0)
            return
        if msg['name'] != self._js_names:       # a sender keeps one order: map the names once
            self._js_names = tuple(msg['name'])
            pos_of = {n: i for i, n in enumerate(self._js_names)}
            self._js_idx = (np.array([pos_of[n] for n in self._joint_names], dtype=np.intp)
                            if all(n in pos_of for n in self._joint_names) else None)
            self._js_synergy = {side: pos_of[jn] for side, jn in names.HAND_SYNERGY_JOINTS.items() if jn in pos_of}
        if self._js_idx is None:
            self.get_logger().error(f'joint_states dropped: an arm joint is missing (has {list(msg["name"])})',
                                    throttle_duration_sec=2.0)
            return
        positions = np.asarray(msg['position'], dtype=float)
        q = positions[self._js_idx]
        if all_finite(q):
            self._q_meas = q
        else:
            self.get_logger().error('non-finite arm joint_states: the measured arm keeps its last good value',
                                    throttle_duration_sec=2.0)
        effort = msg['effort']
        has_effort = len(effort) == len(positions)
        for side, i in self._js_synergy.items():
            self._synergy[side] = float(positions[i])
            self._grip[side] = float(effort[i]) if has_effort else math.nan
        t = msg['sec'] + msg['nanosec'] * 1e-9
        wall = time.monotonic()
        what = time_jump(self._t_js, t, self._period, wall - self._wall_js) if self._t_js is not None else ''
        if what:
            # Back: a restarted robot or a looped bag. Far ahead: wall-clock stamps, another robot, a bag played
            # over the sim. Either way the motion's clock is on another timeline (back: it would replay from its
            # start; ahead: it would jump to its end, its last set-point becoming the hold).
            self.get_logger().warn(f'joint_states time {what} (restarted robot or replayed bag?): control ticks '
                                   'rescheduled, the arms held where they are measured')
            self._next_tick = -math.inf
            self._last_progress_pub = -math.inf
            if self._motion is not None:
                motion = self._motion
                fail = self._sm.motion_failed(motion.state, f'{motion.state.value} stopped: time {what}')
                self._halt()
                self._report(self._last[0], False, fail.reason)
            elif self._hold_q is not None:
                self._halt()            # the hold of the old timeline may be far from a restarted robot
        elif self._motion is not None and t - self._t_js > MOTION_PAUSE:
            # A pause on the same timeline: nothing came for a while (this node was planning, or starved) while
            # the robot ran on. Nothing moved the set-point meanwhile (the planner held the last one), so the
            # motion resumes where it was instead of leaping ahead by the gap: its clock skips the pause. (Shorter
            # gaps are samples a busy node skipped, LATEST keeps only the newest: the motion keeps sim time.)
            self._motion_t0 += t - self._t_js - self._period
        self._t_js, self._stamp_js, self._wall_js = t, (msg['sec'], msg['nanosec']), wall
        if t + 1e-6 >= self._next_tick:
            # The next instant on the control grid; after a gap (robot paused, node late) the grid restarts at
            # this stamp instead of firing a burst of catch-up ticks.
            nxt = self._next_tick + self._period
            self._next_tick = nxt if nxt > t + 1e-6 else t + self._period
            self._tick()

    def _listen_to_wrenches(self, on: bool) -> None:
        """Subscribe to the wrist wrenches only while a Grasp runs: its approach contact check is their only
        use here, and the rest of the time they are two 1 kHz streams to take and deserialize for nothing.
        Samples from an earlier subscription are dropped (the check starts from fresh ones)."""
        if on and not self._wrench_subs:
            self._wrench.clear()
            self._wrench_subs = [self.create_subscription(WrenchStamped, names.WRIST_WRENCH[side],
                                                          lambda m, a=side: self._on_wrench(a, m),
                                                          LATEST) for side in ('left', 'right')]
        elif not on and self._wrench_subs:
            for sub in self._wrench_subs:
                self.destroy_subscription(sub)
            self._wrench_subs = []
            self._wrench.clear()

    def _on_wrench(self, arm: str, msg: WrenchStamped) -> None:
        f, m = msg.wrench.force, msg.wrench.torque
        w = np.array([f.x, f.y, f.z, m.x, m.y, m.z], dtype=float)
        if np.all(np.isfinite(w)):
            self._wrench[arm] = w

    def _approach_blocked(self) -> str:
        """During the Grasp approach: the wrist force (hand frame) changed by more than approach_contact_force
        along y or z for 3 ticks -> the reason, else ''."""
        if self._q_meas is None or len(self._wrench) < 2:
            return ''
        w = self._planner.hand_wrenches(self._q_meas, self._wrench)
        if self._contact_base is None:
            self._contact_base = w
            return ''
        self._contact_delta = w - self._contact_base
        d = np.abs(self._contact_delta)[:, 1:3]
        lim = float(self.get_parameter('approach_contact_force').value)
        if d.max() > lim:
            self._contact_ticks += 1
        else:
            self._contact_ticks = 0
        if self._contact_ticks < 3:
            return ''
        k, j = np.unravel_index(int(np.argmax(d)), d.shape)
        self._contact_arm = ('left', 'right')[k]
        return f"{d[k, j]:.1f} N along {self._contact_arm} hand {'yz'[j]} before the rim"

    def _on_fault(self, msg: String) -> None:
        if not msg.data:
            return
        d = self._sm.fault(msg.data)
        if d.accepted:
            self.get_logger().error(f'safety fault: {msg.data}; holding compliantly')
            self._halt()
            self._last_id = 0                       # not an answer to any command
            self._report('fault', False, d.reason)

    # ------------------------------------------------------------------------------------ streaming
    def _tick(self) -> None:
        if self._motion is not None:
            t = self._now() - self._motion_t0
            motion = self._motion
            try:
                sp = motion.step(t, self._q_meas)
            except MotionPlanningError as exc:
                fail = self._sm.motion_failed(motion.state, f'{motion.state.value} failed: {exc}')
                self._halt()
                self._report(self._last[0], False, fail.reason)
                return
            if motion.in_approach(t):
                blocked = self._approach_blocked()
                if blocked:
                    self._regrasp(motion, blocked)
                    return
            else:
                self._contact_base, self._contact_ticks = None, 0
            self._sm.set_rotate_progress(sp.progress)
            self._send_hands(sp.closure)
            self._publish_targets(motion.phase, sp.q_d, sp.qd_d, sp.left, sp.right, motion.take_reset_flag())
            done = motion.done(t)
            not_holding = self._grasp_not_holding() if done and motion.state == State.GRASPING else ''
            if not_holding:
                self._regrasp(motion, not_holding, felt=False)
                return
            if done:
                self.get_logger().info(f'{motion.state.value} done at t={self._now():.3f}')
                self._motion = None
                self._hold_q = sp.q_d.copy()
                self._listen_to_wrenches(False)
                try:
                    self._sm.motion_done(motion.state)
                except StateMachineError as exc:  # a stop raced the completion: nothing to do
                    self.get_logger().debug(str(exc))
                self._publish_state()
            elif motion.state == State.ROTATING:
                self._publish_state_throttled()
            return
        if self._hold_q is not None:
            # The hold set-point is constant: forward kinematics once per set-point, not per tick (the
            # hold set-point is always replaced, never modified in place).
            hp = self._hold_poses
            if hp is None or hp[0] is not self._hold_q:
                hp = self._hold_poses = (self._hold_q, *self._planner.hand_poses(self._hold_q))
            self._publish_targets(ArmTargets.PHASE_HOLD, self._hold_q, np.zeros_like(self._hold_q), hp[1], hp[2],
                                  False)

    def _grasp_not_holding(self) -> str:
        """At the end of a Grasp: '' when both SoftHands report a grip (synergy effort >= grasp_min_grip_force),
        else why not. A hand that closed on air (the rim not between the fingers) reports 0 N."""
        need = float(self.get_parameter('grasp_min_grip_force').value)
        if need <= 0.0:
            return ''
        weak = [f'{side} {self._grip[side]:.1f} N' for side in ('left', 'right')
                if not self._grip[side] >= need]          # NaN (no effort reported) counts as no grip
        return f"grip below {need:.1f} N ({', '.join(weak)}): the rim is not in the hand" if weak else ''

    def _regrasp(self, motion: PhaseMotion, blocked: str, felt: bool = True) -> None:
        """Re-grasp further along the rim: ``felt`` = the approach felt an obstacle (remembered as a spoke),
        else the closed hands hold nothing (shift against the turn)."""
        self._contact_base, self._contact_ticks = None, 0
        self._regrasps += 1
        what = 'grasp approach blocked' if felt else 'grasp not holding'
        if self._regrasps > int(self.get_parameter('max_regrasps').value):
            fail = self._sm.motion_failed(motion.state, f'{what} ({blocked}) after {self._regrasps - 1} re-grasps')
            self._halt()
            self._report('grasp', False, fail.reason)
            return
        try:
            if felt:
                arm = getattr(self, '_contact_arm', 'left')
                dw = self._contact_delta[('left', 'right').index(arm)]
                direction = self._planner.regrasp_direction(arm, dw)
                self._motion = self._planner.regrasp(self._q_meas, self._sm.rotate_angle, self._regrasps,
                                                     direction, arm, dw, closure=self._closure)
            else:
                arm, dw, direction = 'none', np.zeros(6), 0.0
                self._motion = self._planner.regrasp(self._q_meas, self._sm.rotate_angle, self._regrasps,
                                                     closure=self._closure)
        except MotionPlanningError as exc:
            fail = self._sm.motion_failed(motion.state, f'{what} ({blocked}); no reachable re-grasp: {exc}')
            self._halt()
            self._report('grasp', False, fail.reason)
            return
        self._motion_t0 = self._now()
        spokes = ', '.join(f'{math.degrees(a):.0f}' for a in self._planner.known_spokes())
        self.get_logger().warning(f'{what} ({blocked}): re-grasp {self._regrasps}, grasp shift '
                                  f'{math.degrees(self._planner.grasp_shift):+.0f} deg (obstacle side '
                                  f'{direction:+.0f}; dF_z {dw[2]:.1f} N, dM_y {dw[4]:.2f} Nm; spokes felt at '
                                  f'[{spokes}] deg)')

    def _publish_targets(self, phase: str, q_d: np.ndarray, qd_d: np.ndarray, left: np.ndarray,
                         right: np.ndarray, reset: bool) -> None:
        enc = self._targets_enc.get(phase)
        if enc is None:
            n = len(self._names_list)
            enc = self._targets_enc[phase] = cdr.Encoder(cdr.ARM_TARGETS, names.FRAME_TORSO,
                                                         {'position': n, 'velocity': n}, phase=phase,
                                                         joint_names=self._names_list)
        sec, nsec = self._stamp_js if self._stamp_js is not None else self.get_clock().now().seconds_nanoseconds()
        self._pub_targets.publish(enc.encode(sec, nsec, position=q_d, velocity=qd_d, left_hand=_pose7(left),
                                             right_hand=_pose7(right), reset_stiffness_adaptation=bool(reset)))

    def _send_hands(self, closure: tuple[float, float]) -> None:
        if closure == self._closure:
            return
        self._closure = closure
        msg = SoftHandCommand()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.left_closure, msg.right_closure = float(closure[0]), float(closure[1])
        msg.max_grip_force = float(self.get_parameter('grip_force').value)
        self._pub_hands.publish(msg)

    # ------------------------------------------------------------------------------------ helpers
    def _now(self) -> float:
        """Control time [s]: the stamp of the latest joint_states (the node clock before the first one)."""
        if self._t_js is not None:
            return self._t_js
        return self.get_clock().now().nanoseconds * 1e-9

    def _current_q_d(self) -> np.ndarray | None:
        """The joint set-point in force now (keeps the grasp squeeze across phases), else None."""
        return None if self._hold_q is None else self._hold_q.copy()

    def _halt(self) -> None:
        """Stop the motion at once; hold the measured pose compliantly (no spring pre-load)."""
        self._motion = None
        self._listen_to_wrenches(False)
        if self._q_meas is not None:
            self._hold_q = self._q_meas.copy()
        self._planner.abandon(self._hold_q)

    def _enter_stable_hold(self) -> None:
        if self._hold_q is None and self._q_meas is not None:
            self._hold_q = self._q_meas.copy()

    def _convert_valve(self, msg: ValveData) -> tuple[ValveEstimate | None, str]:
        if msg.header.frame_id not in ('', names.FRAME_TORSO):
            return None, f"frame {msg.header.frame_id!r} is not '{names.FRAME_TORSO}'"
        if not msg.confirmed:
            return None, 'estimate not confirmed yet'
        c = msg.center
        try:
            valve = valve_estimate(np.array([c.position.x, c.position.y, c.position.z]),
                                   np.array([c.orientation.x, c.orientation.y, c.orientation.z, c.orientation.w]),
                                   float(msg.radius), list(msg.spoke_angles))
        except ValueError as exc:
            return None, str(exc)
        if valve.radius > float(self.get_parameter('max_valve_radius').value):
            return None, f'radius {valve.radius:.3f} m larger than max_valve_radius'
        return valve, ''

    def _report(self, command: str, accepted: bool, reason: str) -> None:
        self._last = (command, accepted, reason)
        if accepted:
            self.get_logger().info(f'{command}: accepted -> {self._sm.state.value}')
        else:
            self.get_logger().warning(f'{command}: rejected ({reason}) in state {self._sm.state.value}')
        self._publish_state()

    _last_progress_pub = -1.0

    def _publish_state_throttled(self) -> None:
        now = self._now()
        if now - self._last_progress_pub >= 0.1:
            self._last_progress_pub = now
            self._publish_state()

    def _publish_state(self) -> None:
        msg = ManipulationState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.state = self._sm.state.value
        msg.enabled = self._sm.enabled
        msg.last_command, msg.last_command_accepted, msg.reason = self._last
        msg.last_command_id, msg.commands_received = self._last_id, self._received
        if self._sm.state == State.FAULT and not msg.reason:
            msg.reason = self._sm.fault_reason
        msg.rotate_angle = float(self._sm.rotate_angle)
        msg.angle_turned = float(self._sm.angle_turned + (self._sm.rotate_progress
                                                           if self._sm.state == State.ROTATING else 0.0))
        msg.angle_turned_measured = float(self._planner.turned_total)
        msg.rotate_progress = float(self._sm.rotate_progress)
        msg.cycles = int(self._sm.cycles)
        msg.valve_data_valid = self._valve is not None
        msg.valve = self._valve_msg
        self._pub_state.publish(msg)


def matrix_to_pose(T: np.ndarray) -> Pose:
    """geometry_msgs/Pose of a 4x4 homogeneous matrix [m]."""
    return _fill_pose(Pose(), T)


def _pose7(T: np.ndarray) -> list[float]:
    """A 4x4 homogeneous matrix [m] as geometry_msgs/Pose's 7 numbers (position, orientation x y z w)."""
    return [*T[:3, 3].tolist(), *matrix_to_quaternion(T[:3, :3])]


def _fill_pose(pose: Pose, T: np.ndarray) -> Pose:
    """Write a 4x4 homogeneous matrix [m] into ``pose`` in place (no new message objects at 1 kHz)."""
    p = pose.position
    p.x, p.y, p.z = T[:3, 3].tolist()
    o = pose.orientation
    o.x, o.y, o.z, o.w = matrix_to_quaternion(T[:3, :3])
    return pose


def main(args: list[str] | None = None) -> None:
    rclpy.init(args=args)
    node = ManipulationNode()
    try:
        spin_events(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
