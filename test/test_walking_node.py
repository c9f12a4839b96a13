"""walking_node with the simulator in-process (lockstep, no camera): flatWalk commands, rejections, stop, and
the approach_valve action.

Ground truth (robot and valve poses) is read from the in-process simulator object by the TEST only. In
``test_approach_valve_with_ground_truth_valve_data`` the ValveData is published BY THE TEST from ground truth
(a stand-in for perception, clearly not the perception node); test_walking_integration.py runs the real
perception node instead.
"""
from __future__ import annotations

import math
import time

import numpy as np
import pytest
from rclpy.action import ActionClient
from rclpy.parameter import Parameter

from coman_valve_msgs.action import ApproachValve
from coman_valve_msgs.msg import FlatWalkCommand, ValveData, WalkingState
from coman_valve_msgs.srv import ResetWorld
from coman_valve_ros import names
from coman_valve_ros.nodes.sim_node import SimNode
from coman_valve_ros.nodes.walking_node import LATCHED, WalkingNode
from coman_valve_ros.walking.placement import ValveEstimate

TORSO_HEIGHT = 0.52 + 0.1666   # [m] torso origin above ground at zero waist joints (base 0.52 m + waist chain)


def yaw_of(R: np.ndarray) -> float:
    return math.atan2(R[1, 0], R[0, 0])


def truth_valve_in(sim: SimNode, link: str) -> tuple[np.ndarray, np.ndarray]:
    """Ground truth (TEST ONLY): valve centre and rotation in the frame of robot link ``link``."""
    p_l, R_l = sim.world.link_pose(link)
    v = sim.world.valve
    return R_l.T @ (v.position - p_l), R_l.T @ v.rotation


def reset(ros, client, **fields) -> None:
    req = ResetWorld.Request()
    req.valve_pose.orientation.w = 1.0
    req.spring_stiffness = req.viscous_damping = req.friction_torque = -1.0
    for key, value in fields.items():
        if key == 'valve_xy':
            req.valve_pose.position.x, req.valve_pose.position.y = value
        elif key == 'start':
            req.robot_start.x, req.robot_start.y, req.robot_start.theta = value
        else:
            setattr(req, key, value)
    res = ros.call_service(client, req, 10.0)
    assert res.success, res.message


@pytest.fixture
def graph(ros):
    sim = ros.add(SimNode(context=ros.context, parameter_overrides=[
        Parameter('clock_mode', value='lockstep'), Parameter('camera_enabled', value=False)]))
    walking = ros.add(WalkingNode(context=ros.context))
    helper = ros.make_node('walk_test_helper')
    client = helper.create_client(ResetWorld, names.SIM_RESET)
    pub = helper.create_publisher(FlatWalkCommand, names.WALK_COMMAND, 10)
    states: list[WalkingState] = []
    helper.create_subscription(WalkingState, names.WALK_STATE, states.append, LATCHED)
    return sim, walking, helper, client, pub, states


def command(pub, forward: float, lateral: float, rotate: float) -> None:
    msg = FlatWalkCommand()
    msg.forward, msg.lateral, msg.rotate = forward, lateral, rotate
    pub.publish(msg)


def hold_clock_at(ros, clock, seconds: float, wall: float) -> None:
    """Publish /clock = ``seconds`` [s sim] on ``clock`` for ``wall`` [s] of wall time, spinning."""
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock

    ns = int(seconds * 1e9)
    end = time.monotonic() + wall
    while time.monotonic() < end:
        clock.publish(Clock(clock=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)))
        ros.spin_for(0.02)


def wait_state(ros, states, state: str, after: int, timeout: float = 30.0) -> WalkingState:
    ros.wait_until(lambda: any(s.state == state for s in states[after:]), timeout, f'walking state {state}')
    return next(s for s in states[after:] if s.state == state)


