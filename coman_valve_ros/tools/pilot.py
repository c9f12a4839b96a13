"""The pilot's side of the robot: send switch / manipulation / walk commands and read back latched state.

:class:`PilotNode` is used by the pilot CLI (``coman-valve pilot ...``) and by the scenario runner; it talks to
the robot only through the public topics and the ApproachValve action, exactly like a person would with
``ros2 topic pub``. Every wait is bounded: a command whose answer does not come is reported as such.
"""
from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from typing import Any

from rclpy.action import ActionClient
from rclpy.node import Node
from std_msgs.msg import String

from coman_valve_msgs.action import ApproachValve
from coman_valve_msgs.msg import (FlatWalkCommand, ImpedanceState, ManipulationCommand, ManipulationState,
                                  ValveData, WalkingState)
from coman_valve_ros import names
from coman_valve_ros.interfaces import ManipulationCommandWord, WalkingStateName
from coman_valve_ros.manipulation.state_machine import State
from coman_valve_ros.nodes.qos import COMMANDS, STATES

MANIPULATION_COMMANDS = tuple(word.value for word in ManipulationCommandWord)
MANIPULATION_NODE = 'manipulation_node'
#: how long a command waits at most for the node to be there (discovery: a second or two) [s]
DISCOVERY_TIMEOUT = 10.0
#: how long a command waits by default for its answer [s]: a Reach plans its grasp before answering (up to a
#: few seconds with spokes to avoid, on a loaded machine)
ANSWER_TIMEOUT = 30.0
WALKING_NODE = 'walking_node'


class TaskResult(Enum):
    """How a walk or a manipulation motion the pilot waited for ended (nav2_simple_commander's TaskResult, for
    this robot's two modules)."""

    SUCCEEDED = 'succeeded'     # the walk is done (idle, answering a stop); the module is in a state waited for
    REJECTED = 'rejected'       # walking_node refused the walk
    STOPPED = 'stopped'         # stopped from outside: a flatWalk stop, the manipulation switch 'stop' (disabled)
    FAULT = 'fault'             # a safety fault ended the manipulation motion


#: walking_node's answers to a flatWalk command (its WalkingState.state)
WALK_RESULTS = {WalkingStateName.DONE: TaskResult.SUCCEEDED, WalkingStateName.REJECTED: TaskResult.REJECTED,
                WalkingStateName.STOPPED: TaskResult.STOPPED}
#: manipulation states that end every wait: the motion waited for cannot finish from there
MANIPULATION_STOPS = {State.FAULT: TaskResult.FAULT, State.DISABLED: TaskResult.STOPPED}


def walk_result(state: WalkingState | None, stop_command: bool = False) -> TaskResult | None:
    """What walking_node's ``state`` says of the flatWalk command sent (``stop_command``: the all-zero stop, which
    idle answers too); None: no answer in it."""
    if state is None:
        return None
    if stop_command and state.state == WalkingStateName.IDLE:
        return TaskResult.SUCCEEDED
    return WALK_RESULTS.get(state.state)


def manipulation_result(state: ManipulationState | None, awaited: set[str]) -> TaskResult | None:
    """What manipulation_node's ``state`` says of a motion waited for until one of ``awaited`` (state names);
    None: neither there nor stopped yet."""
    if state is None:
        return None
    if state.state in MANIPULATION_STOPS:
        return MANIPULATION_STOPS[state.state]
    return TaskResult.SUCCEEDED if state.state in awaited else None


@dataclass
class CommandOutcome:
    """What happened to one command: ``accepted`` is None when no answer came within the timeout."""

    command: str
    accepted: bool | None
    reason: str
    state: str

    def describe(self) -> str:
        if self.accepted is None:
            return f'{self.command}: no answer from manipulation_node ({self.reason})'
        if self.accepted:
            return f'{self.command}: accepted, state {self.state}'
        return f'{self.command}: REJECTED in state {self.state}: {self.reason}'


