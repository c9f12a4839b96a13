"""Approach-the-valve controller: plan a stance, walk, re-observe, refine, stop within tolerance.

Pure state machine (no rclpy) behind the ``/coman/walk/approach_valve`` action of ``walking_node``. The node feeds
it the clock, the latest confirmed valve observation (valve in torso + torso in base at capture), the walk
executor's state and the odometry; it returns walk goals (flatWalk displacements) and, at the end, the result.

Cycle (one *iteration* per observation used):

1. ``observing``: wait for a confirmed valve estimate captured at least ``settle_time`` after the robot stopped
   (so it was taken standing still, in the pose the odometry knows); ``observe_timeout`` bounds the wait.
2. ``planning`` (first observation) / ``refining`` (later ones): the stance is chosen once by the placement
   search and kept *valve-relative* (distance, lateral, heading); each fresh estimate re-targets it. It is
   re-checked once more when the robot first gets within ``replan_distance`` of it, because estimates from
   close up are better than the one taken from far away: kept if still feasible (``checker``), else re-planned.
3. If the valve is within ``position_tolerance`` / ``heading_tolerance`` of where the stance wants it: success.
   Otherwise ``walking``: walk toward the stance, at most ``max_leg_distance`` per iteration (a fraction of the
   same constant-curvature arc), then observe again. ``max_iterations`` and the overall timeout bound it all.
4. No fresh estimate within ``observe_timeout`` (close up the valve can leave the camera's field of view): the
   rest (at most ``blind_distance``) is walked once on leg odometry from the last estimate, and the approach
   ends on the odometry's error (the message says so).

The result is ``success``, ``message`` (for people) and ``outcome`` (:class:`ApproachOutcome`, for programs).
A success needs a stance from which the whole task is IK-feasible: one within tolerance of a stance that is
only partly feasible (the planner's best partial one) ends ``INFEASIBLE``.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from coman_valve_ros.interfaces import ApproachOutcome, WalkingStateName
from coman_valve_ros.walking.placement import (NoFeasibleStance, PlacementConfig, PlacementError,
                                               PlacementProblem, PlacementResult, StanceError, StanceEvaluator,
                                               StanceParams, ValveEstimate, build_placement_problem, plan_placement,
                                               stance_error, stance_pose, valve_in_stance_torso)
from coman_valve_ros.walking.se2 import Pose2D, se2_fraction

OBSERVING = 'observing'
PLANNING = 'planning'
REFINING = 'refining'
WALKING_PHASE = 'walking'
FINISHED = 'finished'


@dataclass(frozen=True)
class ApproachConfig:
    """Tolerances and bounds of the approach.

    position_tolerance [m], heading_tolerance [rad]: success when the valve is this close to its planned place;
    max_iterations [-]: observations used at most; observe_timeout [s]: wait for a fresh estimate;
    settle_time [s]: estimates must be captured this long after the walk stopped; max_leg_distance [m]: walk at
    most this far between observations; replan_distance [m]: re-plan the stance once when closer than this;
    default_rotation [rad], default_timeout [s]: used when the goal gives 0; blind_distance [m]: when no fresh
    estimate comes (close up the valve may be out of the camera's view), walk at most this far on odometry
    from the last estimate (once), then finish on odometry.
    """

    position_tolerance: float = 0.01
    heading_tolerance: float = 0.02
    max_iterations: int = 10
    observe_timeout: float = 6.0
    settle_time: float = 0.5
    max_leg_distance: float = 0.6
    replan_distance: float = 0.6
    default_rotation: float = math.pi / 2
    default_timeout: float = 240.0
    blind_distance: float = 0.6
    placement: PlacementConfig = field(default_factory=PlacementConfig)


@dataclass(frozen=True)
class ValveObservation:
    """A confirmed valve estimate: capture time [s], valve in torso, torso pose in base (4, 4) at capture."""

    stamp: float
    valve_torso: ValveEstimate
    T_base_torso: np.ndarray


@dataclass(frozen=True)
class ApproachOutput:
    """What the node must do after an update: walk ``walk_goal`` (base frame now), or stop, or finish."""

    walk_goal: Pose2D | None = None
    stop: bool = False
    finished: bool = False


class ApproachController:
    """One approach at a time; ``planner`` runs the placement search on a built problem."""

    def __init__(self, planner: Callable[[PlacementProblem], PlacementResult],
                 config: ApproachConfig | None = None,
                 checker: Callable[[PlacementProblem, StanceParams], bool] | None = None) -> None:
        self.planner = planner
        self.checker = checker   # optional: is the kept stance still feasible with this estimate?
        self.config = config or ApproachConfig()
        self.phase = FINISHED
        self.success = False
        self.message = ''
        self.outcome: ApproachOutcome | None = None   # why it ended; None before the first end
        self.iterations = 0
        self.steps_taken = 0
        self.params: StanceParams | None = None
        self.plan: PlacementResult | None = None
        self.last_error: StanceError | None = None
        self.rotation = self.config.default_rotation
        self._timeout = self.config.default_timeout
        self._started = 0.0
        self._observe_after = 0.0
        self._replanned_close = False
        self._planned_from = math.inf
        self._blind_legs = 0
        self._stance_odom: Pose2D | None = None
        self._odom = Pose2D()

    # --- life cycle ----------------------------------------------------------------------------
    @property
    def active(self) -> bool:
        return self.phase != FINISHED

    def start(self, now: float, rotation_angle: float = 0.0, timeout: float = 0.0) -> None:
        """Begin an approach [s]; 0 takes the defaults (rotation [rad], timeout [s]). A non-finite goal raises
        ValueError and leaves the controller finished with outcome ``INVALID_GOAL``."""
        self.rotation = rotation_angle if rotation_angle != 0.0 else self.config.default_rotation
        self._timeout = timeout if timeout > 0.0 else self.config.default_timeout
        if not (math.isfinite(self.rotation) and math.isfinite(self._timeout)):
            self._finish(False, ApproachOutcome.INVALID_GOAL,
                         f'bad approach goal: rotation={rotation_angle}, timeout={timeout}')
            raise ValueError(self.message)
        self.phase = OBSERVING
        self.success = False
        self.message = ''
        self.outcome = None
        self.iterations = 0
        self.steps_taken = 0
        self.params = None
        self.plan = None
        self.last_error = None
        self._started = now
        self._observe_after = now  # the robot may have been standing already: any estimate from now on
        self._replanned_close = False
        self._planned_from = math.inf
        self._stance_odom = None
        self._blind_legs = 0

    def cancel(self, message: str = 'canceled', outcome: ApproachOutcome = ApproachOutcome.CANCELED
               ) -> ApproachOutput:
        """Abort (cancel request, pilot override, the node's own reasons): stop walking."""
        return self._finish(False, outcome, message, stop=True)

    # --- feedback ------------------------------------------------------------------------------
    def to_stance(self, odom: Pose2D | None = None) -> Pose2D | None:
        """Displacement [m, m, rad] from the current base to the stance (odometry since the last estimate)."""
        if self._stance_odom is None:
            return None
        return (odom or self._odom).inverse() @ self._stance_odom

    # --- the state machine ---------------------------------------------------------------------
    def update(self, now: float, observation: ValveObservation | None, walk_state: str, walk_reason: str,
               walk_steps: int, odom: Pose2D) -> ApproachOutput:
        """Advance [s]; ``walk_*``: the executor's state, reason and steps taken for the current walk goal."""
        self._odom = odom
        if not self.active:
            return ApproachOutput()
        if now - self._started > self._timeout:
            return self._finish(False, ApproachOutcome.TIMEOUT,
                                f'timeout after {self._timeout:.1f} s (iteration {self.iterations})', stop=True)
        if self.phase == WALKING_PHASE:
            if walk_state == WalkingStateName.WALKING:
                return ApproachOutput()
            self.steps_taken += walk_steps
            if walk_state != WalkingStateName.DONE:
                return self._finish(False, ApproachOutcome.WALK_FAILED, f'walk ended {walk_state}: {walk_reason}',
                                    stop=True)
            self.phase = OBSERVING
            self._observe_after = now + self.config.settle_time
            return ApproachOutput()
        if self.phase == OBSERVING:
            if observation is not None and observation.stamp >= self._observe_after:
                return self._use(observation)
            if now - self._observe_after > self.config.observe_timeout:
                return self._blind(now)
        return ApproachOutput()

    def _blind(self, now: float) -> ApproachOutput:
        """No fresh estimate (close up the valve can leave the camera's view): finish on odometry."""
        why = f'no fresh confirmed valve estimate within {self.config.observe_timeout:.1f} s'
        to = self.to_stance()
        if to is None or self.last_error is None:
            return self._finish(False, ApproachOutcome.NO_VALVE, why)
        planned = self.last_error
        if to.distance <= self.config.position_tolerance and abs(to.theta) <= self.config.heading_tolerance:
            self.last_error = StanceError(to.distance, to.theta, to)
            return self._finish(True, ApproachOutcome.SUCCEEDED_ON_ODOMETRY,
                                f'within tolerance on odometry since the last estimate: '
                                f'{to.distance * 1000:.1f} mm, {math.degrees(to.theta):.2f} deg '
                                f'({why}; {self.iterations} iterations)')
        if self._blind_legs >= 1 or to.distance > self.config.blind_distance:
            return self._finish(False, ApproachOutcome.NO_VALVE,
                                f'{why}; {to.distance * 1000:.0f} mm from the stance '
                                f'(last estimate error {planned.position * 1000:.0f} mm)', stop=True)
        # Walk the rest on odometry (the last estimate was taken from farther away, where the valve was in view).
        self._blind_legs += 1
        self.phase = WALKING_PHASE
        return ApproachOutput(walk_goal=to)

    def _use(self, observation: ValveObservation) -> ApproachOutput:
        self.iterations += 1
        try:
            problem = build_placement_problem(observation.valve_torso, observation.T_base_torso, self.rotation,
                                              self.config.placement)
            if self.params is None:
                self.phase = PLANNING
                self._run_planner(problem)
            else:
                self.phase = REFINING
                error = stance_error(problem, self.params)
                if not self._replanned_close and error.displacement.distance < self.config.replan_distance:
                    self._replanned_close = True
                    if self.plan is not None and self._planned_from > self.config.replan_distance:
                        # A closer (better) estimate: keep the stance if it is still feasible, else search again.
                        if not (self.plan.feasible and self.checker is not None
                                and self.checker(problem, self.params)):
                            self._run_planner(problem)
        except PlacementError as err:
            # no stance at all vs an estimate the search cannot use (a vertical valve above the base, ...)
            outcome = ApproachOutcome.INFEASIBLE if isinstance(err, NoFeasibleStance) else ApproachOutcome.NO_VALVE
            return self._finish(False, outcome, f'placement failed: {err}')
        assert self.params is not None
        error = stance_error(problem, self.params)
        self.last_error = error
        self._stance_odom = self._odom @ error.displacement
        if error.position <= self.config.position_tolerance and abs(error.heading) <= self.config.heading_tolerance:
            return self._finish(True, ApproachOutcome.SUCCEEDED,
                                f'within tolerance: {error.position * 1000:.1f} mm, '
                                f'{math.degrees(error.heading):.2f} deg after {self.iterations} iterations')
        if self.iterations >= self.config.max_iterations:
            return self._finish(False, ApproachOutcome.WALK_FAILED,
                                f'not within tolerance after {self.iterations} iterations: '
                                f'{error.position * 1000:.1f} mm, {math.degrees(error.heading):.2f} deg', stop=True)
        goal = error.displacement
        if goal.distance > self.config.max_leg_distance:
            goal = se2_fraction(goal, self.config.max_leg_distance / goal.distance)
        self.phase = WALKING_PHASE
        return ApproachOutput(walk_goal=goal)

    def _run_planner(self, problem: PlacementProblem) -> None:
        self.plan = self.planner(problem)
        self.params = self.plan.params
        self._planned_from = self.plan.displacement.distance

    def _finish(self, success: bool, outcome: ApproachOutcome, message: str, stop: bool = False) -> ApproachOutput:
        if success and self.plan is not None and not self.plan.feasible:
            # At the stance, but it is the search's best partial one: the task cannot be done from here.
            success, outcome = False, ApproachOutcome.INFEASIBLE
            message += (f'; but the task is not fully IK-feasible from this stance (arc '
                        f'{self.plan.evaluation.arc_fraction * 100:.0f} % of {math.degrees(self.rotation):.0f} deg: '
                        f'{self.plan.evaluation.reason})')
        self.phase = FINISHED
        self.success = success
        self.outcome = outcome
        self.message = message
        return ApproachOutput(stop=stop, finished=True)


def approach_controller(evaluator: StanceEvaluator, config: ApproachConfig) -> ApproachController:
    """A controller whose planner is :func:`plan_placement` with ``evaluator`` and ``config.placement``, and
    whose checker re-evaluates the kept stance with ``evaluator`` (from a closer estimate)."""
    def still_feasible(problem: PlacementProblem, params: StanceParams) -> bool:
        valve = valve_in_stance_torso(problem, stance_pose(problem, params))
        return evaluator.evaluate(valve, problem.rotation_angle).feasible

    return ApproachController(lambda problem: plan_placement(problem, evaluator, config.placement), config,
                              still_feasible)