def test_walk_command_reaches_goal_and_odometry_matches_truth(ros, graph):
    sim, walking, helper, client, pub, states = graph
    reset(ros, client, remove_valve=True)
    ros.wait_until(lambda: states and states[-1].state == 'idle', 10.0, 'initial latched state')
    p0, R0 = sim.world.link_pose(names.FRAME_BASE)
    n = len(states)
    command(pub, 0.30, 0.10, 0.30)
    done = wait_state(ros, states, 'done', n, 40.0)
    p1, R1 = sim.world.link_pose(names.FRAME_BASE)
    # the true base moved by the command, expressed in the start base frame
    d = R0.T @ (p1 - p0)
    assert d[0] == pytest.approx(0.30, abs=0.005) and d[1] == pytest.approx(0.10, abs=0.005)
    assert yaw_of(R0.T @ R1) == pytest.approx(0.30, abs=0.006)
    assert done.steps_taken == done.steps_planned >= 4          # 0.3 rad / 0.2 rad per step, 0.1/0.05 m lateral
    odom = walking._executor.odom
    assert (odom.x, odom.y) == pytest.approx((d[0], d[1]), abs=0.003)
    walking_states = [s for s in states[n:] if s.state == 'walking']
    assert walking_states and walking_states[0].steps_planned >= 4


def test_bad_commands_rejected_and_stop_always_honoured(ros, graph):
    sim, walking, helper, client, pub, states = graph
    reset(ros, client, remove_valve=True)
    ros.wait_until(lambda: bool(states), 10.0, 'latched state')
    n = len(states)
    command(pub, math.nan, 0.0, 0.0)
    assert 'NaN' in wait_state(ros, states, 'rejected', n).reason
    n = len(states)
    command(pub, 50.0, 0.0, 0.0)
    assert 'max_distance' in wait_state(ros, states, 'rejected', n).reason
    # walk, then stop after two steps: the base stops and stays
    n = len(states)
    command(pub, 1.0, 0.0, 0.0)
    ros.wait_until(lambda: any(s.state == 'walking' and s.steps_taken >= 2 for s in states[n:]), 30.0,
                   'two steps')
    command(pub, 0.0, 0.0, 0.0)
    stopped = wait_state(ros, states, 'stopped', n)
    assert stopped.reason == 'stop command'
    ros.wait_until(lambda: not sim.world.walker.busy, 5.0, 'base standing')
    p_stop, _ = sim.world.link_pose(names.FRAME_BASE)
    t = sim.world.time
    ros.wait_until(lambda: sim.world.time > t + 1.5, 20.0, '1.5 s of sim time')
    p_later, _ = sim.world.link_pose(names.FRAME_BASE)
    assert np.linalg.norm(p_later[:2] - p_stop[:2]) < 1e-6
    assert 0.1 < p_stop[0] < 0.5                  # walked some, far from the 1 m goal
    # parameters are validated: out of range / unknown strategy refused, a valid one applies to the next command
    assert not walking.set_parameters([Parameter('step.max_forward', value=-1.0)])[0].successful
    assert not walking.set_parameters([Parameter('step.strategy', value='moonwalk')])[0].successful
    assert walking.set_parameters([Parameter('step.max_forward', value=0.05)])[0].successful


def test_wrong_frame_is_one_rejection_and_unusable_valve_data_is_ignored(ros, graph):
    """A walk command in another frame is rejected once, with the frame as the reason (a first rejection said
    'NaN component'). ValveData with a NaN auxiliary field (it would be republished in the dead-reckoned
    estimate) or stamped ahead of the node's clock (it would count as fresh in every observation) is ignored."""
    sim, walking, helper, client, pub, states = graph
    ros.wait_until(lambda: bool(states), 10.0, 'latched state')
    n = len(states)
    msg = FlatWalkCommand()
    msg.forward = 0.2
    msg.header.frame_id = 'odom'
    pub.publish(msg)
    rejected = wait_state(ros, states, 'rejected', n)
    assert "unsupported frame_id 'odom'" in rejected.reason
    ros.spin_for(0.2)
    assert [s.reason for s in states[n:] if s.state == 'rejected'] == [rejected.reason]
    vpub = helper.create_publisher(ValveData, names.VALVE_DATA, 10)
    ros.wait_until(lambda: vpub.get_subscription_count() > 0, 5.0, 'walking subscribed to valve data')
    now = walking.get_clock().now().nanoseconds * 1e-9

    def valve(stamp: float, **fields) -> ValveData:
        v = ValveData(radius=0.15, confidence=1.0, confirmed=True, detections=5)
        v.header.frame_id = names.FRAME_TORSO
        v.header.stamp.sec, v.header.stamp.nanosec = int(stamp), int((stamp % 1) * 1e9)
        v.center.position.x, v.center.orientation.w = 1.0, 1.0
        for k, val in fields.items():
            setattr(v, k, val)
        return v
    for bad in (valve(now, confidence=math.nan), valve(now, spoke_angles=[0.0, math.inf]), valve(now + 5.0)):
        vpub.publish(bad)
        ros.spin_for(0.2)
        assert walking._valve is None
    vpub.publish(valve(max(0.0, now - 0.1)))
    ros.wait_until(lambda: walking._valve is not None, 5.0, 'a good estimate taken')