class PilotNode(Node):
    """Publishers for the pilot's commands, subscribers keeping the latest state of each module."""

    def __init__(self, node_name: str = 'pilot', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.switch_pub = self.create_publisher(String, names.MANIPULATION_SWITCH, COMMANDS)
        self.command_pub = self.create_publisher(ManipulationCommand, names.MANIPULATION_COMMAND, COMMANDS)
        self.walk_pub = self.create_publisher(FlatWalkCommand, names.WALK_COMMAND, COMMANDS)
        self.manipulation_state: ManipulationState | None = None
        self.walking_state: WalkingState | None = None
        self.walking_updates = 0
        self.valve: ValveData | None = None
        self.impedance: ImpedanceState | None = None
        self.create_subscription(ManipulationState, names.MANIPULATION_STATE, self._on_manipulation, STATES)
        self.create_subscription(WalkingState, names.WALK_STATE, self._on_walking, STATES)
        self.create_subscription(ValveData, names.VALVE_DATA, self._on_valve, 10)
        self.create_subscription(ImpedanceState, names.IMPEDANCE_STATE, self._on_impedance, 10)
        self.approach_client = ActionClient(self, ApproachValve, names.WALK_APPROACH_VALVE)
        # command ids: this pilot's own range (pid-seeded), so two pilots rarely share one; never 0 (= none)
        self._next_id = (os.getpid() * 7919) % 0xFFFF0000 + 1

    # --- subscriptions ---------------------------------------------------------------------------
    def _on_manipulation(self, msg: ManipulationState) -> None:
        self.manipulation_state = msg

    def _on_walking(self, msg: WalkingState) -> None:
        self.walking_state = msg
        self.walking_updates += 1

    def _on_valve(self, msg: ValveData) -> None:
        self.valve = msg

    def _on_impedance(self, msg: ImpedanceState) -> None:
        self.impedance = msg

    # --- commands --------------------------------------------------------------------------------
    def send_switch(self, word: str) -> None:
        if word not in names.MANIPULATION_SWITCH_WORDS:
            raise ValueError(f'switch takes {" or ".join(names.MANIPULATION_SWITCH_WORDS)}, not {word!r}')
        self.switch_pub.publish(String(data=word))

    def send_command(self, command: str, angle: float = 0.0) -> int:
        """Publish a manipulation primitive; ``angle`` [rad] is used by rotate (0 keeps the node's). Returns
        its command_id, which manipulation_node echoes in ManipulationState.last_command_id."""
        if command not in MANIPULATION_COMMANDS:
            raise ValueError(f'unknown command {command!r}; one of {", ".join(MANIPULATION_COMMANDS)}')
        if not math.isfinite(angle):
            raise ValueError(f'rotate angle must be finite, got {angle}')
        command_id, self._next_id = self._next_id, self._next_id % 0xFFFFFFFF + 1
        msg = ManipulationCommand(command=command, angle=float(angle), command_id=command_id)
        msg.header.stamp = self.get_clock().now().to_msg()
        self.command_pub.publish(msg)
        return command_id

    def listened_by(self, publisher: Any, node_name: str) -> bool:
        """Does a node called ``node_name`` subscribe to ``publisher``'s topic? (A recorder or ``ros2 topic
        echo`` matching it is no sign that the node the pilot talks to is there.)"""
        return any(info.node_name == node_name
                   for info in self.get_subscriptions_info_by_topic(publisher.topic_name))

    def send_walk(self, forward: float, lateral: float, rotate: float) -> None:
        """Publish a flatWalk command: forward, lateral [m], rotate [rad]; all zero = stop."""
        values = (forward, lateral, rotate)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f'walk command must be finite, got {values}')
        msg = FlatWalkCommand(forward=float(forward), lateral=float(lateral), rotate=float(rotate))
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = names.FRAME_BASE
        self.walk_pub.publish(msg)


