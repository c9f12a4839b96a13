"""Unit tests of the pure walking layer: SE(2) helpers, the step planner and the walking executor."""
from __future__ import annotations

import math
import random

import pytest

from coman_valve_ros.interfaces import BaseStepStatusCode as Status
from coman_valve_ros.interfaces import WalkingStateName as State
from coman_valve_ros.walking.executor import ExecutorConfig, StepRequest, StopRequest, WalkExecutor
from coman_valve_ros.walking.se2 import Pose2D, se2_exp, se2_fraction, se2_log, wrap_angle
from coman_valve_ros.walking.step_planner import (AUTO, STRATEGIES, StepLimits, StepPlanningError,
                                                  plan_steps)


def close(a: Pose2D, b: Pose2D, tol: float = 1e-9) -> bool:
    return abs(a.x - b.x) < tol and abs(a.y - b.y) < tol and abs(a.theta - b.theta) < tol


# --- SE(2) -----------------------------------------------------------------------------------------
def test_se2_compose_inverse_log_exp_roundtrip():
    rng = random.Random(1)
    for _ in range(200):
        p = Pose2D(rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-3, 3))
        assert close(p.inverse() @ p, Pose2D())
        assert close(p @ p.inverse(), Pose2D())
        assert close(se2_exp(*se2_log(p)), p)
        half = se2_fraction(p, 0.5)
        assert close(half @ half, p, 1e-9)
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-0.5) == pytest.approx(-0.5)


# --- step planner -----------------------------------------------------------------------------------
@pytest.mark.parametrize('strategy', (AUTO, *STRATEGIES))
def test_plans_reach_goal_within_limits(strategy):
    limits = StepLimits()
    rng = random.Random(7)
    for _ in range(60):
        goal = Pose2D(rng.uniform(-2.5, 2.5), rng.uniform(-1.5, 1.5), rng.uniform(-3.5, 3.5))
        plan = plan_steps(goal, limits, strategy)
        assert close(plan.end_pose(), goal, 1e-9), (strategy, goal, plan.strategy)
        for step in plan.steps:
            assert limits.fits(step.displacement), (strategy, step)
            assert step.duration >= limits.min_step_duration
            assert step.duration + 1e-12 >= abs(step.forward) / limits.max_forward_velocity
            assert step.duration + 1e-12 >= abs(step.lateral) / limits.max_lateral_velocity
            assert step.duration + 1e-12 >= abs(step.rotate) / limits.max_yaw_rate


def test_step_counts_and_strategy_semantics():
    limits = StepLimits()
    # 1 m straight ahead: 0.08 m steps -> 13 steps, whatever the strategy.
    assert len(plan_steps(Pose2D(1.0, 0, 0), limits).steps) == 13
    # rotate_then_translate turns first, then walks without turning.
    plan = plan_steps(Pose2D(0.5, 0.2, 0.6), limits, 'rotate_then_translate')
    turns = [s for s in plan.steps if s.rotate != 0.0]
    assert plan.steps[:len(turns)] == tuple(turns) and len(turns) == 3
    assert all(s.forward == 0.0 and s.lateral == 0.0 for s in turns)
    # turn_walk_turn walks with forward steps only.
    plan = plan_steps(Pose2D(0.3, 1.0, 0.0), limits, 'turn_walk_turn')
    assert all(s.lateral == pytest.approx(0.0, abs=1e-12) for s in plan.steps)
    assert all(s.rotate == 0.0 or (s.forward == 0.0) for s in plan.steps)
    # blended: all steps identical, turning while walking.
    plan = plan_steps(Pose2D(1.0, 0.3, 0.35), limits, 'blended')
    assert len(set(plan.steps)) == 1 and plan.steps[0].rotate != 0.0
    # auto is never slower than any single strategy.
    goal = Pose2D(1.2, -0.9, -0.7)
    auto = plan_steps(goal, limits, AUTO)
    assert all(auto.total_duration <= plan_steps(goal, limits, s).total_duration + 1e-9 for s in STRATEGIES)
    # a 4 rad turn stays a counter-clockwise 4 rad turn (no wrapping to -2.28 rad).
    assert sum(s.rotate for s in plan_steps(Pose2D(0, 0, 4.0), limits).steps) == pytest.approx(4.0)
    assert plan_steps(Pose2D(), limits).steps == ()