class TruthValvePublisher:
    """TEST STAND-IN FOR PERCEPTION: publishes ValveData computed from the simulator's ground truth."""

    def __init__(self, helper, sim: SimNode, period: float = 0.2) -> None:
        self.sim = sim
        self.pub = helper.create_publisher(ValveData, names.VALVE_DATA, 10)
        self.next_t = 0.0
        self.period = period
        helper.create_timer(0.01, self.tick)   # wall timer; publishes every `period` of sim time

    def tick(self) -> None:
        t = self.sim.world.time
        if t < self.next_t or self.sim.world.valve is None:
            return
        self.next_t = t + self.period
        p, R = truth_valve_in(self.sim, names.FRAME_TORSO)
        msg = ValveData()
        msg.header.frame_id = names.FRAME_TORSO
        msg.header.stamp.sec = int(t)
        msg.header.stamp.nanosec = int(round((t - int(t)) * 1e9)) % 1000000000
        msg.center.position.x, msg.center.position.y, msg.center.position.z = (float(v) for v in p)
        from coman_valve_ros.perception.geometry import rotation_to_quaternion
        q = rotation_to_quaternion(R)
        o = msg.center.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in q)
        msg.radius = float(self.sim.world.valve.params.radius)
        msg.confidence = 1.0
        msg.confirmed = True
        self.pub.publish(msg)


def run_approach(ros, helper, rotation: float, timeout_wall: float = 120.0):
    client = ActionClient(helper, ApproachValve, names.WALK_APPROACH_VALVE)
    ros.wait_until(lambda: client.server_is_ready(), 10.0, 'approach action server')
    goal = ApproachValve.Goal()
    goal.rotation_angle = rotation
    feedback: list = []
    future = client.send_goal_async(goal, feedback_callback=feedback.append)
    ros.wait_until(future.done, 10.0, 'goal response')
    handle = future.result()
    assert handle.accepted
    result_future = handle.get_result_async()
    ros.wait_until(result_future.done, timeout_wall, 'approach result')
    return result_future.result().result, feedback


def placement_errors(sim: SimNode, walking: WalkingNode) -> tuple[float, float]:
    """Ground truth (TEST ONLY): |valve centre - planned| in the base plane [m], heading error [rad]."""
    planned = walking._approach.plan.valve_in_stance          # valve in the stance base frame, as planned
    p, R = truth_valve_in(sim, names.FRAME_BASE)
    pos = float(np.linalg.norm(p[:2] - planned.center[:2]))
    axis_now, axis_plan = R[:, 2], planned.rotation[:, 2]
    head = math.remainder(math.atan2(axis_now[1], axis_now[0]) - math.atan2(axis_plan[1], axis_plan[0]),
                          2 * math.pi)
    return pos, head


