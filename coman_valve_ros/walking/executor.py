"""The walking executor: a pure state machine from flatWalk goals and base step statuses to base steps.

No rclpy: ``walking_node`` feeds it commands, ``BaseStepStatus`` updates and clock ticks, and publishes the
:class:`StepRequest` / :class:`StopRequest` actions it returns. It keeps the leg odometry (executed step
displacements composed in an ``odom`` frame) and walks closed-loop on it: the goal is anchored in ``odom``
when it is received, and after every step the remaining displacement is re-planned if the executed step
deviated from the planned one (the simulator may shorten or lengthen steps), with a few correction steps at
the end until the odometry is within tolerance of the goal.

Documented choices:

- **New command while walking = replace.** The goal is anchored at the odometry pose *when the command is
  received* (including the progress of the step in flight); the step in flight is finished (steps are < 1 s;
  aborting a swing is reserved for stops) and the following steps go to the new goal.
- **All-zero command = stop**, always honoured: a stop is sent to the base immediately (even when idle) and the
  state becomes ``stopped``.
- **Invalid command** (NaN/inf, farther than ``max_distance``, turning more than ``max_rotation``) is rejected
  with a reason and leads to the safe state: if walking, the walk is stopped; the state becomes ``rejected``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from coman_valve_ros.interfaces import BaseStepStatusCode, WalkingStateName
from coman_valve_ros.walking.se2 import Pose2D
from coman_valve_ros.walking.step_planner import AUTO, PlannedStep, StepLimits, plan_steps

_ZERO = 1e-12


class InvalidWalkCommand(ValueError):
    """A flatWalk command that is refused; ``reason`` is for people, ``values`` for debugging."""

    def __init__(self, reason: str, values: tuple[float, float, float]) -> None:
        super().__init__(f'{reason} (forward={values[0]}, lateral={values[1]}, rotate={values[2]})')
        self.reason = reason
        self.values = values


def validate_walk_command(forward: float, lateral: float, rotate: float, max_distance: float,
                          max_rotation: float) -> Pose2D:
    """The command as a goal :class:`Pose2D` [m, m, rad]; raises :class:`InvalidWalkCommand` with the reason.

    max_distance [m]: largest accepted |(forward, lateral)|; max_rotation [rad]: largest accepted |rotate|.
    """
    values = (forward, lateral, rotate)
    if not all(math.isfinite(v) for v in values):
        raise InvalidWalkCommand('command has a NaN or infinite component', values)
    distance = math.hypot(forward, lateral)
    if distance > max_distance:
        raise InvalidWalkCommand(f'distance {distance:.3f} m exceeds max_distance {max_distance:.3f} m', values)
    if abs(rotate) > max_rotation:
        raise InvalidWalkCommand(f'rotation {rotate:.3f} rad exceeds max_rotation {max_rotation:.3f} rad', values)
    return Pose2D(forward, lateral, rotate)


def is_stop_command(forward: float, lateral: float, rotate: float) -> bool:
    """An all-zero command means stop."""
    return abs(forward) < _ZERO and abs(lateral) < _ZERO and abs(rotate) < _ZERO


@dataclass(frozen=True)
class StepRequest:
    """Send this step to the base: ids increase; displacement [m, m, rad] in the base frame; duration [s]."""

    step_id: int
    forward: float
    lateral: float
    rotate: float
    duration: float


@dataclass(frozen=True)
class StopRequest:
    """Send a stop to the base (abort the step in flight, stand still); ``step_id`` is a fresh id for it."""

    reason: str
    step_id: int = 0


Action = StepRequest | StopRequest


@dataclass
class ExecutorConfig:
    """Tolerances and policies of :class:`WalkExecutor`.

    position_tolerance [m], heading_tolerance [rad]: goal reached when the odometry is this close;
    replan_position [m], replan_heading [rad]: deviation of an executed step from its plan that triggers a
    re-plan of the rest; max_corrections [-]: re-plans allowed after the plan ran out; status_timeout [s]: the
    base must report on a step within ``status_timeout + 3 * duration`` of the last report, else stop;
    max_distance [m], max_rotation [rad]: command validation bounds; strategy: step planner strategy.
    """

    limits: StepLimits = field(default_factory=StepLimits)
    strategy: str = AUTO
    position_tolerance: float = 0.004
    heading_tolerance: float = 0.005
    replan_position: float = 0.005
    replan_heading: float = 0.005
    max_corrections: int = 3
    status_timeout: float = 2.0
    max_distance: float = 5.0
    max_rotation: float = 2.0 * math.pi


@dataclass
class _ActiveStep:
    request: StepRequest
    start: Pose2D           # odometry pose at the step's start
    planned_end: Pose2D     # odometry pose the plan expected after it
    last_heard: float       # [s] time of the last status (or of sending)
    done: Pose2D = field(default_factory=Pose2D)   # displacement reported so far
    answered: bool = False  # a status of this step came


class WalkExecutor:
    """flatWalk goals -> base steps, with leg odometry; see the module docstring for the policies."""

    def __init__(self, config: ExecutorConfig | None = None) -> None:
        self.config = config or ExecutorConfig()
        self.config.limits.validate()
        self.state: str = WalkingStateName.IDLE.value   # WalkingState.state, as the plain string of the message
        self.reason: str = ''
        self.goal_command: Pose2D = Pose2D()   # the last accepted (or rejected) command, as given
        self.steps_taken = 0
        self.steps_planned = 0
        self.odom = Pose2D()                   # pose after the last finished step, in odom [m, m, rad]
        self._goal_odom: Pose2D | None = None
        self._queue: list[PlannedStep] = []
        self._queue_start: Pose2D = Pose2D()
        self._active: _ActiveStep | None = None
        self._next_id = 1
        self._corrections = 0
        self._stop_pending = False
        self._fresh_goal = False
        self._goal_first_id = 1
        self.version = 0                       # increments whenever the published state should change

    # --- queries -------------------------------------------------------------------------------
    def estimate(self) -> Pose2D:
        """Odometry pose now [m, m, rad], including the reported progress of the step in flight."""
        if self._active is None:
            return self.odom
        return self._active.start @ self._active.done

    def remaining(self) -> Pose2D:
        """Displacement from the current estimate to the goal, in the current base frame [m, m, rad]."""
        if self._goal_odom is None or self.state != WalkingStateName.WALKING:
            return Pose2D()
        return self.estimate().inverse() @ self._goal_odom

    @property
    def busy(self) -> bool:
        """A step is in flight (walking, or stopping and waiting for the base's final report)."""
        return self._active is not None

    # --- inputs --------------------------------------------------------------------------------
    def command(self, forward: float, lateral: float, rotate: float, now: float) -> list[Action]:
        """A flatWalk command [m, m, rad] relative to the base now; returns the actions to send."""
        self.goal_command = Pose2D(forward, lateral, rotate)
        if is_stop_command(forward, lateral, rotate):
            return self.stop('stop command', now)
        try:
            goal = validate_walk_command(forward, lateral, rotate, self.config.max_distance,
                                         self.config.max_rotation)
        except InvalidWalkCommand as err:
            return self.reject(err.reason, now)
        self._goal_odom = self.estimate() @ goal
        self.steps_taken = 0
        self._corrections = 0
        self._fresh_goal = True
        self._goal_first_id = self._next_id
        self._set(WalkingStateName.WALKING, '')
        if self._active is not None:
            # Replace: the step in flight finishes, then the new goal is planned from where it ended.
            self._queue = []
            self.steps_planned = 0
            return []
        return self._plan_and_send(now)

    def reject(self, reason: str, now: float) -> list[Action]:
        """Refuse a command the caller found unusable (e.g. its frame): the safe state of an invalid command
        (a walk in progress is stopped), with ``reason``; returns the actions to send."""
        actions = self._halt(now)
        self._goal_odom = None
        self._set(WalkingStateName.REJECTED, reason)
        return actions

    def stop(self, reason: str, now: float) -> list[Action]:
        """Stop now (always honoured): abort the step in flight; returns the stop action."""
        actions = self._halt(now, force=True)
        self._goal_odom = None
        self._set(WalkingStateName.STOPPED, reason)
        return actions

    def on_status(self, step_id: int, status: int, done: Pose2D, reason: str, now: float) -> list[Action]:
        """A ``BaseStepStatus`` of step ``step_id`` with the displacement executed so far ``done``."""
        active = self._active
        if active is None or step_id != active.request.step_id:
            return []  # stale or foreign: not the step we wait for
        if not done.is_finite():
            done = active.done
        implausible = self._implausible(active.request, done)
        if implausible:
            # A report far beyond the step asked for (a broken odometry source, a foreign base) would put an
            # absurd pose into the odometry and the next plan: keep the last plausible report, stop.
            self.odom = active.start @ active.done
            self._active = None
            self._stop_pending = False
            self._goal_odom = None
            self._queue = []
            self._set(WalkingStateName.STOPPED, f'implausible report for step {step_id}: {implausible}')
            return [StopRequest(self.reason, self._take_id())]
        active.done = done
        active.last_heard = now
        active.answered = True
        if status in (BaseStepStatusCode.ACCEPTED, BaseStepStatusCode.EXECUTING):
            return []
        self.odom = active.start @ done
        self._active = None
        self.version += 1
        if status == BaseStepStatusCode.DONE and step_id >= self._goal_first_id:
            self.steps_taken += 1
        if self._stop_pending:
            self._stop_pending = False
            # A goal accepted while the stop was on its way (a pilot taking over from an approach): the base
            # stands now, plan it from here. Otherwise the state said 'walking' with nothing ever sent.
            return self._resume_goal(now)
        if self.state != WalkingStateName.WALKING:
            return []
        if status == BaseStepStatusCode.REJECTED:
            self._set(WalkingStateName.STOPPED, f'base rejected step {step_id}: {reason or "no reason given"}')
            return []
        if status == BaseStepStatusCode.ABORTED:
            self._set(WalkingStateName.STOPPED, f'base aborted step {step_id}: {reason or "no reason given"}')
            return []
        if status != BaseStepStatusCode.DONE:
            self._set(WalkingStateName.STOPPED, f'unknown step status {status} for step {step_id}')
            return [StopRequest(self.reason, self._take_id())]
        deviation = active.planned_end.inverse() @ self.odom
        if (not self._queue or deviation.distance > self.config.replan_position
                or abs(deviation.theta) > self.config.replan_heading):
            return self._plan_and_send(now)
        return self._send_next(now)

    def not_sent_yet(self, now: float) -> None:
        """The step in flight has not reached the base yet (held by the node until the base's subscription is
        matched): its status timeout [s] counts from ``now``, not from when it was planned."""
        if self._active is not None:
            self._active.last_heard = now

    def unanswered_step(self) -> int | None:
        """The id of the step in flight while no status of it came yet, else None."""
        a = self._active
        return a.request.step_id if a is not None and not a.answered else None

    def paused(self, gap: float, now: float) -> None:
        """This node could not listen for ``gap`` [s] until ``now`` [s] (a long stance search held its executor,
        a starved process): the base's reports of that time are still queued, so the step's silence does not
        count it."""
        if self._active is not None:
            self._active.last_heard = min(self._active.last_heard + gap, now)

    def tick(self, now: float) -> list[Action]:
        """Clock tick [s]: stops when the base stopped reporting on the step in flight."""
        active = self._active
        if active is None:
            return []
        limit = self.config.status_timeout + 3.0 * active.request.duration
        if now - active.last_heard <= limit:
            return []
        # The base went silent: keep what it reported, stand still.
        self.odom = active.start @ active.done
        self._active = None
        if self._stop_pending:
            self._stop_pending = False
            self.version += 1
            return self._resume_goal(now)
        self._goal_odom = None
        self._set(WalkingStateName.STOPPED, f'no status for step {active.request.step_id} within {limit:.1f} s')
        return [StopRequest(self.reason, self._take_id())]

    # --- internals -----------------------------------------------------------------------------
    def _set(self, state: WalkingStateName, reason: str) -> None:
        self.state = state.value
        self.reason = reason
        self.version += 1

    def _take_id(self) -> int:
        step_id = self._next_id
        self._next_id += 1
        return step_id

    def _halt(self, now: float, force: bool = False) -> list[Action]:
        self._queue = []
        if self._active is not None:
            self._stop_pending = True
            self._active.last_heard = now
            return [StopRequest('stop', self._take_id())]
        return [StopRequest('stop', self._take_id())] if force else []

    def _resume_goal(self, now: float) -> list[Action]:
        """After a stop completed: plan the goal accepted meanwhile, if any."""
        if self.state == WalkingStateName.WALKING and self._goal_odom is not None:
            return self._plan_and_send(now)
        return []

    def _implausible(self, request: StepRequest, done: Pose2D) -> str:
        """Why a step report ``done`` [m, m, rad] cannot be true for ``request`` ('' = it can): more than
        twice the step's displacement plus 5 cm / 0.1 rad (the base may overshoot a little, never that)."""
        asked = math.hypot(request.forward, request.lateral)
        if done.distance > 2.0 * asked + 0.05:
            return f'{done.distance:.3g} m done of a {asked:.3f} m step'
        if abs(done.theta) > 2.0 * abs(request.rotate) + 0.1:
            return f'{done.theta:.3g} rad done of a {request.rotate:.3f} rad step'
        return ''

    def _plan_and_send(self, now: float) -> list[Action]:
        assert self._goal_odom is not None
        remaining = self.odom.inverse() @ self._goal_odom
        if (remaining.distance > 2.0 * self.config.max_distance
                or abs(remaining.theta) > 2.0 * self.config.max_rotation):
            # Never plan thousands of steps from a corrupted odometry (a goal is at most max_distance away)
            self._goal_odom, self._queue = None, []
            self._set(WalkingStateName.STOPPED, f'remaining displacement {remaining.distance:.3g} m / '
                                                f'{remaining.theta:.3g} rad is beyond any goal: odometry corrupted?')
            return [StopRequest(self.reason, self._take_id())]
        if (remaining.distance <= self.config.position_tolerance
                and abs(remaining.theta) <= self.config.heading_tolerance):
            self._queue = []
            self.steps_planned = self.steps_taken
            self._set(WalkingStateName.DONE, '')
            return []
        if self._fresh_goal or self._queue:
            self._fresh_goal = False  # a fresh plan, or a re-plan before the plan ran out
        else:
            self._corrections += 1
            if self._corrections > self.config.max_corrections:
                self._set(WalkingStateName.DONE, f'residual {remaining.distance * 1000:.1f} mm / '
                                f'{math.degrees(remaining.theta):.2f} deg after '
                                f'{self.config.max_corrections} corrections')
                return []
        plan = plan_steps(remaining, self.config.limits, self.config.strategy)
        self._queue = list(plan.steps)
        self._queue_start = self.odom
        self.steps_planned = self.steps_taken + len(self._queue)
        self.version += 1
        return self._send_next(now)

    def _send_next(self, now: float) -> list[Action]:
        if not self._queue:
            return self._plan_and_send(now)
        step = self._queue.pop(0)
        request = StepRequest(self._take_id(), step.forward, step.lateral, step.rotate, step.duration)
        planned_end = self.odom @ step.displacement
        self._active = _ActiveStep(request, self.odom, planned_end, now)
        return [request]
