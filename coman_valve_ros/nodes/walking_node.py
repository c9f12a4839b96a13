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
  The result's ``success`` needs the tolerance *and* a stance where the whole task is IK-feasible; its
  ``outcome`` says why it ended (ApproachOutcome).

Pure logic lives in coman_valve_ros/walking/ (executor, step planner, placement, approach, dead reckoning,
parameters, ValveData checks); the hand-over of steps to the base (held until it is matched) is here.
"""
from __future__ import annotations

import collections
import math
import time
from typing import Any

from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.clock import JumpThreshold
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import JointState
from tf2_msgs.msg import TFMessage

from coman_valve_msgs.action import ApproachValve
from coman_valve_msgs.msg import BaseStep, BaseStepStatus, FlatWalkCommand, ValveData, WalkingState
from coman_valve_ros import names
from coman_valve_ros.interfaces import ApproachOutcome, WalkingStateName
from coman_valve_ros.nodes.common import (LatestMessage, declare_specs, decode_raw, prefer_sim_time, run_node,
                                          spec_values)
from coman_valve_ros.nodes.frames import valve_estimate_tf
from coman_valve_ros.nodes.qos import COMMANDS, ESTIMATES, LATCHED, LATEST, STATUS, TF_STREAM, with_depth
from coman_valve_ros.transport import cdr
from coman_valve_ros.walking.approach import (ApproachController, ApproachOutput, ValveObservation,
                                              approach_controller)
from coman_valve_ros.walking.dead_reckoning import ValveDeadReckoning
from coman_valve_ros.walking.executor import WalkExecutor
from coman_valve_ros.walking.handover import Handover, StepHandover
from coman_valve_ros.walking.ik_evaluator import TASK_TARGETS, IkEvaluatorConfig, IkStanceEvaluator
from coman_valve_ros.walking.parameters import PARAMETERS, approach_config, executor_config, parameter_problems
from coman_valve_ros.walking.messages import (fill_approach_feedback, fill_approach_result, fill_base_step,
                                              fill_odometry, fill_walking_state)
from coman_valve_ros.walking.se2 import Pose2D
from coman_valve_ros.walking.step_planner import StepPlanningError
from coman_valve_ros.walking.torso import TorsoInBase
from coman_valve_ros.walking.valve_data import fill_dead_reckoned, valve_data_problem, valve_observation

__all__ = ['LATCHED', 'PARAMETERS', 'STEP_HOLD_TIMEOUT', 'WalkingNode', 'main']

#: ticks this many periods apart mean this node did not run in between (a pause), not a silent base [-]
TICK_PAUSE = 5.0
#: [s wall] BaseSteps (and the first status of one) are waited for at most this long (walking/handover.py)
STEP_HOLD_TIMEOUT = 10.0
WALKING = WalkingStateName.WALKING


class WalkingNode(Node):
    """flatWalk executor + approach-the-valve action (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('walking_node', **kwargs)
        prefer_sim_time(self)
        values = declare_specs(self, PARAMETERS)
        self.add_on_set_parameters_callback(self._validate_params)

        # Model: torso pose in base from the waist joints, and the IK evaluator of the placement search.
        from coman_valve_ros.core.kinematics import DualArmKinematics

        self._kin = DualArmKinematics.from_urdf(str(values['urdf_path']) or None)
        self._evaluator = IkStanceEvaluator(self._kin, config=IkEvaluatorConfig(arc_samples=values['ik.arc_samples']),
                                            task_targets=TASK_TARGETS[values['ik.grasp_model']])
        self._torso = TorsoInBase(self._kin)
        self._js_decoder = cdr.Decoder(cdr.JOINT_STATE)

        self._executor = WalkExecutor(executor_config(values))
        self._published_version = -1
        self._approach: ApproachController | None = None
        self._goal_handle: Any = None
        self._goal_future: Future | None = None
        self._last_feedback = -math.inf
        self._valve: ValveObservation | None = None     # the latest confirmed estimate
        self._dead_reckoning = ValveDeadReckoning()
        self._own_stamps: collections.deque = collections.deque(maxlen=32)
        self._valve_warned = ''

        self._pub_state = self.create_publisher(WalkingState, names.WALK_STATE, LATCHED)
        self._pub_odom = self.create_publisher(Odometry, names.WALK_ODOMETRY, COMMANDS)
        # Close up the valve is below the camera's view: after an approach that finished on odometry, the last
        # confirmed estimate is carried over by leg odometry and republished for manipulation_node.
        self._pub_valve = self.create_publisher(ValveData, names.VALVE_DATA, COMMANDS)
        self._pub_tf = self.create_publisher(TFMessage, names.TF, TF_STREAM)    # ... and its torso -> valve_estimate
        self.create_subscription(FlatWalkCommand, names.WALK_COMMAND, self._on_command, COMMANDS)
        self._pub_step = self.create_publisher(BaseStep, names.BASE_STEP, COMMANDS)
        self._handover = StepHandover()             # steps held until the base is matched
        self._no_base_warned = -math.inf
        self._sub_status = self.create_subscription(BaseStepStatus, names.BASE_STEP_STATUS, self._on_status, STATUS)
        self.create_subscription(ValveData, names.VALVE_DATA, self._on_valve, with_depth(ESTIMATES, 2))
        # joint_states (200-1000 Hz) only for the waist, read when a valve estimate or a tick needs the torso pose
        self._joint_states = LatestMessage(self, JointState, names.JOINT_STATES, LATEST, raw=True)
        self._action = ActionServer(self, ApproachValve, names.WALK_APPROACH_VALVE, self._execute_approach,
                                    goal_callback=self._on_goal, cancel_callback=lambda _: CancelResponse.ACCEPT)
        self._period = 1.0 / float(values['control_rate'])    # tick period [s]
        self._last_tick = math.inf      # time of the last tick [s] (none yet)
        self._timer = self.create_timer(self._period, self._tick)
        # Time going back (a restarted sim, a replayed bag): every timeout here would count from a time now in
        # the future, and the estimates are of the old timeline; handled when /clock jumps.
        self._jump_handle = self.get_clock().create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-1_000_000), on_clock_change=False),
            post_callback=lambda jump: self._time_went_back(-jump.delta.nanoseconds * 1e-9, self._now()))
        self._publish_state(force=True)

    # ---------------------------------------------------------------------------------- parameters
    def _validate_params(self, params: list[Any]) -> SetParametersResult:
        """rclpy checks type, range and read-only; here the choices and the cross-parameter rules."""
        values = spec_values(self, PARAMETERS)
        bad = parameter_problems(values, {p.name: p.value for p in params})
        if bad:
            return SetParametersResult(successful=False, reason='; '.join(bad))
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------------------------ helpers
    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _send(self, actions: list[Any]) -> None:
        stamp = self.get_clock().now().to_msg()
        for action in actions:
            self._handover.add(fill_base_step(BaseStep(), action, stamp))
        self._send_unsent_steps()
        self._publish_state()

    def _send_unsent_steps(self) -> None:
        """Publish the held BaseSteps once the base is matched both ways (walking/handover.py)."""
        matched = (bool(self._handover.unsent) and self._pub_step.get_subscription_count() > 0
                   and self._sub_status.get_publisher_count() > 0)     # (the graph is asked only with steps held)
        verdict, steps = self._handover.flush(matched, time.monotonic(), STEP_HOLD_TIMEOUT)
        if verdict == Handover.HELD:
            self._executor.not_sent_yet(self._now())
            self._warn_no_base()
        elif verdict == Handover.DROPPED:
            self.get_logger().error(f'the base was not matched within {STEP_HOLD_TIMEOUT:g} s (no subscriber to '
                                    f'{names.BASE_STEP} or no publisher of {names.BASE_STEP_STATUS}): the held '
                                    'BaseSteps are dropped and the walk stops on its status timeout')
        for msg in steps:
            self._pub_step.publish(msg)

    def _warn_no_base(self) -> None:
        now = time.monotonic()
        if now - self._no_base_warned > 2.0:
            self._no_base_warned = now
            self.get_logger().warning(f'the base is not matched yet ({names.BASE_STEP} subscribers: '
                                      f'{self._pub_step.get_subscription_count()}, {names.BASE_STEP_STATUS} '
                                      f'publishers: {self._sub_status.get_publisher_count()}): '
                                      f'{len(self._handover.unsent)} BaseStep(s) held until it is')

    def _publish_state(self, force: bool = False) -> None:
        if not force and self._executor.version == self._published_version:
            return
        self._published_version = self._executor.version
        msg = WalkingState()
        msg.header.stamp = self.get_clock().now().to_msg()
        self._pub_state.publish(fill_walking_state(msg, self._executor))

    def _publish_odometry(self) -> None:
        msg = Odometry()
        msg.header.stamp = self.get_clock().now().to_msg()
        frame = str(self.get_parameter('odom_frame').value)
        self._pub_odom.publish(fill_odometry(msg, self._executor.estimate(), frame))

    # ------------------------------------------------------------------------------------- inputs
    def _on_command(self, msg: FlatWalkCommand) -> None:
        now = self._now()
        frame = msg.header.frame_id
        if self._approach is not None and self._approach.active:
            self._finish_approach(self._approach.cancel('aborted: overridden by a walk command'))
        if frame not in ('', names.FRAME_BASE):
            actions = self._executor.reject(f"unsupported frame_id '{frame}' (use '' or 'base')", now)
            self.get_logger().warn(f'walk command rejected: {self._executor.reason}')
            self._send(actions)
            return
        self._executor.config = executor_config(spec_values(self, PARAMETERS))
        try:
            actions = self._executor.command(msg.forward, msg.lateral, msg.rotate, now)
        except StepPlanningError as err:
            actions = self._executor.stop(f'cannot plan: {err}', now)
            self.get_logger().warning(f'walk command stopped: {self._executor.reason}')
        if self._executor.state == WalkingStateName.REJECTED:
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
        if self._executor.state == WalkingStateName.STOPPED and state_before == WALKING:  # rejected, aborted, ...
            self.get_logger().warn(f'walk stopped: {self._executor.reason}')

    def _torso_pose(self) -> Any:
        """The torso in base (4, 4) from the newest joint_states (the last good waist angles if none is new)."""
        raw = self._joint_states.take()
        msg = decode_raw(self, raw, self._js_decoder, JointState) if raw is not None else None
        for name in self._torso.update(msg['name'], msg['position']) if msg is not None else ():
            self.get_logger().warning(f'non-finite {name} in joint_states: the torso pose keeps its last good '
                                      'value', throttle_duration_sec=5.0)
        return self._torso.matrix()

    def _on_valve(self, msg: ValveData) -> None:
        if not msg.confirmed:
            return
        if msg.detections == 0 and (msg.header.stamp.sec, msg.header.stamp.nanosec) in self._own_stamps:
            return   # our own dead-reckoned estimate, not a new observation
        why = valve_data_problem(msg, self._now())
        if why:
            if why != self._valve_warned:
                self.get_logger().warn(why + ' (ignored)')
                self._valve_warned = why
            return
        self._valve = valve_observation(msg, self._torso_pose())
        if self._executor.state != WALKING:
            # Source of a later dead-reckoned estimate: only one captured standing still, where the
            # odometry at reception is the odometry at capture.
            self._dead_reckoning.observed_standing(self._valve, self._executor.estimate(), msg)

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
        controller = approach_controller(self._evaluator, approach_config(spec_values(self, PARAMETERS)))
        try:
            controller.start(self._now(), goal_handle.request.rotation_angle, goal_handle.request.timeout)
        except ValueError:     # the goal callback refuses these first: a goal here is always valid
            return self._end_goal(goal_handle, controller)
        # A walk in progress (pilot) is replaced by the approach's own goals.
        self._send(self._executor.stop('approach_valve started', self._now())
                   if self._executor.state == WALKING else [])
        self._approach = controller
        self._goal_handle = goal_handle
        self._goal_future = Future()
        self._last_feedback = -math.inf
        self.get_logger().info(f'approach_valve: rotation {math.degrees(controller.rotation):.1f} deg')
        await self._goal_future
        return self._end_goal(goal_handle, controller)

    def _end_goal(self, goal_handle: Any, controller: ApproachController) -> ApproachValve.Result:
        result = fill_approach_result(ApproachValve.Result(), controller)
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
        if (controller is not None and controller.outcome == ApproachOutcome.SUCCEEDED_ON_ODOMETRY
                and self._dead_reckoning.start()):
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
            self._finish_approach(controller.cancel(f'aborted: planning failed: {type(exc).__name__}: {exc}',
                                                    ApproachOutcome.WALK_FAILED))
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
            self._executor.config = executor_config(spec_values(self, PARAMETERS))
            self._send(self._executor.command(g.x, g.y, g.theta, now))
        if out.finished:
            self._finish_approach(out)
            return
        if now - self._last_feedback >= 0.5:
            self._last_feedback = now
            self._goal_handle.publish_feedback(fill_approach_feedback(ApproachValve.Feedback(), controller, ex))

    # ----------------------------------------------------------------------------------------- tick
    def _tick(self) -> None:
        self._send_unsent_steps()
        if self._handover.awaiting_first_status(self._executor.unanswered_step(), time.monotonic(),
                                                STEP_HOLD_TIMEOUT):
            self._executor.not_sent_yet(self._now())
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
        if self._executor.state == WALKING:
            self._send(self._executor.stop(reason, now))
        self._valve = None
        self._dead_reckoning.forget()

    def _publish_dead_reckoned(self, now: float) -> None:
        """Republish the last confirmed valve estimate carried over by odometry (walking/dead_reckoning.py):
        ``detections`` = 0 marks it as not a fresh detection."""
        dead = self._dead_reckoning
        if not dead.carrying:
            return
        rate = float(self.get_parameter('dead_reckoning.rate').value)
        T = dead.due(now, self._executor.state == WALKING, rate, self._executor.estimate(), self._torso_pose)
        if T is None:
            return
        msg = ValveData()
        msg.header.stamp = self.get_clock().now().to_msg()
        fill_dead_reckoned(msg, T, dead.source.message,
                           float(self.get_parameter('dead_reckoning.confidence_factor').value))
        self._own_stamps.append((msg.header.stamp.sec, msg.header.stamp.nanosec))
        self._pub_valve.publish(msg)
        self._pub_tf.publish(valve_estimate_tf(msg))
        self._publish_state()

    def destroy_node(self) -> None:
        self._action.destroy()
        self._joint_states.destroy()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    run_node(WalkingNode, args)