def test_approach_valve_with_ground_truth_valve_data(ros, graph):
    """ValveData here comes from ground truth, published by the test (not perception)."""
    sim, walking, helper, client, pub, states = graph
    bearing = math.radians(20.0)
    # 1.5 m away, 20 deg off the robot's heading, valve facing the robot start; centre at torso height.
    reset(ros, client, valve_xy=(1.5 * math.cos(bearing), 1.5 * math.sin(bearing)),
          stand_height=TORSO_HEIGHT, seed=3)
    TruthValvePublisher(helper, sim)
    started = time.monotonic()
    result, feedback = run_approach(ros, helper, math.pi / 2)
    wall = time.monotonic() - started
    pos_err, head_err = placement_errors(sim, walking)
    print(f'approach: {result.message}; steps {result.steps_taken}, iterations {result.iterations}, '
          f'truth error {pos_err * 1000:.1f} mm / {math.degrees(head_err):.2f} deg, wall {wall:.1f} s')
    assert result.success, result.message
    assert result.outcome == ApproachValve.Result.OUTCOME_SUCCEEDED, result.outcome
    assert pos_err < 0.02 and abs(head_err) < math.radians(3.0)
    assert result.steps_taken >= 10 and result.iterations >= 2
    assert feedback and {f.feedback.phase for f in feedback} >= {'walking'}
    # The 90 deg arc is IK-feasible from where the robot really stands (true valve in the true torso frame).
    p, R = truth_valve_in(sim, names.FRAME_TORSO)
    check = walking._evaluator.evaluate(ValveEstimate(p, R, sim.world.valve.params.radius), math.pi / 2)
    assert check.feasible, check.reason


def test_approach_cancel_stops_and_second_goal_is_rejected(ros, graph):
    """ValveData from ground truth, published by the test (not perception)."""
    sim, walking, helper, client, pub, states = graph
    reset(ros, client, valve_xy=(1.4, 0.0), stand_height=TORSO_HEIGHT, seed=4)
    TruthValvePublisher(helper, sim)
    action = ActionClient(helper, ApproachValve, names.WALK_APPROACH_VALVE)
    ros.wait_until(lambda: action.server_is_ready(), 10.0, 'approach action server')
    invalid = action.send_goal_async(ApproachValve.Goal(rotation_angle=1.0, timeout=-1.0))
    ros.wait_until(invalid.done, 10.0, 'invalid goal response')
    assert not invalid.result().accepted                       # an invalid goal is refused, never started
    feedback: list = []
    goal_future = action.send_goal_async(ApproachValve.Goal(), feedback_callback=feedback.append)
    ros.wait_until(goal_future.done, 10.0, 'goal response')
    handle = goal_future.result()
    assert handle.accepted
    second = action.send_goal_async(ApproachValve.Goal())
    # walking_node rejects it at once (logged), but this test's client shares the one executor with the server,
    # whose execute callback is busy in the stance search (a 90 deg turn: the exhaustive fallback, 1197
    # candidates, 13-17 s under load): the response is processed only after it. As processes it is immediate.
    ros.wait_until(second.done, 60.0, 'second goal response')
    assert not second.result().accepted                       # one approach at a time
    ros.wait_until(lambda: walking._executor.steps_taken >= 2 and walking._executor.state == 'walking', 60.0,
                   'walking toward the stance')
    cancel = handle.cancel_goal_async()
    ros.wait_until(cancel.done, 10.0, 'cancel response')
    result_future = handle.get_result_async()
    ros.wait_until(result_future.done, 10.0, 'canceled result')
    assert result_future.result().status == 5                  # GoalStatus.STATUS_CANCELED
    canceled = result_future.result().result
    assert canceled.outcome == ApproachValve.Result.OUTCOME_CANCELED and canceled.message == 'canceled'
    assert walking._executor.state == 'stopped'
    ros.wait_until(lambda: not sim.world.walker.busy, 5.0, 'base standing')
    p_stop, _ = sim.world.link_pose(names.FRAME_BASE)
    t = sim.world.time
    ros.wait_until(lambda: sim.world.time > t + 1.0, 20.0, '1 s of sim time')
    assert np.linalg.norm(sim.world.link_pose(names.FRAME_BASE)[0][:2] - p_stop[:2]) < 1e-6


