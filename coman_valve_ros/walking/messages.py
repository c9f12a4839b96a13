"""walking_node's outgoing messages filled from the pure objects (no rclpy, no message import: the node passes
the message instances): BaseStep, WalkingState, Odometry, and the ApproachValve result and feedback."""
from __future__ import annotations

import math
from typing import Any

from coman_valve_ros import names
from coman_valve_ros.interfaces import ApproachOutcome, WalkingStateName
from coman_valve_ros.walking.approach import ApproachController
from coman_valve_ros.walking.executor import Action, StepRequest, StopRequest, WalkExecutor
from coman_valve_ros.walking.se2 import Pose2D


def fill_base_step(msg: Any, action: Action, stamp: Any) -> Any:
    """A BaseStep of a step or stop ``action``, stamped ``stamp`` (builtin_interfaces/Time), in the base frame."""
    msg.header.stamp = stamp
    msg.header.frame_id = names.FRAME_BASE
    if isinstance(action, StopRequest):
        msg.step_id = action.step_id
        msg.stop = True
    elif isinstance(action, StepRequest):
        msg.step_id = action.step_id
        msg.forward, msg.lateral, msg.rotate = action.forward, action.lateral, action.rotate
        msg.duration = action.duration
    return msg


def fill_walking_state(msg: Any, executor: WalkExecutor) -> Any:
    """A WalkingState of ``executor`` (its header stamp is the caller's); a non-finite goal goes out as 0."""
    msg.header.frame_id = names.FRAME_BASE
    msg.state = executor.state
    msg.reason = executor.reason
    goal = executor.goal_command
    msg.goal.header.frame_id = names.FRAME_BASE
    msg.goal.forward, msg.goal.lateral, msg.goal.rotate = (float(v) if math.isfinite(v) else 0.0
                                                           for v in (goal.x, goal.y, goal.theta))
    msg.steps_taken = executor.steps_taken
    msg.steps_planned = executor.steps_planned
    rem = executor.remaining()
    msg.remaining_forward, msg.remaining_lateral, msg.remaining_rotate = rem.x, rem.y, rem.theta
    return msg


def fill_odometry(msg: Any, pose: Pose2D, frame_id: str) -> Any:
    """A nav_msgs/Odometry of the planar ``pose`` [m, m, rad] in ``frame_id`` (its stamp is the caller's)."""
    msg.header.frame_id = frame_id
    msg.child_frame_id = names.FRAME_BASE
    msg.pose.pose.position.x, msg.pose.pose.position.y = pose.x, pose.y
    msg.pose.pose.orientation.z = math.sin(pose.theta / 2.0)
    msg.pose.pose.orientation.w = math.cos(pose.theta / 2.0)
    return msg


def fill_approach_result(result: Any, controller: ApproachController) -> Any:
    """An ApproachValve result of a finished ``controller``: success, outcome, message, errors, counts."""
    result.success = controller.success
    outcome = controller.outcome if controller.outcome is not None else ApproachOutcome.CANCELED
    result.outcome = int(outcome)
    result.message = controller.message
    if controller.last_error is not None:
        result.stance_error_position = controller.last_error.position
        result.stance_error_heading = controller.last_error.heading
    result.steps_taken = controller.steps_taken
    result.iterations = controller.iterations
    return result


def fill_approach_feedback(feedback: Any, controller: ApproachController, executor: WalkExecutor) -> Any:
    """An ApproachValve feedback: the phase, what is left to the stance on odometry, the steps so far."""
    feedback.phase = controller.phase
    to = controller.to_stance(executor.estimate())
    if to is not None:
        feedback.distance_to_stance = to.distance
        feedback.heading_to_stance = to.theta
    walking = executor.state == WalkingStateName.WALKING
    feedback.steps_taken = controller.steps_taken + (executor.steps_taken if walking else 0)
    return feedback
