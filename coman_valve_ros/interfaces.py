"""The constants of coman_valve_msgs as Python enums, for the pure layers (no rclpy, no message import).

Each enum equals the constants of its ``.msg`` file; ``test/test_interfaces.py`` compares them with the
generated message classes, so an edit to a ``.msg`` that is not made here fails loudly. The node shells and
tools compare with these, never with string literals. ``str`` / ``int`` enums: a member equals its wire value
(``WalkingStateName.DONE == 'done'``), so messages are filled and read without conversion.
"""
from __future__ import annotations

from enum import Enum, IntEnum


class BaseStepStatusCode(IntEnum):
    """``BaseStepStatus.status`` (sim_node's walking base, per step)."""

    ACCEPTED = 0
    EXECUTING = 1
    DONE = 2
    REJECTED = 3
    ABORTED = 4


class WalkingStateName(str, Enum):
    """``WalkingState.state`` (walking_node)."""

    IDLE = 'idle'
    WALKING = 'walking'
    DONE = 'done'
    REJECTED = 'rejected'
    STOPPED = 'stopped'


class ClockMode(str, Enum):
    """sim_node's ``clock_mode`` parameter, latched on ``/coman/sim/clock_mode`` (std_msgs/String: no .msg)."""

    PACED = 'paced'          # real_time_factor x wall time; commands are taken when they come
    LOCKSTEP = 'lockstep'    # every tick waits for the controller's command answering it


class ArmPhase(str, Enum):
    """``ArmTargets.phase`` (manipulation_node -> impedance_planner_node)."""

    HOLD = 'hold'
    REACH = 'reach'
    GRASP = 'grasp'
    ROTATE = 'rotate'
    RELEASE = 'release'
    DISENGAGE = 'disengage'


class ManipulationCommandWord(str, Enum):
    """``ManipulationCommand.command`` (the paper's valveTurnModule commands)."""

    REACH = 'reach'
    GRASP = 'grasp'
    ROTATE = 'rotate'
    RELEASE = 'release'
    DISENGAGE = 'disengage'


class ApproachOutcome(IntEnum):
    """``ApproachValve.Result.outcome``: why an ApproachValve goal ended (``message`` says it in words)."""

    SUCCEEDED = 0           # at the stance, the valve re-observed there
    SUCCEEDED_ON_ODOMETRY = 1   # at the stance, the valve pose dead-reckoned on odometry (no fresh estimate)
    INFEASIBLE = 2          # no stance from which the task is feasible (nothing walked, or stopped there)
    NO_VALVE = 3            # no valve estimate to plan from
    WALK_FAILED = 4         # a step was rejected / aborted, or the base went silent
    TIMEOUT = 5             # the goal's timeout ran out
    CANCELED = 6            # canceled by the client, or stopped by a flatWalk stop
    INVALID_GOAL = 7        # a field of the goal was out of range


def names_of(enum: type[Enum]) -> dict[str, object]:
    """``{MEMBER: value}`` of ``enum`` (what a message class's constants are compared with)."""
    return {m.name: m.value for m in enum}