def test_steps_are_held_until_the_base_subscribes(ros):
    """A BaseStep published before the base's subscription matched would be lost (reliable, volatile), and so
    would its statuses before the base's status publisher matched: the walk's first step is held and sent
    once the base is matched both ways."""
    from builtin_interfaces.msg import Time
    from coman_valve_msgs.msg import BaseStep, BaseStepStatus
    from rosgraph_msgs.msg import Clock

    walking = ros.add(WalkingNode(context=ros.context))
    helper = ros.make_node('held_step_helper')
    clock = helper.create_publisher(Clock, names.CLOCK, 10)
    pub = helper.create_publisher(FlatWalkCommand, names.WALK_COMMAND, 10)
    ticks = [0]

    def advance(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            ticks[0] += 1
            ns = ticks[0] * 10_000_000            # 10 ms of sim time per 10 ms of wall time
            clock.publish(Clock(clock=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)))
            ros.spin_for(0.01)

    ros.wait_until(lambda: pub.get_subscription_count() > 0, 10.0, 'walking_node subscribed')
    advance(0.3)
    command(pub, 0.10, 0.0, 0.0)
    advance(0.5)
    assert walking._executor.state == 'walking' and len(walking._handover.unsent) == 1
    steps: list[BaseStep] = []
    helper.create_subscription(BaseStep, names.BASE_STEP, steps.append, 10)
    advance(0.5)
    assert not steps and len(walking._handover.unsent) == 1        # statuses could not come back yet
    helper.create_publisher(BaseStepStatus, names.BASE_STEP_STATUS, 10)
    end = time.monotonic() + 10.0
    while not steps and time.monotonic() < end:
        advance(0.05)
    assert steps, 'the held step was never sent'
    assert steps[0].forward > 0.0 and not steps[0].stop and not walking._handover.unsent


def _walking_on_a_test_clock(ros, helper_name: str, extra=lambda helper: None):
    """walking_node and a helper node (``extra(helper)`` adds its other ports) that sets /clock and sends walk
    commands, both matched; returns (walking, the command publisher, ``at(seconds, wall)``: hold the clock)."""
    from rosgraph_msgs.msg import Clock

    walking = ros.add(WalkingNode(context=ros.context))
    helper = ros.make_node(helper_name)
    clock = helper.create_publisher(Clock, names.CLOCK, 10)
    pub = helper.create_publisher(FlatWalkCommand, names.WALK_COMMAND, 10)
    extra(helper)

    def at(seconds: float, wall: float = 0.3) -> None:
        hold_clock_at(ros, clock, seconds, wall)

    ros.wait_until(lambda: pub.get_subscription_count() > 0 and clock.get_subscription_count() > 0, 10.0,
                   'walking_node subscribed')
    return walking, pub, at


def test_time_going_back_stops_the_walk_and_drops_the_valve_estimates(ros):
    """A restarted sim or a replayed bag: the status and approach timeouts counted from a time now in the
    future, and the estimates belong to the old timeline. The walk stops with the reason; estimates are gone."""
    states: list[WalkingState] = []
    walking, pub, at = _walking_on_a_test_clock(
        ros, 'time_back_helper', lambda helper: helper.create_subscription(WalkingState, names.WALK_STATE,
                                                                           states.append, LATCHED))
    at(20.0)
    command(pub, 0.10, 0.0, 0.0)
    at(20.1)
    assert walking._executor.state == 'walking'
    walking._valve = object()                     # an estimate of the old timeline (its content is not read)
    at(2.0)
    assert walking._executor.state == "stopped" and "time went back" in walking._executor.reason
    assert walking._valve is None
    ros.wait_until(lambda: states and 'time went back' in states[-1].reason, 5.0, 'reason in the state')
    # the walk goes on from here on the new timeline
    n = len(states)
    command(pub, 0.10, 0.0, 0.0)
    at(2.6)
    assert walking._executor.state == 'walking' and any(s.state == 'walking' for s in states[n:])