def test_velocity_limits_set_durations():
    slow = StepLimits(max_forward_velocity=0.04, min_step_duration=0.5)
    plan = plan_steps(Pose2D(0.8, 0, 0), slow, 'translate_then_rotate')
    assert all(s.duration == pytest.approx(2.0) for s in plan.steps)  # 0.08 m at 0.04 m/s


def test_planner_rejects_bad_input():
    with pytest.raises(StepPlanningError):
        plan_steps(Pose2D(math.nan, 0, 0), StepLimits())
    with pytest.raises(StepPlanningError):
        plan_steps(Pose2D(1, 0, 0), StepLimits(max_forward=0.0))
    with pytest.raises(StepPlanningError):
        plan_steps(Pose2D(1, 0, 0), StepLimits(), 'moonwalk')


# --- executor -----------------------------------------------------------------------------------
class FakeBase:
    """Executes steps instantly with a systematic under-stepping ``gain`` (like a base that slips)."""

    def __init__(self, executor: WalkExecutor, gain: float = 1.0, yaw_gain: float = 1.0) -> None:
        self.ex = executor
        self.gain = gain
        self.yaw_gain = yaw_gain
        self.pose = Pose2D()      # true pose
        self.steps: list[StepRequest] = []
        self.stops = 0
        self.now = 0.0

    def run(self, actions, max_steps: int = 200) -> None:
        pending = list(actions)
        while pending and len(self.steps) < max_steps:
            action = pending.pop(0)
            if isinstance(action, StopRequest):
                self.stops += 1
                continue
            self.steps.append(action)
            done = Pose2D(action.forward * self.gain, action.lateral * self.gain, action.rotate * self.yaw_gain)
            self.now += action.duration
            self.pose = self.pose @ done
            pending += self.ex.on_status(action.step_id, Status.DONE, done, '', self.now)


def test_executor_walks_to_goal_closed_loop_on_odometry():
    ex = WalkExecutor()
    base = FakeBase(ex, gain=0.9, yaw_gain=0.93)  # the base executes only 90 % of each step
    base.run(ex.command(1.0, 0.3, 0.35, 0.0))
    assert ex.state == State.DONE, ex.reason
    goal = Pose2D(1.0, 0.3, 0.35)
    err = goal.inverse() @ base.pose
    assert err.distance < ex.config.position_tolerance + 1e-9
    assert abs(err.theta) < ex.config.heading_tolerance + 1e-9
    assert close(ex.odom, base.pose, 1e-9)       # odometry = composition of the reported steps
    assert ex.steps_taken == len(base.steps) and ex.steps_planned == ex.steps_taken
    assert len(base.steps) > 14                    # the under-stepping needed extra steps
    assert all(ex.config.limits.fits(Pose2D(s.forward, s.lateral, s.rotate)) for s in base.steps)
    assert [s.step_id for s in base.steps] == sorted({s.step_id for s in base.steps})


