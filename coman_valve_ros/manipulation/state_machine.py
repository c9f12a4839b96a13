"""valveTurnModule's state machine (paper Sec. II-C / III-A, Fig. 6) as a pure transition table.

No rclpy here: the manipulation node feeds it the three ports of the paper (switch, command, valve data) plus
"motion finished" and "safety fault" events, and acts on the :class:`Decision` it returns.

States come in IIT-style "-ing / -ed" pairs::

    idle --reach--> reaching --done--> reached --grasp--> grasping --done--> grasped --rotate--> rotating
      --done--> rotated --release--> releasing --done--> released --disengage--> disengaging --done--> disengaged
      --reach--> reaching ...   (repeating the cycle turns the valve further, Fig. 6: "repeated until open")

plus ``disabled`` (after ``stop``: motion halted, the current pose held compliantly) and ``fault`` (a safety limit
tripped: held compliantly, the reason kept). The module starts ``disabled``; ``start`` enables it.

Rules (each rejection carries a human-readable reason):

* Commands are accepted only when enabled, not faulted, no motion is running, and the table below allows them.
* ``stop`` is always accepted (except when already disabled). A motion interrupted by ``stop`` or a fault is
  abandoned: the next ``start`` resumes in the stable state from which that motion was commanded (re-issue the
  command to redo it from the current pose). A fault is acknowledged by ``start`` (or ``stop`` then ``start``).
* Valve data is accepted only while the hands are not in contact with the valve (not grasping / grasped /
  rotating / rotated / releasing, also when that is the state a stop or fault would resume to).
* After a Grasp was stopped, faulted or failed, the hands may be closed on the rim although the state resumed
  in (reached / released) is not a contact state: ``reach`` and ``disengage`` are refused and ``release``
  (opening the hands in place) is allowed until the next motion completes; ``grasp`` may be redone.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from coman_valve_ros.interfaces import ManipulationCommandWord


class State(str, Enum):
    """Manipulation states (the wire names of ManipulationState.state)."""

    IDLE = 'idle'
    REACHING = 'reaching'
    REACHED = 'reached'
    GRASPING = 'grasping'
    GRASPED = 'grasped'
    ROTATING = 'rotating'
    ROTATED = 'rotated'
    RELEASING = 'releasing'
    RELEASED = 'released'
    DISENGAGING = 'disengaging'
    DISENGAGED = 'disengaged'
    DISABLED = 'disabled'
    FAULT = 'fault'


#: Manipulation primitives (the wire names of ManipulationCommand.command)
Command = ManipulationCommandWord


#: (stable state, command) -> motion state. The whole command table: anything else is rejected.
TRANSITIONS: dict[tuple[State, Command], State] = {
    (State.IDLE, Command.REACH): State.REACHING,
    (State.REACHED, Command.REACH): State.REACHING,          # re-plan after new valve data
    (State.REACHED, Command.GRASP): State.GRASPING,
    (State.REACHED, Command.DISENGAGE): State.DISENGAGING,  # back off without grasping
    (State.GRASPED, Command.ROTATE): State.ROTATING,
    (State.GRASPED, Command.RELEASE): State.RELEASING,
    (State.ROTATED, Command.ROTATE): State.ROTATING,        # turn further while still grasped
    (State.ROTATED, Command.RELEASE): State.RELEASING,
    (State.RELEASED, Command.GRASP): State.GRASPING,        # re-grasp
    (State.RELEASED, Command.DISENGAGE): State.DISENGAGING,
    (State.DISENGAGED, Command.REACH): State.REACHING,      # next cycle of Fig. 6
}

#: motion state -> the stable state it ends in when its motion completes.
COMPLETIONS: dict[State, State] = {
    State.REACHING: State.REACHED,
    State.GRASPING: State.GRASPED,
    State.ROTATING: State.ROTATED,
    State.RELEASING: State.RELEASED,
    State.DISENGAGING: State.DISENGAGED,
}

MOTION_STATES: frozenset[State] = frozenset(COMPLETIONS)
STABLE_STATES: frozenset[State] = frozenset(
    {State.IDLE, State.REACHED, State.GRASPED, State.ROTATED, State.RELEASED, State.DISENGAGED})
#: hands (possibly) holding the valve: valve data must not move the targets now.
CONTACT_STATES: frozenset[State] = frozenset(
    {State.GRASPING, State.GRASPED, State.ROTATING, State.ROTATED, State.RELEASING})

#: what the operator most likely has to do first, for rejection messages.
_HINTS: dict[Command, str] = {
    Command.REACH: 'reach starts from idle, reached or disengaged',
    Command.GRASP: 'reach the valve first (grasp needs reached or released)',
    Command.ROTATE: 'grasp the valve first (rotate needs grasped or rotated)',
    Command.RELEASE: 'release needs the valve grasped (grasped or rotated)',
    Command.DISENGAGE: 'disengage needs reached or released (release the valve first)',
}


class StateMachineError(ValueError):
    """An event the state machine cannot interpret (e.g. a completion for a motion that is not running)."""

    def __init__(self, message: str, state: State, event: str) -> None:
        super().__init__(f'{message} (state={state.value}, event={event})')
        self.state = state
        self.event = event


@dataclass(frozen=True)
class Decision:
    """Outcome of one event.

    ``accepted``: whether the event was acted on; ``state``: the state after it; ``reason``: why it was rejected
    (or, for a fault, the fault's reason), empty otherwise; ``motion``: the motion state entered (start the
    corresponding motion) or None; ``halt``: stop any running motion now and hold the current pose compliantly.
    """

    accepted: bool
    state: State
    reason: str = ''
    motion: State | None = None
    halt: bool = False


@dataclass(frozen=True)
class Answer:
    """The last command or switch word, whether it was accepted, and why not (ManipulationState fields)."""

    command: str = ''
    accepted: bool = False
    reason: str = ''


def allowed_commands(state: State) -> tuple[Command, ...]:
    """Commands the table allows in ``state`` (ignoring the enable switch and the rule after an interrupted
    Grasp, :meth:`ValveTurnStateMachine.command`)."""
    return tuple(c for (s, c) in TRANSITIONS if s == state)


class ValveTurnStateMachine:
    """The transition table plus the bookkeeping of ManipulationState (angles [rad], cycles, reasons).

    ``default_rotate_angle`` [rad] is the angle a ``rotate`` with angle 0 turns until the operator re-defines it;
    ``max_rotate_angle`` [rad] bounds |angle| of one Rotate (the grasp plan must stay reachable).
    """

    def __init__(self, default_rotate_angle: float = math.pi / 2, max_rotate_angle: float = math.pi) -> None:
        if not (math.isfinite(default_rotate_angle) and default_rotate_angle != 0.0):
            raise ValueError(f'default_rotate_angle must be finite and non-zero, got {default_rotate_angle}')
        if not (math.isfinite(max_rotate_angle) and max_rotate_angle > 0.0):
            raise ValueError(f'max_rotate_angle must be finite and > 0, got {max_rotate_angle}')
        if abs(default_rotate_angle) > max_rotate_angle:
            raise ValueError(f'|default_rotate_angle| {default_rotate_angle} exceeds max_rotate_angle '
                             f'{max_rotate_angle}')
        self.max_rotate_angle = float(max_rotate_angle)
        self.state: State = State.DISABLED
        self.enabled: bool = False
        self.rotate_angle: float = float(default_rotate_angle)  # [rad] next/current Rotate
        self.angle_turned: float = 0.0      # [rad] commanded valve angle completed by Rotate so far
        self.rotate_progress: float = 0.0   # [rad] of the current Rotate
        self.cycles: int = 0                # completed Reach..Disengage cycles
        self.fault_reason: str = ''
        self.has_valve_data: bool = False
        self._resume: State = State.IDLE    # stable state to resume in after disabled / fault
        self._origin: State | None = None   # stable state the running motion was commanded from
        self._cycle_rotated: bool = False   # a Rotate completed since the last Reach
        # a Grasp was stopped, faulted or failed after it started moving: the hands may be on the rim although the
        # state it resumes in (reached / released) is not a contact state. Until the next motion completes, valve
        # data stays ignored and the arms may not move away (reach, disengage) before a release (see command)
        self._grasp_interrupted: bool = False

    # ---------------------------------------------------------------------------------------- queries
    @property
    def in_motion(self) -> bool:
        """True while a motion primitive runs."""
        return self.state in MOTION_STATES

    def effective_state(self) -> State:
        """The physical situation: the current state, or the one a stop/fault left us in."""
        return self._resume if self.state in (State.DISABLED, State.FAULT) else self.state

    def valve_data_allowed(self) -> tuple[bool, str]:
        """Whether a new valve estimate may replace the one in use now, and why not."""
        s = self.effective_state()
        if s in CONTACT_STATES:
            return False, (f'valve data ignored in state {self.state.value}: the hands are in contact with the '
                           f'valve (grasp/rotate use the estimate they started with)')
        if self._grasp_interrupted:
            return False, ('valve data ignored: a Grasp was interrupted and the hands may still be on the valve '
                           '(until the next motion completes)')
        return True, ''

    def allowed_now(self) -> tuple[Command, ...]:
        """The commands :meth:`command` accepts in the current state (ignoring the enable switch): the table's,
        with the rule after an interrupted Grasp applied."""
        allowed = allowed_commands(self.state)
        if self._grasp_interrupted:
            allowed = tuple(c for c in allowed if c not in (Command.REACH, Command.DISENGAGE))
            allowed += () if Command.RELEASE in allowed else (Command.RELEASE,)
        return allowed

    # ----------------------------------------------------------------------------------------- events
    def switch(self, word: str) -> Decision:
        """The paper's switch port: ``start`` enables (or acknowledges a fault), ``stop`` halts and disables."""
        word = word.strip().lower()
        if word == 'start':
            if self.state == State.FAULT:
                self.fault_reason = ''
                self.enabled = True
                self.state = self._resume
                return Decision(True, self.state)
            if self.enabled:
                return Decision(False, self.state, 'already started')
            self.enabled = True
            self.fault_reason = ''
            self.state = self._resume
            return Decision(True, self.state)
        if word == 'stop':
            if self.state == State.DISABLED:
                return Decision(False, self.state, 'already stopped')
            if self.state in MOTION_STATES:
                self._abandon_motion()
            elif self.state in STABLE_STATES:
                self._resume = self.state
            self.enabled = False
            self.state = State.DISABLED
            return Decision(True, self.state, halt=True)
        return Decision(False, self.state, f"unknown switch word {word!r} (expected 'start' or 'stop')")

    def command(self, name: str, angle: float = 0.0) -> Decision:
        """The paper's command:i port. ``angle`` [rad] re-defines the Rotate angle when non-zero (for ``rotate``
        and ``reach``, whose grasp plan depends on the angle to turn); 0 keeps the current one."""
        try:
            cmd = Command(name.strip().lower())
        except ValueError:
            return Decision(False, self.state, f'unknown command {name!r} (expected one of '
                                               f'{", ".join(c.value for c in Command)})')
        nxt, refused = self._next_state(cmd)
        if not refused:
            refused = self._angle_problem(cmd, angle)
        if not refused and cmd == Command.REACH and not self.has_valve_data:
            refused = 'no confirmed valve data: cannot plan the reach'
        if nxt is None or refused:
            return Decision(False, self.state, refused)
        if cmd in (Command.ROTATE, Command.REACH) and angle != 0.0:
            self.rotate_angle = float(angle)
        self._origin = self.state
        self.state = nxt
        if nxt == State.ROTATING:
            self.rotate_progress = 0.0
        if nxt == State.REACHING:
            self._cycle_rotated = False
        return Decision(True, self.state, motion=nxt)

    def _next_state(self, cmd: Command) -> tuple[State | None, str]:
        """The motion state ``cmd`` enters now, or (None, why not): fault, disabled, busy, the rule after an
        interrupted Grasp, the table."""
        if self.state == State.FAULT:
            return None, f"in fault ({self.fault_reason}); send 'start' on the switch to acknowledge"
        if not self.enabled:
            return None, "manipulation disabled: send 'start' on the switch first"
        if self.state in MOTION_STATES:
            return None, f"busy: {self.state.value} in progress; wait for it to finish or send 'stop'"
        nxt = TRANSITIONS.get((self.state, cmd))
        if self._grasp_interrupted:
            # The fingers may be closed on the rim (the Grasp was stopped or failed while closing): moving the
            # arms away would drag the valve. Only opening the hands in place (release) or grasping again.
            if cmd == Command.RELEASE:
                nxt = State.RELEASING
            elif cmd in (Command.REACH, Command.DISENGAGE):
                return None, (f"command '{cmd.value}' refused: a Grasp was interrupted and the hands may still be "
                              "closed on the rim; send 'release' first (opens them in place) or 'grasp' again")
        if nxt is None:
            allowed = ', '.join(c.value for c in self.allowed_now()) or 'none'
            return None, (f"command '{cmd.value}' not allowed in state '{self.state.value}': {_HINTS[cmd]} "
                          f'(allowed here: {allowed})')
        return nxt, ''

    def _angle_problem(self, cmd: Command, angle: float) -> str:
        """'' or why ``angle`` [rad] cannot go with ``cmd`` (not finite; the Rotate angle above the bound)."""
        if not math.isfinite(angle):
            return f'rotation angle must be finite, got {angle}'
        if cmd in (Command.ROTATE, Command.REACH):
            # angle 0 = the angle defined before, which a lowered max_rotate_angle also bounds
            a = angle if angle != 0.0 else self.rotate_angle
            if abs(a) > self.max_rotate_angle:
                return (f'|rotation angle| {math.degrees(abs(a)):.1f} deg exceeds the limit '
                        f'{math.degrees(self.max_rotate_angle):.1f} deg')
        return ''

    def set_rotate_progress(self, progress: float) -> None:
        """Angle [rad] of the running Rotate completed so far (from the trajectory in execution)."""
        if self.state == State.ROTATING and math.isfinite(progress):
            self.rotate_progress = float(progress)

    def motion_done(self, motion: State) -> Decision:
        """The running ``motion`` finished; raises :class:`StateMachineError` if it is not the one running
        (a late completion after a stop is a caller bug, not an operator error)."""
        if self.state != motion or motion not in MOTION_STATES:
            raise StateMachineError(f'completion of {motion.value} but it is not running', self.state,
                                    f'done:{motion.value}')
        if motion == State.ROTATING:
            self.angle_turned += self.rotate_angle
            self.rotate_progress = self.rotate_angle
            self._cycle_rotated = True
        if motion == State.DISENGAGING and self._cycle_rotated:
            self.cycles += 1
            self._cycle_rotated = False
        self._origin = None
        self._grasp_interrupted = False
        self.state = COMPLETIONS[motion]
        return Decision(True, self.state)

    def motion_failed(self, motion: State, reason: str, moved: bool = True) -> Decision:
        """The running ``motion`` could not be planned or executed (e.g. unreachable target): it is abandoned
        and the state returns to the stable state it was commanded from. Returns a rejection with ``reason``.
        ``moved`` False: it failed before anything moved (refused at planning), so a Grasp leaves no hands on
        the rim behind it."""
        if self.state != motion or motion not in MOTION_STATES:
            raise StateMachineError(f'failure of {motion.value} but it is not running', self.state,
                                    f'failed:{motion.value}')
        self._abandon_motion(moved)
        self.state = self._resume
        return Decision(False, self.state, reason, halt=True)

    def fault(self, reason: str) -> Decision:
        """A safety limit tripped (wrist force, joint effort, an impedance planning failure: the planner's fault
        topic): halt and hold compliantly. A motion that cannot be planned is :meth:`motion_failed`, no fault."""
        if self.state == State.FAULT:
            # Keep the first reason: it is the cause, later ones are consequences.
            return Decision(False, self.state, self.fault_reason, halt=True)
        if self.state in MOTION_STATES:
            self._abandon_motion()
        elif self.state in STABLE_STATES:
            self._resume = self.state
        self.fault_reason = reason or 'unspecified fault'
        self.state = State.FAULT
        return Decision(True, self.state, self.fault_reason, halt=True)

    def set_valve_data(self, valid: bool) -> Decision:
        """A valve estimate arrived; ``valid`` = finite, confirmed, in torso. Accepted only out of contact."""
        ok, reason = self.valve_data_allowed()
        if not ok:
            return Decision(False, self.state, reason)
        if not valid:
            return Decision(False, self.state, 'valve data not usable (not confirmed / invalid)')
        self.has_valve_data = True
        return Decision(True, self.state)

    # -------------------------------------------------------------------------------------- internals
    def _abandon_motion(self, moved: bool = True) -> None:
        origin = self._origin if self._origin is not None else State.IDLE
        if self.state == State.GRASPING and moved:
            self._grasp_interrupted = True
        if self.state == State.ROTATING:
            # The part already turned counts; the next rotate starts from where the hands are.
            self.angle_turned += self.rotate_progress
            if self.rotate_progress != 0.0:
                self._cycle_rotated = True
                origin = State.ROTATED
        self._resume = origin
        self._origin = None
