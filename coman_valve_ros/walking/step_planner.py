"""flatWalk step planning: a planar displacement (forward, lateral, rotate) -> a sequence of base steps.

Pure module (no rclpy). The paper's flatWalk module accepts forward, lateral and rotate-in-place commands; here
a command is the goal pose of the base expressed in the base frame at the start, ``Pose2D(forward, lateral,
rotate)`` (``rotate`` unwrapped: 4 rad means turning 4 rad counter-clockwise). Each planned step is a
displacement in the base frame *at the start of that step* (the ``BaseStep`` contract), bounded per axis by
:class:`StepLimits` (COMAN scale: 0.08 m forward, 0.05 m lateral, 0.2 rad), and its duration follows from the
velocity limits.

Strategies (choose with ``strategy``):

- ``rotate_then_translate``: turn in place to the final heading, then side/forward-step straight to the goal.
- ``translate_then_rotate``: step straight to the goal position keeping the heading, then turn in place.
- ``turn_walk_turn``: turn to face the goal position (or to face away from it, walking backwards, if that is
  the smaller turn), walk straight with forward steps only (the longest steps), turn to the final heading.
  Only used for goals farther than ``StepLimits.max_forward``.
- ``blended``: every step is the same body displacement, the N-th root of the goal in SE(2)
  (``exp(log(goal) / N)``), i.e. the base follows one constant-curvature arc turning while it walks; N is the
  smallest count whose root fits the per-step limits.
- ``auto`` (default): plan all of the above and take the one with the least total duration (ties: fewest steps,
  then the order listed in :data:`STRATEGIES`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from coman_valve_ros.walking.se2 import Pose2D, se2_exp, se2_log

STRATEGIES = ('blended', 'turn_walk_turn', 'rotate_then_translate', 'translate_then_rotate')
AUTO = 'auto'
_EPS = 1e-9


class StepPlanningError(ValueError):
    """A goal or limits that cannot be planned; carries the offending values."""

    def __init__(self, message: str, **data: float | str) -> None:
        super().__init__(message + (' (' + ', '.join(f'{k}={v}' for k, v in data.items()) + ')' if data else ''))
        self.data = data


@dataclass(frozen=True)
class StepLimits:
    """Per-step and velocity limits of the walking base.

    max_forward [m]: |forward| of one step (backwards too); max_lateral [m]: |lateral| of one step;
    max_rotate [rad]: |rotate| of one step; max_forward_velocity [m/s], max_lateral_velocity [m/s],
    max_yaw_rate [rad/s]: average speeds over a step, which set its duration; min_step_duration [s]: the
    shortest step (the gait's swing + double support).
    """

    max_forward: float = 0.08
    max_lateral: float = 0.05
    max_rotate: float = 0.2
    max_forward_velocity: float = 0.1
    max_lateral_velocity: float = 0.0625
    max_yaw_rate: float = 0.25
    min_step_duration: float = 0.8

    def validate(self) -> None:
        """Raise :class:`StepPlanningError` unless every limit is finite and positive."""
        for name in ('max_forward', 'max_lateral', 'max_rotate', 'max_forward_velocity',
                     'max_lateral_velocity', 'max_yaw_rate', 'min_step_duration'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise StepPlanningError('step limit must be finite and > 0', name=name, value=value)

    def fits(self, step: Pose2D, slack: float = 1e-9) -> bool:
        """Whether a single step displacement respects the per-step limits."""
        return (abs(step.x) <= self.max_forward + slack and abs(step.y) <= self.max_lateral + slack
                and abs(step.theta) <= self.max_rotate + slack)

    def duration_of(self, step: Pose2D) -> float:
        """Duration [s] of ``step``: the slowest axis at its velocity limit, at least min_step_duration."""
        return max(self.min_step_duration, abs(step.x) / self.max_forward_velocity,
                   abs(step.y) / self.max_lateral_velocity, abs(step.theta) / self.max_yaw_rate)


@dataclass(frozen=True)
class PlannedStep:
    """One base step: displacement [m, m, rad] in the base frame at the step's start, and its duration [s]."""

    forward: float
    lateral: float
    rotate: float
    duration: float

    @property
    def displacement(self) -> Pose2D:
        return Pose2D(self.forward, self.lateral, self.rotate)


@dataclass(frozen=True)
class StepPlan:
    """A planned sequence of steps toward ``goal`` (base frame at the start) and the strategy used."""

    goal: Pose2D
    strategy: str
    steps: tuple[PlannedStep, ...]

    @property
    def total_duration(self) -> float:
        """Sum of the step durations [s]."""
        return sum(s.duration for s in self.steps)

    def end_pose(self) -> Pose2D:
        """The pose [m, m, rad] the steps compose to, in the start frame (equals ``goal`` up to rounding)."""
        pose = Pose2D()
        for step in self.steps:
            pose = pose @ step.displacement
        return pose


def _split(displacement: Pose2D, count: int, limits: StepLimits) -> list[PlannedStep]:
    """``count`` equal straight steps (no rotation mixed in unless given) summing to ``displacement``."""
    if count <= 0:
        return []
    part = Pose2D(displacement.x / count, displacement.y / count, displacement.theta / count)
    return [PlannedStep(part.x, part.y, part.theta, limits.duration_of(part)) for _ in range(count)]


def _rotation_steps(angle: float, limits: StepLimits) -> list[PlannedStep]:
    count = math.ceil(abs(angle) / limits.max_rotate - _EPS) if abs(angle) > _EPS else 0
    return _split(Pose2D(0.0, 0.0, angle), count, limits)


def _translation_steps(dx: float, dy: float, limits: StepLimits) -> list[PlannedStep]:
    """Straight steps (no rotation) covering the translation (dx, dy) [m] of the current frame."""
    count = max(math.ceil(abs(dx) / limits.max_forward - _EPS) if abs(dx) > _EPS else 0,
                math.ceil(abs(dy) / limits.max_lateral - _EPS) if abs(dy) > _EPS else 0)
    return _split(Pose2D(dx, dy, 0.0), count, limits)


def _plan_rotate_then_translate(goal: Pose2D, limits: StepLimits) -> list[PlannedStep]:
    # After turning by theta the goal translation, seen from the turned base, is R(-theta) t.
    dx, dy = Pose2D(0.0, 0.0, -goal.theta).transform_point(goal.x, goal.y)
    return _rotation_steps(goal.theta, limits) + _translation_steps(dx, dy, limits)


def _plan_translate_then_rotate(goal: Pose2D, limits: StepLimits) -> list[PlannedStep]:
    return _translation_steps(goal.x, goal.y, limits) + _rotation_steps(goal.theta, limits)


def _plan_turn_walk_turn(goal: Pose2D, limits: StepLimits) -> list[PlannedStep] | None:
    distance = goal.distance
    if distance <= limits.max_forward:
        return None  # a single straight step does it; facing the goal first would only add turns
    bearing = math.atan2(goal.y, goal.x)
    # Facing away from the goal and walking backwards is the alternative with the other turn sign.
    candidates = []
    for heading, sign in ((bearing, 1.0), (bearing - math.copysign(math.pi, bearing), -1.0)):
        first = heading
        second = goal.theta - heading
        candidates.append((abs(first) + abs(second), first, second, sign))
    _, first, second, sign = min(candidates, key=lambda c: c[0])
    return (_rotation_steps(first, limits) + _translation_steps(sign * distance, 0.0, limits)
            + _rotation_steps(second, limits))


def _plan_blended(goal: Pose2D, limits: StepLimits) -> list[PlannedStep] | None:
    try:
        vx, vy, w = se2_log(goal)
    except ValueError:
        return None  # a full turn plus a translation: no single arc; other strategies handle it
    # Lower bound: the arc's per-step twist must fit; the step's chord is close to twist / N.
    n = max(1, math.ceil(abs(vx) / limits.max_forward - _EPS), math.ceil(abs(vy) / limits.max_lateral - _EPS),
            math.ceil(abs(w) / limits.max_rotate - _EPS))
    for count in range(n, 4 * n + 8):
        step = se2_exp(vx / count, vy / count, w / count)
        if limits.fits(step):
            duration = limits.duration_of(step)
            return [PlannedStep(step.x, step.y, step.theta, duration) for _ in range(count)]
    return None


_PLANNERS = {
    'blended': _plan_blended,
    'turn_walk_turn': _plan_turn_walk_turn,
    'rotate_then_translate': _plan_rotate_then_translate,
    'translate_then_rotate': _plan_translate_then_rotate,
}


def plan_steps(goal: Pose2D, limits: StepLimits, strategy: str = AUTO) -> StepPlan:
    """Plan the steps that take the base to ``goal`` (base frame at the start; [m, m, rad], theta unwrapped).

    ``strategy`` is one of :data:`STRATEGIES` or ``'auto'`` (least total duration). A zero goal gives an
    empty plan. Raises :class:`StepPlanningError` for non-finite input, bad limits or an unknown strategy.
    """
    limits.validate()
    if not goal.is_finite():
        raise StepPlanningError('goal must be finite', x=goal.x, y=goal.y, theta=goal.theta)
    if strategy != AUTO and strategy not in _PLANNERS:
        raise StepPlanningError('unknown step strategy', strategy=strategy,
                                known=', '.join((AUTO, *STRATEGIES)))
    if goal.distance < _EPS and abs(goal.theta) < _EPS:
        return StepPlan(goal, strategy if strategy != AUTO else STRATEGIES[0], ())
    names = STRATEGIES if strategy == AUTO else (strategy,)
    candidates: list[tuple[float, int, int, StepPlan]] = []
    for order, name in enumerate(names):
        steps = _PLANNERS[name](goal, limits)
        if steps is not None:
            plan = StepPlan(goal, name, tuple(steps))
            candidates.append((round(plan.total_duration, 6), len(plan.steps), order, plan))
    best = min(candidates, key=lambda c: c[:3])[3] if candidates else None
    if best is None:
        # Only reachable for an explicit blended/turn_walk_turn request they cannot serve: fall back.
        best = StepPlan(goal, 'rotate_then_translate', tuple(_plan_rotate_then_translate(goal, limits)))
    return best
