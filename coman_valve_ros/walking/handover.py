"""Handing steps over to the walking base across discovery: hold them until the base is matched both ways.

A reliable volatile message published before discovery matched the two ends is lost without a trace, so right
after start-up the first step of a walk (or its statuses) would be lost, and the walk would end on its status
timeout. That timeout is in sim time, which a lockstep sim runs fast while the robot stands, so it counts only
once the steps went out and (see :meth:`StepHandover.awaiting_first_status`) once the base answered one; each
wait is bounded in wall time.

Pure (no rclpy): ``walking_node`` tells it whether the base is matched (its BaseStep subscription and its status
publisher) and the wall time, and publishes what it returns.
"""
from __future__ import annotations

from enum import Enum
from typing import Any


class Handover(Enum):
    """What :meth:`StepHandover.flush` decided."""

    NOTHING = 'nothing'     # no step held
    SENT = 'sent'           # publish the returned steps now
    HELD = 'held'           # the base is not matched: keep holding
    DROPPED = 'dropped'     # held longer than the bound: the steps are dropped


class StepHandover:
    """The steps not sent yet, and how long they (or the first status of the step in flight) have waited."""

    def __init__(self) -> None:
        self.unsent: list[Any] = []
        self._held_since: float | None = None               # [s wall] since when steps are held
        self._unanswered: tuple[int, float] | None = None   # (step id, [s wall] sent) while no status came

    def add(self, step: Any) -> None:
        self.unsent.append(step)

    def flush(self, matched: bool, wall: float, hold_timeout: float) -> tuple[Handover, list[Any]]:
        """The held steps to publish at ``wall`` [s]: all of them once ``matched``; none while not matched for
        at most ``hold_timeout`` [s wall]; after that they are dropped."""
        if not self.unsent:
            self._held_since = None
            return Handover.NOTHING, []
        if not matched:
            if self._held_since is None:
                self._held_since = wall
            if wall - self._held_since <= hold_timeout:
                return Handover.HELD, []
            verdict, steps = Handover.DROPPED, []
        else:
            verdict, steps = Handover.SENT, self.unsent
        self.unsent = []
        self._held_since = None
        return verdict, steps

    def awaiting_first_status(self, step_id: int | None, wall: float, hold_timeout: float) -> bool:
        """Whether the step in flight ``step_id`` (None: no step, or it was answered) still waits for the base's
        first status of it at ``wall`` [s], sent and for at most ``hold_timeout`` [s wall]: its status timeout
        does not count yet. Being matched in this node's graph view is not being matched in the base's: right
        after start-up the base's first statuses can go to nobody."""
        if step_id is None or self.unsent:
            self._unanswered = None
            return False
        if self._unanswered is None or self._unanswered[0] != step_id:
            self._unanswered = (step_id, wall)
        return wall - self._unanswered[1] <= hold_timeout