def test_executor_rejects_nan_and_absurd_and_stop_always_honoured():
    ex = WalkExecutor(ExecutorConfig(max_distance=5.0))
    assert ex.state == State.IDLE
    assert ex.command(math.nan, 0, 0, 0.0) == [] and ex.state == State.REJECTED and 'NaN' in ex.reason
    assert ex.command(50.0, 0, 0, 0.0) == [] and ex.state == State.REJECTED and 'max_distance' in ex.reason
    assert ex.command(0, 0, math.inf, 0.0) == [] and ex.state == State.REJECTED
    # stop while idle: still sent to the base
    assert isinstance(ex.command(0, 0, 0, 0.0)[0], StopRequest) and ex.state == State.STOPPED
    # stop while walking: aborts the step in flight, partial displacement enters the odometry
    actions = ex.command(0.5, 0, 0, 0.0)
    assert ex.state == State.WALKING and isinstance(actions[0], StepRequest)
    step = actions[0]
    assert ex.on_status(step.step_id, Status.EXECUTING, Pose2D(0.03, 0, 0), '', 0.3) == []
    assert ex.estimate().x == pytest.approx(0.03)
    stop = ex.command(0, 0, 0, 0.4)
    assert len(stop) == 1 and isinstance(stop[0], StopRequest) and ex.state == State.STOPPED
    assert ex.on_status(step.step_id, Status.ABORTED, Pose2D(0.04, 0, 0), 'stop', 0.5) == []
    assert ex.odom.x == pytest.approx(0.04) and ex.state == State.STOPPED and not ex.busy
    # an invalid command while walking stops the walk (safe state) and is reported
    step = ex.command(0.5, 0, 0, 1.0)[0]
    actions = ex.command(0, math.nan, 0, 1.1)
    assert isinstance(actions[0], StopRequest) and ex.state == State.REJECTED
    assert ex.on_status(step.step_id, Status.DONE, Pose2D(0.08, 0, 0), '', 1.5) == []  # no more steps
    assert ex.state == State.REJECTED


def test_new_command_while_walking_replaces_goal_anchored_at_receipt():
    ex = WalkExecutor()
    first = ex.command(1.0, 0, 0, 0.0)[0]
    ex.on_status(first.step_id, Status.EXECUTING, Pose2D(0.04, 0, 0), '', 0.4)
    # New goal: 0.2 m to the left of where the robot is *now* (0.04 m along the first step).
    assert ex.command(0, 0.2, 0, 0.4) == []  # the step in flight finishes first
    base = FakeBase(ex)
    base.pose = Pose2D()
    base.steps.append(first)
    done = Pose2D(first.forward, first.lateral, first.rotate)
    base.pose = done
    base.run(ex.on_status(first.step_id, Status.DONE, done, '', 0.8))
    assert ex.state == State.DONE
    target = Pose2D(0.04, 0.2, 0.0)
    assert (target.inverse() @ base.pose).distance < 1e-6
    assert ex.steps_taken == len(base.steps) - 1  # the first goal's step is not counted for the new goal


@pytest.mark.parametrize('stop_ends_by', ['aborted report', 'status timeout'])
def test_a_goal_accepted_while_a_stop_is_on_its_way_is_walked_once_the_base_stands(stop_ends_by):
    """A pilot takes over from an approach: the approach's stop aborts the step in flight, and the pilot's
    command arrives before the base answered the stop. Once it did, the new goal is planned from where the base
    stopped (before: 'walking' for ever, nothing sent)."""
    ex = WalkExecutor()
    first = ex.command(1.0, 0, 0, 0.0)[0]
    ex.on_status(first.step_id, Status.EXECUTING, Pose2D(0.03, 0, 0), '', 0.3)
    stop = ex.stop('approach cancelled', 0.35)
    assert isinstance(stop[0], StopRequest)
    assert ex.command(0, 0.2, 0, 0.36) == [] and ex.state == State.WALKING      # waits for the base's answer
    if stop_ends_by == 'aborted report':
        actions = ex.on_status(first.step_id, Status.ABORTED, Pose2D(0.04, 0, 0), 'stop', 0.4)
        start = Pose2D(0.04, 0, 0)
    else:                                   # the base never answered: after the timeout, from its last report
        actions = ex.tick(0.35 + ex.config.status_timeout + 3 * first.duration + 0.1)
        start = Pose2D(0.03, 0, 0)
    assert actions and isinstance(actions[0], StepRequest) and ex.state == State.WALKING, (actions, ex.reason)
    base = FakeBase(ex)
    base.pose = start
    base.run(actions)
    assert ex.state == State.DONE, ex.reason
    target = Pose2D(0.03, 0.2, 0.0)        # anchored where the estimate was when the command came
    assert (target.inverse() @ base.pose).distance < ex.config.position_tolerance + 1e-9