class Pilot:
    """Blocking, bounded helpers on top of a :class:`PilotNode`.

    ``executor``: the executor to spin while waiting, or None when another thread already spins the node
    (then waits just poll the state the callbacks keep up to date). ``watch``: called before every check of
    every wait; what it raises ends the wait (the mission runner's check that its nodes live and its time is
    not up: a node killed mid-wait sends nothing more that a wait could notice).
    """

    def __init__(self, node: PilotNode, executor: Any | None, watch: Callable[[], None] | None = None) -> None:
        self.node = node
        self.executor = executor
        self.watch = watch
        self._param_clients: dict[str, Any] = {}

    def spin_until(self, predicate: Callable[[], Any], timeout_sec: float, watched: bool = True) -> bool:
        """Spin (or poll) until ``predicate()`` is true: True, or False after ``timeout_sec`` [s wall].
        ``watched=False``: without :attr:`watch` (e.g. to let the others run on after a node died)."""
        watch = self.watch if watched else None

        def done() -> bool:
            if watch is not None:
                watch()
            return bool(predicate())

        deadline = time.monotonic() + timeout_sec
        while not done():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            if self.executor is None:
                time.sleep(min(0.02, remaining))
            else:
                self.executor.spin_once(timeout_sec=min(0.05, remaining))
        return True

    def wait_for_manipulation_node(self, timeout_sec: float) -> bool:
        """Until manipulation_node listens to both command topics and its latched state has arrived (the state
        an answer is told from)."""
        node = self.node
        return self.spin_until(lambda: node.manipulation_state is not None
                               and node.listened_by(node.command_pub, MANIPULATION_NODE)
                               and node.listened_by(node.switch_pub, MANIPULATION_NODE), timeout_sec)

    def _await_answer(self, word: str, send, timeout_sec: float) -> CommandOutcome:
        """Send (``send()`` returns the command_id, or 0 for a switch word) and wait for the state answering
        it: the one echoing its command_id; for a switch word, the first one counting one more word received
        that names it."""
        if not self.wait_for_manipulation_node(min(timeout_sec, DISCOVERY_TIMEOUT)):
            return CommandOutcome(word, None, f'{MANIPULATION_NODE} is not there (no subscriber of that name on '
                                  f'{names.MANIPULATION_COMMAND}, or no latched state)', '?')
        received_before = self.node.manipulation_state.commands_received
        command_id = send()

        def answered() -> bool:
            state = self.node.manipulation_state
            if command_id:
                return state.last_command_id == command_id
            return (state.commands_received > received_before and state.last_command == word
                    and state.last_command_id == 0)

        if not self.spin_until(answered, timeout_sec):
            state = self.node.manipulation_state
            return CommandOutcome(word, None, f'no state update within {timeout_sec:.1f} s',
                                  state.state if state else '?')
        state = self.node.manipulation_state
        return CommandOutcome(word, state.last_command_accepted, state.reason, state.state)

    def switch(self, word: str, timeout_sec: float = 5.0) -> CommandOutcome:
        return self._await_answer(word, lambda: self.node.send_switch(word) or 0, timeout_sec)

    def command(self, command: str, angle: float = 0.0, timeout_sec: float = ANSWER_TIMEOUT) -> CommandOutcome:
        return self._await_answer(command, lambda: self.node.send_command(command, angle), timeout_sec)

    def wait_for_state(self, states: set[str], timeout_sec: float, progress=None) -> ManipulationState | None:
        """Spin until the manipulation state is one of ``states`` (or fault/disabled: :data:`MANIPULATION_STOPS`);
        returns it, or None. ``progress()`` is called at every check."""
        def reached() -> bool:
            if progress is not None:
                progress()
            return manipulation_result(self.node.manipulation_state, states) is not None

        return self.node.manipulation_state if self.spin_until(reached, timeout_sec) else None

    def walk(self, forward: float, lateral: float, rotate: float, timeout_sec: float = 60.0) -> WalkingState | None:
        """Send a flatWalk command and wait until walking_node answers it (:func:`walk_result`: done / rejected /
        stopped, idle too for the all-zero stop command). None: no answer within ``timeout_sec``, or walking_node
        not there."""
        # walking_node must listen, and its latched state must have arrived first: else a command can be lost
        # before discovery matched, and that first latched 'idle' would pass for the answer (Monte Carlo seed 7
        # trial 6: 'turn of +20 deg not done (idle: )' 4 s into the mission).
        if not self.spin_until(lambda: self.node.listened_by(self.node.walk_pub, WALKING_NODE)
                               and self.node.walking_state is not None, min(timeout_sec, 10.0)):
            return None
        before = self.node.walking_updates
        self.node.send_walk(forward, lateral, rotate)
        stop_command = forward == lateral == rotate == 0.0

        def finished() -> bool:
            return (self.node.walking_updates > before
                    and walk_result(self.node.walking_state, stop_command) is not None)

        return self.node.walking_state if self.spin_until(finished, timeout_sec) else None

    def approach_valve(self, rotation_angle: float, timeout_sec: float, feedback=None):
        """Run the ApproachValve action; returns its result, or None when no answer came in time."""
        client = self.node.approach_client
        if not self.spin_until(client.server_is_ready, min(timeout_sec, 10.0)):
            return None
        goal = ApproachValve.Goal(rotation_angle=float(rotation_angle), timeout=float(timeout_sec))
        goal_future = client.send_goal_async(goal, feedback_callback=feedback)
        if not self.spin_until(goal_future.done, 10.0):
            return None
        handle = goal_future.result()
        if not handle.accepted:
            return ApproachValve.Result(success=False, message='approach_valve goal rejected by walking_node')
        result_future = handle.get_result_async()
        if not self.spin_until(result_future.done, timeout_sec + 10.0):
            handle.cancel_goal_async()
            return None
        return result_future.result().result

    def set_parameters(self, node_name: str, values: dict[str, Any], timeout_sec: float = 5.0) -> str:
        """Set parameters of another node through its standard ``<node>/set_parameters`` service (what
        ``ros2 param set`` does); returns '' on success, else the reason."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        client = self._param_clients.get(node_name)
        if client is None:
            client = self.node.create_client(SetParameters, f'/{node_name}/set_parameters')
            self._param_clients[node_name] = client
        if not self.spin_until(client.service_is_ready, timeout_sec):
            return f'/{node_name}/set_parameters is not offered'
        request = SetParameters.Request(
            parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
        future = client.call_async(request)
        if not self.spin_until(future.done, timeout_sec):
            return f'/{node_name}/set_parameters: no answer within {timeout_sec:g} s'
        reasons = [r.reason for r in future.result().results if not r.successful]
        return '; '.join(reasons)


def format_manipulation_state(state: ManipulationState | None) -> str:
    if state is None:
        return 'manipulation: no state received (is manipulation_node running?)'
    text = (f'manipulation: state={state.state} enabled={state.enabled} '
            f'last={state.last_command or "-"} ({"accepted" if state.last_command_accepted else "rejected"}) '
            f'turned={math.degrees(state.angle_turned):.1f} deg cycles={state.cycles} '
            f'rotate_angle={math.degrees(state.rotate_angle):.1f} deg')
    if state.reason:
        text += f'\n  reason: {state.reason}'
    return text


def format_valve(valve: ValveData | None) -> str:
    if valve is None:
        return 'valve: no estimate received (is perception_node running?)'
    p = valve.center.position
    return (f'valve: {"confirmed" if valve.confirmed else "unconfirmed"} confidence={valve.confidence:.2f} '
            f'centre=({p.x:.3f}, {p.y:.3f}, {p.z:.3f}) m in {valve.header.frame_id or "?"} '
            f'radius={valve.radius * 1000:.1f} mm inliers={valve.inlier_count} '
            f'residual={valve.fit_residual * 1000:.2f} mm')


def format_walking_state(state: WalkingState | None) -> str:
    if state is None:
        return 'walking: no state received (is walking_node running?)'
    text = f'walking: state={state.state} steps={state.steps_taken}/{state.steps_planned}'
    if state.reason:
        text += f' reason: {state.reason}'
    return text
