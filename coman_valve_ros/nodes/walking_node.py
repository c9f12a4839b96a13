"""walking_node: the paper's flatWalk module plus "where should I stand" (approach the valve).

Interface (names from :mod:`coman_valve_ros.names`):

* subscribes ``/coman/walk/command`` (FlatWalkCommand, reliable): forward [m], lateral [m], rotate [rad] relative
  to the base now (header.frame_id '' or 'base'); executed as steps within the step/velocity limits.
  All-zero = stop (always honoured). NaN/inf, farther than ``max_distance`` or turning more than
  ``max_rotation`` = rejected with a reason (and a walk in progress is stopped: safe state). A new command
  while walking *replaces* the goal (anchored where the robot is when it arrives; the step in flight finishes).
  A walk command while an approach runs aborts the approach (the pilot takes over).
* subscribes ``/coman/base/step_status`` (BaseStepStatus), ``/coman/valve/data`` (ValveData, frame torso; only
  ``confirmed`` estimates are used), ``/coman/joint_states`` (waist joints -> torso pose in base).
* publishes ``/coman/base/step`` (BaseStep), ``/coman/walk/state`` (WalkingState, latched),
  ``/coman/walk/odometry`` (nav_msgs/Odometry: leg odometry = executed step displacements composed, frame
  ``odom_frame`` -> ``base``).
* action ``/coman/walk/approach_valve`` (ApproachValve): plan a stance from which both grasps and the whole arc
  of the requested rotation are IK-feasible (walking/placement.py + walking/ik_evaluator.py), walk there in
  legs of at most ``approach.max_leg_distance``, re-observe (fresh confirmed ValveData captured after the robot
  stopped), refine, stop within tolerance. One goal at a time (others are rejected); cancel = stop.
  The result's ``success`` needs the tolerance *and* a stance where the whole task is IK-feasible.

Pure logic lives in coman_valve_ros/walking/ (executor, step planner, placement, approach controller).
"""
from __future__ import annotations

import collections
import math
import time
from typing import Any

import numpy as np
import rclpy
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.clock import JumpThreshold
from rclpy.duration import Duration
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.task import Future
from sensor_msgs.msg import JointState

from coman_valve_msgs.action import ApproachValve
from coman_valve_msgs.msg import BaseStep, BaseStepStatus, FlatWalkCommand, ValveData, WalkingState
from coman_valve_ros import names
from coman_valve_ros.core.rotations import matrix_to_quaternion, quaternion_to_matrix
from coman_valve_ros.nodes.common import declare_float_parameters, prefer_sim_time
from coman_valve_ros.walking.approach import (ApproachConfig, ApproachController, ApproachOutput,
                                              ValveObservation)
from coman_valve_ros.walking.executor import ExecutorConfig, StepRequest, StopRequest, WalkExecutor
from coman_valve_ros.walking.placement import (PlacementConfig, PlacementProblem, StanceParams, ValveEstimate,
                                               plan_placement, stance_pose, valve_in_stance_torso)
from coman_valve_ros.walking.se2 import Pose2D
from coman_valve_ros.walking.step_planner import AUTO, STRATEGIES, StepLimits, StepPlanningError

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     history=HistoryPolicy.KEEP_LAST)
COMMANDS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
STATUS = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
# Best effort matches reliable and best-effort publishers; only the newest estimate matters.
ESTIMATES = QoSProfile(depth=2, reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST)

ODOM_FRAME = 'odom'
#: ticks this many periods apart mean this node did not run in between (a pause), not a silent base [-]
TICK_PAUSE = 5.0
#: ValveData stamped further ahead of this node's clock is refused [s] (a sim-time node sees /clock in steps of
#: 1/clock_rate; a real estimate is always older than the image it came from)
FUTURE_TOLERANCE = 0.25