@pytest.mark.parametrize('done', [Pose2D(1e308, 0, 0), Pose2D(1e7, 0, 0), Pose2D(0.1, 0, 500.0)])
def test_an_implausible_step_report_stops_instead_of_planning_from_it(done):
    """A finite but absurd displacement report (1e308 m used to raise OverflowError out of the node's callback;
    1e7 m planned ~10^8 steps): the walk stops with the reason, the odometry keeps the last plausible report."""
    ex = WalkExecutor()
    step = ex.command(0.3, 0, 0, 0.0)[0]
    ex.on_status(step.step_id, Status.EXECUTING, Pose2D(0.02, 0, 0), '', 0.2)
    actions = ex.on_status(step.step_id, Status.DONE, done, '', 0.5)
    assert len(actions) == 1 and isinstance(actions[0], StopRequest)
    assert ex.state == State.STOPPED and 'implausible report' in ex.reason and not ex.busy
    assert ex.odom == Pose2D(0.02, 0, 0)
    # the executor is usable again
    assert isinstance(ex.command(0.1, 0, 0, 1.0)[0], StepRequest) and ex.state == State.WALKING


def test_base_rejection_and_silence_stop_the_walk():
    ex = WalkExecutor()
    step = ex.command(0.3, 0, 0, 0.0)[0]
    assert ex.on_status(step.step_id + 5, Status.DONE, Pose2D(1, 0, 0), '', 0.1) == []  # foreign id ignored
    ex.on_status(step.step_id, Status.REJECTED, Pose2D(), 'too long', 0.1)
    assert ex.state == State.STOPPED and 'too long' in ex.reason
    step = ex.command(0.3, 0, 0, 1.0)[0]
    assert ex.tick(1.0 + 2.0) == []  # within status_timeout + 3 * duration
    actions = ex.tick(1.0 + ex.config.status_timeout + 3 * step.duration + 0.1)
    assert isinstance(actions[0], StopRequest) and ex.state == State.STOPPED and 'no status' in ex.reason


def test_a_held_step_times_out_only_after_it_was_sent():
    ex = WalkExecutor()
    step = ex.command(0.3, 0, 0, 0.0)[0]
    limit = ex.config.status_timeout + 3 * step.duration
    ex.not_sent_yet(5.0 * limit)          # held by the node until the base subscribed, long after planning
    assert ex.tick(5.0 * limit + 0.5 * limit) == [] and ex.state != State.STOPPED
    actions = ex.tick(6.0 * limit + 0.1)
    assert isinstance(actions[0], StopRequest) and 'no status' in ex.reason


def test_tiny_command_is_done_without_steps():
    ex = WalkExecutor()
    assert ex.command(0.001, 0, 0.001, 0.0) == [] and ex.state == State.DONE and ex.steps_planned == 0


def test_a_pause_of_the_node_is_not_silence_of_the_base():
    """The node could not listen for a while (its stance search held the executor for seconds while the sim ran
    on): that time is not the base's silence. The base falling silent after it still stops the walk."""
    ex = WalkExecutor()
    step = ex.command(0.3, 0, 0, 0.0)[0]
    limit = ex.config.status_timeout + 3 * step.duration
    ex.paused(3.0 * limit, 3.0 * limit)
    assert ex.tick(3.0 * limit + 0.5 * limit) == [] and ex.state != State.STOPPED
    actions = ex.tick(4.0 * limit + 0.1)
    assert isinstance(actions[0], StopRequest) and 'no status' in ex.reason
    ex.paused(1.0, 10.0)                   # nothing in flight: nothing to do
    step = ex.command(0.3, 0, 0, 20.0)[0]
    ex.paused(5.0, 20.0)                   # never later than now: the silence from now on still counts
    assert isinstance(ex.tick(20.0 + limit + 0.1)[0], StopRequest)