def test_a_pause_of_the_node_is_not_the_base_falling_silent(ros, monkeypatch):
    """A callback that held walking_node for seconds (the approach's stance search: 9.7 s under load) while the
    sim ran on: the next tick sees the clock far ahead of the step it had just sent. The base's statuses of that
    time are still queued, so the walk goes on (it stopped with 'no status for step 1'); a base that really stays
    silent still stops it."""
    from coman_valve_msgs.msg import BaseStep, BaseStepStatus

    from coman_valve_ros.nodes import walking_node
    monkeypatch.setattr(walking_node, 'STEP_HOLD_TIMEOUT', 0.05)    # [s wall] for the first status
    steps: list[BaseStep] = []

    def base(helper) -> None:           # a base that hears the steps and never answers
        helper.create_subscription(BaseStep, names.BASE_STEP, steps.append, 10)
        helper.create_publisher(BaseStepStatus, names.BASE_STEP_STATUS, 10)

    walking, pub, at = _walking_on_a_test_clock(ros, 'pause_helper', base)
    at(20.0)
    command(pub, 0.10, 0.0, 0.0)
    at(20.05)
    ros.wait_until(lambda: steps, 10.0, 'the first step sent')
    assert walking._executor.state == 'walking'
    limit = walking._executor.config.status_timeout + 3.0 * steps[0].duration
    at(20.05 + 2.0 * limit)                # one jump: the node did not tick in between
    assert walking._executor.state == 'walking', walking._executor.reason
    for k in range(1, int(2.0 * limit / 0.1)):     # ticking (0.1 s: 2 tick periods), the base silent: stopped
        at(20.05 + 2.0 * limit + 0.1 * k, wall=0.03)
        if walking._executor.state != 'walking':
            break
    assert walking._executor.state == 'stopped' and 'no status' in walking._executor.reason, (
        walking._executor.state, walking._executor._active, walking._now())


def test_the_status_timeout_counts_from_the_first_status_a_base_sent(ros):
    """Right after start-up the base's first statuses can go to nobody (discovery is not symmetric) while a
    lockstep sim runs the status timeout out in sim time: until a first status of the step came (bounded in wall
    time), silence is not counted. A walk whose base answers late in sim time goes on."""
    from coman_valve_msgs.msg import BaseStep, BaseStepStatus
    from rosgraph_msgs.msg import Clock

    walking = ros.add(WalkingNode(context=ros.context))
    helper = ros.make_node('late_status_helper')
    clock = helper.create_publisher(Clock, names.CLOCK, 10)
    pub = helper.create_publisher(FlatWalkCommand, names.WALK_COMMAND, 10)
    steps: list[BaseStep] = []
    helper.create_subscription(BaseStep, names.BASE_STEP, steps.append, 10)
    status = helper.create_publisher(BaseStepStatus, names.BASE_STEP_STATUS, 10)
    ros.wait_until(lambda: pub.get_subscription_count() > 0 and clock.get_subscription_count() > 0, 10.0,
                   'walking_node subscribed')
    hold_clock_at(ros, clock, 20.0, 0.3)
    command(pub, 0.10, 0.0, 0.0)
    hold_clock_at(ros, clock, 20.05, 0.3)
    ros.wait_until(lambda: steps, 10.0, 'the first step sent')
    limit = walking._executor.config.status_timeout + 3.0 * steps[0].duration
    t = 20.05
    while t < 20.05 + 2.0 * limit:          # a lockstep sim far ahead of the wall clock, the statuses lost
        t += 0.1
        hold_clock_at(ros, clock, t, 0.01)
    assert walking._executor.state == 'walking', walking._executor.reason
    msg = BaseStepStatus(step_id=steps[0].step_id, status=BaseStepStatus.EXECUTING)
    status.publish(msg)
    hold_clock_at(ros, clock, t + 0.1, 0.3)
    assert walking._executor.state == 'walking' and walking._executor.unanswered_step() is None
    for k in range(1, int(2.0 * limit / 0.1)):     # answered once: now silence counts again
        hold_clock_at(ros, clock, t + 0.1 + 0.1 * k, 0.03)
        if walking._executor.state != 'walking':
            break
    assert walking._executor.state == 'stopped' and 'no status' in walking._executor.reason