# name: (default, description, (min, max)); defaults mirror config/walking.yaml.
FLOAT_PARAMS: dict[str, tuple[float, str, tuple[float, float]]] = {
    'step.max_forward': (0.08, 'largest |forward| of one step [m]', (0.005, 0.5)),
    'step.max_lateral': (0.05, 'largest |lateral| of one step [m]', (0.005, 0.3)),
    'step.max_rotate': (0.2, 'largest |rotate| of one step [rad]', (0.01, 0.8)),
    'step.max_forward_velocity': (0.1, 'mean forward speed over a step [m/s]', (0.005, 1.0)),
    'step.max_lateral_velocity': (0.0625, 'mean lateral speed over a step [m/s]', (0.005, 1.0)),
    'step.max_yaw_rate': (0.25, 'mean yaw rate over a step [rad/s]', (0.01, 2.0)),
    'step.min_duration': (0.8, 'shortest step [s]', (0.1, 10.0)),
    'goal.position_tolerance': (0.004, 'walk goal reached when the odometry is this close [m]', (0.0005, 0.1)),
    'goal.heading_tolerance': (0.005, 'walk goal heading tolerance [rad]', (0.0005, 0.2)),
    'goal.replan_position': (0.005, 'executed-step deviation that triggers a re-plan [m]', (0.0005, 0.2)),
    'goal.replan_heading': (0.005, 'executed-step heading deviation that triggers a re-plan [rad]', (0.0005, 0.5)),
    'max_distance': (5.0, 'walk commands farther than this are rejected [m]', (0.01, 50.0)),
    'max_rotation': (2 * math.pi, 'walk commands turning more than this are rejected [rad]', (0.01, 4 * math.pi)),
    'status_timeout': (2.0, 'stop when the base stays silent this long (+3 step durations) [s]', (0.1, 60.0)),
    'control_rate': (20.0, 'tick rate: timeouts, approach, odometry [Hz] (sim time)', (1.0, 200.0)),
    'approach.position_tolerance': (0.01, 'approach succeeds within this valve position error [m]',
                                    (0.001, 0.2)),
    'approach.heading_tolerance': (0.02, 'approach heading tolerance [rad]', (0.001, 0.5)),
    'approach.observe_timeout': (6.0, 'wait for a fresh confirmed ValveData at most [s]', (0.1, 120.0)),
    'approach.settle_time': (0.5, 'estimates must be captured this long after the walk stopped [s]',
                             (0.0, 10.0)),
    'approach.max_leg_distance': (0.6, 'walk at most this far between observations [m]', (0.05, 5.0)),
    'approach.replan_distance': (0.6, 're-plan the stance once when closer than this [m]', (0.0, 5.0)),
    'approach.default_rotation': (math.pi / 2, 'rotation the stance must allow when the goal gives 0 [rad]',
                                  (-2 * math.pi, 2 * math.pi)),
    'approach.default_timeout': (240.0, 'approach timeout when the goal gives 0 [s] (sim time)', (1.0, 3600.0)),
    'approach.blind_distance': (0.6, 'no fresh estimate: walk at most this far on odometry (once) [m]', (0.0, 3.0)),
    'dead_reckoning.rate': (2.0, 'after an approach finished on odometry: rate of the dead-reckoned ValveData [Hz]',
                            (0.1, 50.0)),
    'dead_reckoning.confidence_factor': (0.8, 'confidence of a dead-reckoned ValveData relative to its source [-]',
                                         (0.0, 1.0)),
    'placement.distance_min': (0.15, 'stance search: nearest base-to-valve distance [m]', (0.0, 2.0)),
    'placement.distance_max': (0.60, 'stance search: farthest base-to-valve distance [m]', (0.05, 3.0)),
    'placement.distance_step': (0.025, 'stance search: distance grid step [m]', (0.001, 0.5)),
    'placement.lateral_max': (0.06, 'stance search: largest lateral offset [m]', (0.0, 1.0)),
    'placement.lateral_step': (0.02, 'stance search: lateral grid step [m]', (0.001, 0.5)),
    'placement.heading_max': (0.2, 'stance search: largest heading offset [rad]', (0.0, 1.5)),
    'placement.heading_step': (0.05, 'stance search: heading grid step [rad]', (0.001, 1.0)),
    'placement.nominal_distance': (0.32, 'stance search: start of the coordinate search [m] (valve 0.30 m ahead of the torso)',
                                   (0.0, 3.0)),
}
INT_PARAMS: dict[str, tuple[int, str, tuple[int, int]]] = {
    'goal.max_corrections': (3, 'correction re-plans after the plan ran out [-]', (0, 20)),
    'approach.max_iterations': (10, 'valve observations used at most per approach [-]', (1, 100)),
    'ik.arc_samples': (9, 'arc poses checked by IK per candidate stance [-]', (1, 60)),
}
STRING_PARAMS: dict[str, tuple[str, str, tuple[str, ...]]] = {
    'step.strategy': (AUTO, 'step planner strategy', (AUTO, *STRATEGIES)),
    'placement.search': ('coordinate', 'stance search: coordinate | grid', ('coordinate', 'grid')),
    'ik.grasp_model': ('manipulation', 'whose hand poses the IK check uses: manipulation | core',
                       ('manipulation', 'core')),
    'odom_frame': (ODOM_FRAME, 'frame_id of the odometry', ()),
    'urdf_path': ('', 'robot URDF; empty = the simulation package model', ()),
}

# Read once at start-up (model, IK evaluator, timer); everything else applies to the next command / approach.
READ_ONLY = ('urdf_path', 'ik.arc_samples', 'ik.grasp_model', 'control_rate')


def _pose2d_matrix(pose: Pose2D) -> np.ndarray:
    """Planar pose [m, m, rad] -> 4x4 homogeneous transform."""
    c, s = math.cos(pose.theta), math.sin(pose.theta)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = [pose.x, pose.y]
    return T


def _valve_matrix(valve: ValveEstimate) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = valve.rotation
    T[:3, 3] = valve.center
    return T


#: [s wall] BaseSteps are held at most this long for the base's subscription to match (see _send_unsent_steps).
STEP_HOLD_TIMEOUT = 10.0


class WalkingNode(Node):
    """flatWalk executor + approach-the-valve action (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('walking_node', **kwargs)
        prefer_sim_time(self)
        declare_float_parameters(self, FLOAT_PARAMS, READ_ONLY)
        for name, (default, desc, (lo, hi)) in INT_PARAMS.items():
            self.declare_parameter(name, int(default), ParameterDescriptor(
                description=desc, read_only=name in READ_ONLY,
                integer_range=[IntegerRange(from_value=lo, to_value=hi, step=1)]))
        for name, (default, desc, choices) in STRING_PARAMS.items():
            self.declare_parameter(name, default, ParameterDescriptor(
                description=desc + (f' ({" | ".join(choices)})' if choices else ''), read_only=name in READ_ONLY))
        self.add_on_set_parameters_callback(self._validate_params)
        bad = self._check_all({n: self.get_parameter(n).value for n in
                               (*FLOAT_PARAMS, *INT_PARAMS, *STRING_PARAMS)})
        if bad:
            raise ValueError(f'walking_node: invalid parameters: {bad}')

        # Model: torso pose in base from the waist joints, and the IK evaluator of the placement search.
        from coman_valve_ros.core.kinematics import DualArmKinematics
        from coman_valve_ros.walking.ik_evaluator import TASK_TARGETS, IkEvaluatorConfig, IkStanceEvaluator

        urdf = str(self.get_parameter('urdf_path').value) or None
        self._kin = DualArmKinematics.from_urdf(urdf)
        self._evaluator = IkStanceEvaluator(
            self._kin, config=IkEvaluatorConfig(arc_samples=int(self.get_parameter('ik.arc_samples').value)),
            task_targets=TASK_TARGETS[str(self.get_parameter('ik.grasp_model').value)])
        self._waist: dict[str, float] = {}
        self._T_base_torso = self._torso_in_base()

        self._executor = WalkExecutor(self._executor_config())
        self._published_version = -1
        self._approach: ApproachController | None = None
        self._goal_handle: Any = None
        self._goal_future: Future | None = None
        self._last_feedback = -math.inf
        self._valve: ValveObservation | None = None
        self._valve_msg: ValveData | None = None        # last confirmed estimate received standing still
        self._valve_source: ValveObservation | None = None
        self._valve_odom = Pose2D()                     # odometry when it was received (robot standing)
        self._dead_reckoned: np.ndarray | None = None   # valve pose in odom (4x4) to republish, or None
        self._last_dead_reckoned = -math.inf
        self._own_stamps: collections.deque = collections.deque(maxlen=32)
        self._valve_warned = ''

        self._pub_step = self.create_publisher(BaseStep, names.BASE_STEP, COMMANDS)
        self._unsent_steps: list[BaseStep] = []     # held until the base's subscription is matched
        self._held_since: float | None = None       # [s monotonic] since when steps are held
        self._unanswered: tuple[int, float] | None = None   # (step id, [s monotonic] sent) while no status came
        self._no_base_warned = -math.inf
        self._pub_state = self.create_publisher(WalkingState, names.WALK_STATE, LATCHED)
        self._pub_odom = self.create_publisher(Odometry, names.WALK_ODOMETRY, COMMANDS)
        # Close up the valve is below the camera's view: after an approach that finished on odometry, the last
        # confirmed estimate is carried over by leg odometry and republished for manipulation_node.
        self._pub_valve = self.create_publisher(ValveData, names.VALVE_DATA, COMMANDS)
        self.create_subscription(FlatWalkCommand, names.WALK_COMMAND, self._on_command, COMMANDS)
        self._sub_status = self.create_subscription(BaseStepStatus, names.BASE_STEP_STATUS, self._on_status, STATUS)
        self.create_subscription(ValveData, names.VALVE_DATA, self._on_valve, ESTIMATES)
        # joint_states (200-1000 Hz) only for the waist: without QoS event handlers in the wait set, each
        # message costs this SingleThreadedExecutor about half (the EventsExecutor busy-polls the action's
        # awaiting coroutine in rclpy 7.1.6, so this node keeps rclpy.spin).
        self.create_subscription(JointState, names.JOINT_STATES, self._on_joint_states, qos_profile_sensor_data,
                                 event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))
        self._action = ActionServer(self, ApproachValve, names.WALK_APPROACH_VALVE, self._execute_approach,
                                    goal_callback=self._on_goal, cancel_callback=lambda _: CancelResponse.ACCEPT)
        self._period = 1.0 / float(self.get_parameter('control_rate').value)    # tick period [s]
        self._last_tick = math.inf      # time of the last tick [s] (none yet)
        self._timer = self.create_timer(self._period, self._tick)
        # Time going back (a restarted sim, a replayed bag): every timeout here would count from a time now in
        # the future, and the estimates are of the old timeline; handled when /clock jumps.
        self._jump_handle = self.get_clock().create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-1_000_000), on_clock_change=False),
            post_callback=lambda jump: self._time_went_back(-jump.delta.nanoseconds * 1e-9, self._now()))
        self._publish_state(force=True)

    # ---------------------------------------------------------------------------------- parameters
    @staticmethod
    def _check_all(values: dict[str, Any]) -> list[str]:
        bad = []
        for name, value in values.items():
            if name in FLOAT_PARAMS:
                lo, hi = FLOAT_PARAMS[name][2]
                if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
                    bad.append(f'{name}={value!r} outside [{lo}, {hi}]')
            elif name in INT_PARAMS:
                lo, hi = INT_PARAMS[name][2]
                if not (isinstance(value, int) and lo <= value <= hi):
                    bad.append(f'{name}={value!r} outside [{lo}, {hi}]')
            elif name in STRING_PARAMS:
                choices = STRING_PARAMS[name][2]
                if not isinstance(value, str) or (choices and value not in choices):
                    bad.append(f'{name}={value!r} not one of {choices}')
        return bad

    def _validate_params(self, params: list[Any]) -> SetParametersResult:
        values = {p.name: p.value for p in params}
        bad = self._check_all(values)
        merged = {n: self.get_parameter(n).value for n in FLOAT_PARAMS}
        merged.update({k: v for k, v in values.items() if k in FLOAT_PARAMS})
        if merged['placement.distance_max'] < merged['placement.distance_min']:
            bad.append('placement.distance_max < placement.distance_min')
        if bad:
            return SetParametersResult(successful=False, reason='; '.join(bad))
        return SetParametersResult(successful=True)

    def _f(self, name: str) -> float:
        return float(self.get_parameter(name).value)

    def _executor_config(self) -> ExecutorConfig:
        limits = StepLimits(self._f('step.max_forward'), self._f('step.max_lateral'), self._f('step.max_rotate'),
                            self._f('step.max_forward_velocity'), self._f('step.max_lateral_velocity'),
                            self._f('step.max_yaw_rate'), self._f('step.min_duration'))
        return ExecutorConfig(limits, str(self.get_parameter('step.strategy').value),
                              self._f('goal.position_tolerance'), self._f('goal.heading_tolerance'),
                              self._f('goal.replan_position'), self._f('goal.replan_heading'),
                              int(self.get_parameter('goal.max_corrections').value), self._f('status_timeout'),
                              self._f('max_distance'), self._f('max_rotation'))

    def _approach_config(self) -> ApproachConfig:
        placement = PlacementConfig(
            distance_min=self._f('placement.distance_min'), distance_max=self._f('placement.distance_max'),
            distance_step=self._f('placement.distance_step'), lateral_max=self._f('placement.lateral_max'),
            lateral_step=self._f('placement.lateral_step'), heading_max=self._f('placement.heading_max'),
            heading_step=self._f('placement.heading_step'), nominal_distance=self._f('placement.nominal_distance'),
            search=str(self.get_parameter('placement.search').value))
        return ApproachConfig(
            position_tolerance=self._f('approach.position_tolerance'),
            heading_tolerance=self._f('approach.heading_tolerance'),
            max_iterations=int(self.get_parameter('approach.max_iterations').value),
            observe_timeout=self._f('approach.observe_timeout'), settle_time=self._f('approach.settle_time'),
            max_leg_distance=self._f('approach.max_leg_distance'),
            replan_distance=self._f('approach.replan_distance'),
            default_rotation=self._f('approach.default_rotation'),
            default_timeout=self._f('approach.default_timeout'), blind_distance=self._f('approach.blind_distance'),
            placement=placement)

    # ------------------------------------------------------------------------------------ helpers
    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _torso_in_base(self) -> np.ndarray:
        self._kin.update(self._waist)
        p, R = self._kin.torso_pose_in_base()
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, p
        return T

    def _send(self, actions: list[Any]) -> None:
        stamp = self.get_clock().now().to_msg()
        for action in actions:
            msg = BaseStep()
            msg.header.stamp = stamp
            msg.header.frame_id = names.FRAME_BASE
            if isinstance(action, StopRequest):
                msg.step_id = action.step_id
                msg.stop = True
            elif isinstance(action, StepRequest):
                msg.step_id = action.step_id
                msg.forward, msg.lateral, msg.rotate = action.forward, action.lateral, action.rotate
                msg.duration = action.duration
            self._unsent_steps.append(msg)
        self._send_unsent_steps()
        self._publish_state()

    def _send_unsent_steps(self) -> None:
        """Publish the held BaseSteps once the base is matched both ways: its BaseStep subscription and its
        status publisher. A reliable volatile message published before discovery matched the two ends is lost
        without a trace; right after start-up (or with this node niced) the first step of a walk otherwise
        never reaches the base, or its statuses never come back (Monte Carlo seed 7, the 0.917 m valve: the
        sim walked step 1, this node heard nothing), and the walk ends 'stopped' on the status timeout.
        That timeout is in sim time, and a lockstep sim runs many times faster than real time while the robot
        stands: it counts only once the steps went out; the hold is bounded by STEP_HOLD_TIMEOUT wall seconds."""
        if not self._unsent_steps:
            self._held_since = None
            return
        if self._pub_step.get_subscription_count() == 0 or self._sub_status.get_publisher_count() == 0:
            now = time.monotonic()
            if self._held_since is None:
                self._held_since = now
            if now - self._held_since <= STEP_HOLD_TIMEOUT:
                self._executor.not_sent_yet(self._now())
                self._warn_no_base()
                return
            self.get_logger().error(f'the base was not matched within {STEP_HOLD_TIMEOUT:g} s (no subscriber to '
                                    f'{names.BASE_STEP} or no publisher of {names.BASE_STEP_STATUS}): the held '
                                    'BaseSteps are dropped and the walk stops on its status timeout')
            self._unsent_steps.clear()
            self._held_since = None
            return
        for msg in self._unsent_steps:
            self._pub_step.publish(msg)
        self._unsent_steps.clear()
        self._held_since = None

    def _await_first_status(self) -> None:
        """Sent, but no status of it yet: the status timeout counts from the first one, for at most
        STEP_HOLD_TIMEOUT wall seconds. Matched both ways by this node's graph view is not matched both ways by
        the base's: right after start-up (discovery takes seconds on a loaded machine) the base's first
        statuses can go to nobody while a lockstep sim runs the status timeout out in sim time (Monte Carlo seed
        7, trial 5: 'no status for step 1 within 4.4 s', 4.4 s of wall time into the mission)."""
        step_id = self._executor.unanswered_step()
        if step_id is None or self._unsent_steps:
            self._unanswered = None
            return
        wall = time.monotonic()
        if self._unanswered is None or self._unanswered[0] != step_id:
            self._unanswered = (step_id, wall)
        if wall - self._unanswered[1] <= STEP_HOLD_TIMEOUT:
            self._executor.not_sent_yet(self._now())

    def _warn_no_base(self) -> None:
        now = time.monotonic()
        if now - self._no_base_warned > 2.0:
            self._no_base_warned = now
            self.get_logger().warning(f'the base is not matched yet ({names.BASE_STEP} subscribers: '
                                      f'{self._pub_step.get_subscription_count()}, {names.BASE_STEP_STATUS} '
                                      f'publishers: {self._sub_status.get_publisher_count()}): '
                                      f'{len(self._unsent_steps)} BaseStep(s) held until it is')

    def _publish_state(self, force: bool = False) -> None:
        ex = self._executor
        if not force and ex.version == self._published_version:
            return
        self._published_version = ex.version
        msg = WalkingState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = names.FRAME_BASE
        msg.state = ex.state
        msg.reason = ex.reason
        g = ex.goal_command
        msg.goal.header.frame_id = names.FRAME_BASE
        msg.goal.forward, msg.goal.lateral, msg.goal.rotate = (float(v) if math.isfinite(v) else 0.0
                                                               for v in (g.x, g.y, g.theta))
        msg.steps_taken = ex.steps_taken
        msg.steps_planned = ex.steps_planned
        rem = ex.remaining()
        msg.remaining_forward, msg.remaining_lateral, msg.remaining_rotate = rem.x, rem.y, rem.theta
        self._pub_state.publish(msg)

    def _publish_odometry(self) -> None:
        pose = self._executor.estimate()
        msg = Odometry()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = str(self.get_parameter('odom_frame').value)
        msg.child_frame_id = names.FRAME_BASE
        msg.pose.pose.position.x, msg.pose.pose.position.y = pose.x, pose.y
        msg.pose.pose.orientation.z = math.sin(pose.theta / 2.0)
        msg.pose.pose.orientation.w = math.cos(pose.theta / 2.0)
        self._pub_odom.publish(msg)

    # ------------------------------------------------------------------------------------- inputs
    def _on_command(self, msg: FlatWalkCommand) -> None:
        now = self._now()
        frame = msg.header.frame_id
        if self._approach is not None and self._approach.active:
            self._finish_approach(self._approach.cancel('aborted: overridden by a walk command'))
        if frame not in ('', names.FRAME_BASE):
            # (one rejection with this reason; it used to go out first as 'a NaN component')
            actions = self._executor.reject(f"unsupported frame_id '{frame}' (use '' or 'base')", now)
            self.get_logger().warn(f'walk command rejected: {self._executor.reason}')
            self._send(actions)
            return
        self._executor.config = self._executor_config()
        try:
            actions = self._executor.command(msg.forward, msg.lateral, msg.rotate, now)
        except StepPlanningError as err:
            actions = self._executor.stop(f'cannot plan: {err}', now)
            self.get_logger().warning(f'walk command stopped: {self._executor.reason}')
        if self._executor.state == 'rejected':
            self.get_logger().warn(f'walk command rejected: {self._executor.reason}')
        self._send(actions)

    def _on_status(self, msg: BaseStepStatus) -> None:
        done = Pose2D(msg.forward_done, msg.lateral_done, msg.rotate_done)
        if not done.is_finite():
            self.get_logger().warning(f'BaseStepStatus of step {msg.step_id} with a non-finite displacement: the '
                                      'odometry keeps the last report', throttle_duration_sec=5.0)
        state_before = self._executor.state
        try:
            actions = self._executor.on_status(msg.step_id, msg.status, done, msg.reason, self._now())
        except StepPlanningError as err:
            actions = self._executor.stop(f'cannot plan: {err}', self._now())
        self._send(actions)
        if self._executor.state == 'stopped' and state_before == 'walking':   # rejected, aborted, implausible
            self.get_logger().warn(f'walk stopped: {self._executor.reason}')

    def _on_joint_states(self, msg: JointState) -> None:
        changed = False
        for name, pos in zip(msg.name, msg.position):
            if name not in names.WAIST_JOINTS:
                continue
            if not math.isfinite(pos):
                self.get_logger().warning(f'non-finite {name} in joint_states: the torso pose keeps its last good '
                                          'value', throttle_duration_sec=5.0)
            elif self._waist.get(name) != pos:
                self._waist[name] = float(pos)
                changed = True
        if changed:
            self._T_base_torso = self._torso_in_base()

    def _on_valve(self, msg: ValveData) -> None:
        if not msg.confirmed:
            return
        if msg.detections == 0 and (msg.header.stamp.sec, msg.header.stamp.nanosec) in self._own_stamps:
            return   # our own dead-reckoned estimate, not a new observation
        why = ''
        if msg.header.frame_id != names.FRAME_TORSO:
            why = f"ValveData frame '{msg.header.frame_id}' is not '{names.FRAME_TORSO}'"
        else:
            try:
                p, o = msg.center.position, msg.center.orientation
                center = np.array([p.x, p.y, p.z], dtype=float)
                R = quaternion_to_matrix(o.x, o.y, o.z, o.w)
                if not (np.all(np.isfinite(center)) and math.isfinite(msg.radius) and msg.radius > 0.0):
                    raise ValueError('non-finite centre or radius <= 0')
                # carried into the dead-reckoned estimate this node republishes: never pass a NaN on
                if not (math.isfinite(msg.confidence) and math.isfinite(msg.fit_residual)
                        and all(math.isfinite(a) for a in msg.spoke_angles)):
                    raise ValueError('non-finite confidence, fit_residual or spoke_angles')
            except ValueError as err:
                why = f'bad ValveData: {err}'
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        if not why and stamp > self._now() + FUTURE_TOLERANCE:
            # an estimate from the future (another clock, a replayed bag ahead of the sim) would count as fresh
            # in every observation phase of an approach
            why = (f'ValveData stamped {stamp - self._now():.3f} s ahead of this node\'s clock '
                   '(another clock, or a bag replayed over a running sim?)')
        if why:
            if why != self._valve_warned:
                self.get_logger().warn(why + ' (ignored)')
                self._valve_warned = why
            return
        self._valve = ValveObservation(stamp, ValveEstimate(center, R, float(msg.radius)),
                                       self._T_base_torso.copy())
        if self._executor.state != 'walking':
            # Source of a later dead-reckoned estimate: only one captured standing still, where the
            # odometry at reception is the odometry at capture.
            self._valve_msg = msg
            self._valve_source = self._valve
            self._valve_odom = self._executor.estimate()
            self._dead_reckoned = None   # a fresh perception estimate supersedes the carried-over one

    # ----------------------------------------------------------------------------------- approach
    def _on_goal(self, goal: ApproachValve.Goal) -> GoalResponse:
        if self._approach is not None and self._approach.active:
            self.get_logger().warn('approach_valve goal rejected: an approach is already running')
            return GoalResponse.REJECT
        if not (math.isfinite(goal.rotation_angle) and math.isfinite(goal.timeout) and goal.timeout >= 0.0):
            self.get_logger().warn(f'approach_valve goal rejected: rotation_angle={goal.rotation_angle}, '
                                   f'timeout={goal.timeout}')
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    async def _execute_approach(self, goal_handle: Any) -> ApproachValve.Result:
        config = self._approach_config()
        evaluator = self._evaluator
        def still_feasible(problem: PlacementProblem, params: StanceParams) -> bool:
            valve = valve_in_stance_torso(problem, stance_pose(problem, params))
            return evaluator.evaluate(valve, problem.rotation_angle).feasible

        controller = ApproachController(lambda problem: plan_placement(problem, evaluator, config.placement),
                                        config, still_feasible)
        controller.start(self._now(), goal_handle.request.rotation_angle, goal_handle.request.timeout)
        # A walk in progress (pilot) is replaced by the approach's own goals.
        self._send(self._executor.stop('approach_valve started', self._now())
                   if self._executor.state == 'walking' else [])
        self._approach = controller
        self._goal_handle = goal_handle
        self._goal_future = Future()
        self._last_feedback = -math.inf
        self.get_logger().info(f'approach_valve: rotation {math.degrees(controller.rotation):.1f} deg')
        await self._goal_future
        result = ApproachValve.Result()
        result.success = controller.success
        result.message = controller.message
        if controller.last_error is not None:
            result.stance_error_position = controller.last_error.position
            result.stance_error_heading = controller.last_error.heading
        result.steps_taken = controller.steps_taken
        result.iterations = controller.iterations
        if goal_handle.is_cancel_requested and not controller.success:
            goal_handle.canceled()
        elif controller.success:
            goal_handle.succeed()
        else:
            goal_handle.abort()
        # Two call sites: rclpy's logger refuses a call site whose severity changes between calls.
        if controller.success:
            self.get_logger().info(f'approach_valve: {controller.message}')
        else:
            self.get_logger().warn(f'approach_valve: {controller.message}')
        self._goal_handle = None
        return result

    def _finish_approach(self, out: ApproachOutput) -> None:
        if out.stop:
            self._send(self._executor.stop('approach ended', self._now()))
        controller = self._approach
        source = self._valve_source
        if (controller is not None and controller.success and 'on odometry' in controller.message
                and source is not None):
            self._dead_reckoned = _pose2d_matrix(self._valve_odom) @ source.T_base_torso @ _valve_matrix(
                source.valve_torso)
            self._last_dead_reckoned = -math.inf
            self.get_logger().info('approach_valve: the valve is out of the camera view here; republishing the '
                                   'last confirmed estimate carried over by odometry (ValveData detections 0)')
        if self._goal_future is not None and not self._goal_future.done():
            self._goal_future.set_result(True)

    def _step_approach(self, now: float) -> None:
        controller = self._approach
        if controller is None or not controller.active or self._goal_handle is None:
            return
        if self._goal_handle.is_cancel_requested:
            self._finish_approach(controller.cancel('canceled'))
            return
        ex = self._executor
        plan_before = controller.plan
        try:
            out = controller.update(now, self._valve, ex.state, ex.reason, ex.steps_taken, ex.estimate())
        except Exception as exc:  # noqa: BLE001 - the stance search / IK raising must end the goal, not the node
            self.get_logger().error(f'approach_valve failed: {type(exc).__name__}: {exc}')
            self._finish_approach(controller.cancel(f'aborted: planning failed: {type(exc).__name__}: {exc}'))
            return
        if controller.plan is not None and controller.plan is not plan_before:
            plan = controller.plan
            self.get_logger().info(
                f'approach_valve: stance d={plan.params.distance:.3f} m, s={plan.params.lateral:.3f} m, '
                f'psi={math.degrees(plan.params.heading):.1f} deg, task feasible={plan.feasible} '
                f'(arc {plan.evaluation.arc_fraction * 100:.0f} %), {plan.evaluated} candidates in '
                f'{plan.elapsed:.2f} s')
        if out.walk_goal is not None:
            g = out.walk_goal
            self._executor.config = self._executor_config()
            self._send(self._executor.command(g.x, g.y, g.theta, now))
        if controller.success and controller.plan is not None and not controller.plan.feasible:
            controller.success = False
            controller.message += (f'; but the task is not fully IK-feasible from this stance (arc '
                                   f'{controller.plan.evaluation.arc_fraction * 100:.0f} % of '
                                   f'{math.degrees(controller.rotation):.0f} deg: '
                                   f'{controller.plan.evaluation.reason})')
        if out.finished:
            self._finish_approach(out)
            return
        if now - self._last_feedback >= 0.5:
            self._last_feedback = now
            fb = ApproachValve.Feedback()
            fb.phase = controller.phase
            to = controller.to_stance(ex.estimate())
            if to is not None:
                fb.distance_to_stance = to.distance
                fb.heading_to_stance = to.theta
            fb.steps_taken = controller.steps_taken + (ex.steps_taken if ex.state == 'walking' else 0)
            self._goal_handle.publish_feedback(fb)

    # ----------------------------------------------------------------------------------------- tick
    def _tick(self) -> None:
        self._send_unsent_steps()
        self._await_first_status()
        now = self._now()
        # Ticks far apart: this node did not run meanwhile (its callbacks were held, e.g. by the approach's
        # stance search, seconds on a busy machine), not the base falling silent.
        gap = now - self._last_tick
        if self._period * TICK_PAUSE < gap:
            self._executor.paused(gap - self._period, now)
        self._last_tick = now
        self._send(self._executor.tick(now))
        self._step_approach(now)
        self._publish_odometry()
        self._publish_dead_reckoned(now)

    def _time_went_back(self, by: float, now: float) -> None:
        """The clock jumped back (a restarted sim, a replayed bag): every timeout counts from a time that is now
        in the future, and the valve estimates belong to the old timeline. Stop, end an approach, forget them."""
        reason = f'time went back {by:.3f} s (restarted sim or replayed bag?)'
        self.get_logger().warning(f'{reason}: walking stopped, valve estimates dropped')
        if self._approach is not None and self._approach.active:
            self._finish_approach(self._approach.cancel(f'aborted: {reason}'))
        if self._executor.state == 'walking':
            self._send(self._executor.stop(reason, now))
        self._valve = self._valve_source = self._dead_reckoned = None
        self._last_dead_reckoned = -math.inf

    def _publish_dead_reckoned(self, now: float) -> None:
        """Republish the last confirmed valve estimate carried over by odometry (see _finish_approach).

        The estimate is a perception measurement taken farther away, expressed in the current torso frame
        through the leg odometry; ``detections`` = 0 marks it as not a fresh detection. It stops as soon as the
        robot walks again or perception confirms the valve itself.
        """
        if self._dead_reckoned is None or self._valve_msg is None:
            return
        if self._executor.state == 'walking':
            self._dead_reckoned = None
            return
        if now - self._last_dead_reckoned < 1.0 / self._f('dead_reckoning.rate'):
            return
        self._last_dead_reckoned = now
        T_odom_torso = _pose2d_matrix(self._executor.estimate()) @ self._T_base_torso
        T = np.linalg.solve(T_odom_torso, self._dead_reckoned)
        msg = ValveData()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = names.FRAME_TORSO
        msg.center.position.x, msg.center.position.y, msg.center.position.z = (float(v) for v in T[:3, 3])
        qx, qy, qz, qw = matrix_to_quaternion(T[:3, :3])
        msg.center.orientation.x, msg.center.orientation.y = qx, qy
        msg.center.orientation.z, msg.center.orientation.w = qz, qw
        src = self._valve_msg
        msg.radius = src.radius
        msg.confidence = src.confidence * self._f('dead_reckoning.confidence_factor')
        msg.confirmed = True
        msg.inlier_count = src.inlier_count
        msg.fit_residual = src.fit_residual
        msg.spoke_angles = src.spoke_angles      # about the carried frame's own z from its x: unchanged
        msg.detections = 0
        self._own_stamps.append((msg.header.stamp.sec, msg.header.stamp.nanosec))
        self._pub_valve.publish(msg)
        if self._executor.state == 'walking':
            self._executor.version += 1  # remaining_* changes as the base moves
        self._publish_state()

    def destroy_node(self) -> None:
        self._action.destroy()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    rclpy.init(args=args)
    node = WalkingNode()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
