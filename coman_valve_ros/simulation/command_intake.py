"""Command intake of the simulated DSP boards (pure: no rclpy, no PyBullet): which JointImpedanceCommand answers
a tick, which one is followed or refused, and when lockstep waits.

sim_node decodes a command, asks :class:`CommandIntake` and acts (sets the command, logs, publishes):

* answers: a command stamped at or before the last published tick answers it (lockstep may advance); one
  stamped ahead of sim time (wall-clock stamps, a bag) answers nothing;
* refused: stamped at or before a ResetWorld (planned for the world before it), or, while the watchdog holds,
  stale (:meth:`CommandWatchdog.stale`), ahead of sim time, or not naming every held joint;
* soft start: the command ending a watchdog hold, and the first command after a start or a ResetWorld, start a
  set-point ramp from the held (fresh) pose (:meth:`CommandIntake.accepted`);
* lockstep gate (:meth:`CommandIntake.lockstep_gate`): after a tick the sim waits for its answer while a
  command publisher is matched, at most ``lockstep_timeout`` wall seconds; a tripped watchdog free-runs.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import Enum

from .watchdog import CommandWatchdog


class Gate(Enum):
    """Lockstep: what the sim does after a tick."""

    ADVANCE = 'advance'         # the tick is answered, or nobody is there to answer it
    WAIT = 'wait'               # a matched controller has not answered yet
    TIMED_OUT = 'timed out'     # it did not answer within lockstep_timeout: advance, and the watchdog holds


@dataclass(frozen=True)
class Refusal:
    """Why a command is not followed: ``kind`` ('reset' | 'stale': also the warning's throttle key), ``text``."""

    kind: str
    text: str


@dataclass(frozen=True)
class Acceptance:
    """A command was followed: ``after_reset`` = the first one for this robot, ``resumed`` = it ended a hold.
    Either starts the soft-start ramp."""

    after_reset: bool
    resumed: bool

    @property
    def ramp(self) -> bool:
        return self.after_reset or self.resumed


class PublisherPoll:
    """A matched-publisher count polled through ``query`` (a graph query) at most every ``period`` [s wall],
    and always while it is 0 (a new controller is noticed at once)."""

    def __init__(self, query: Callable[[], int], period: float = 0.05) -> None:
        self._query = query
        self.period = period
        self._count = 0
        self._checked = -1.0

    def count(self, now: float) -> int:
        """The count at wall time ``now`` [s] (monotonic)."""
        if now - self._checked > self.period or self._count == 0:
            self._count = self._query()
            self._checked = now
        return self._count


class CommandIntake:
    """The command-intake state of one sim: last tick and answer [ns sim], last reset, pending soft start."""

    def __init__(self, watchdog: CommandWatchdog) -> None:
        self.watchdog = watchdog
        self.last_tick_ns: int | None = None   # stamp of the last published tick (None: none yet)
        self.last_cmd_ns = -1                   # newest stamp that answered a tick
        # ResetWorld: sim time of the reset [ns] (commands stamped up to it answered the world before it) and
        # whether the first command for the fresh robot is still to come (it starts with the resume ramp).
        self.reset_ns = -1
        # True from the start too: a sim restarted under running controllers gets their old set-points first
        self.ramp_next_command = True
        self.held_joints: list[str] = []        # the joints the watchdog's last trip holds

    # ------------------------------------------------------------------------------------ events
    def tick(self, stamp_ns: int) -> None:
        """A tick stamped ``stamp_ns`` was published."""
        self.last_tick_ns = stamp_ns

    def world_reset(self, t_ns: int) -> None:
        """The world was rebuilt at sim time ``t_ns`` (sim time goes on across a reset)."""
        self.reset_ns = t_ns
        self.ramp_next_command = True

    def tripped(self, held_joints: Sequence[str]) -> None:
        """The watchdog tripped and holds ``held_joints``."""
        self.held_joints = list(held_joints)

    # ---------------------------------------------------------------------------------- commands
    def answer(self, stamp_ns: int) -> str:
        """Record a command stamped ``stamp_ns`` as the answer to the last tick; '' or, for a command stamped
        ahead of sim time (it answers no tick: lockstep must not advance before sim time gets there), the
        warning."""
        if self.last_tick_ns is None:
            return ''               # no tick published yet: nothing to answer
        if stamp_ns > self.last_tick_ns:
            return (f'JointImpedanceCommand stamped {stamp_ns * 1e-9:.3f} s, ahead of sim time '
                    f'{self.last_tick_ns * 1e-9:.3f} s: does not answer a tick (lockstep waits on); stamp commands '
                    'with the joint_states they answer')
        self.last_cmd_ns = max(self.last_cmd_ns, stamp_ns)   # any answer unblocks the tick
        return ''

    def refusal(self, stamp_ns: int, joint_names: Sequence[str], publishers: Callable[[], int]) -> Refusal | None:
        """None if a command stamped ``stamp_ns`` naming ``joint_names`` may be followed, else why not.
        ``publishers``: the matched command publishers now (a graph query, made only while tripped)."""
        if stamp_ns <= self.reset_ns:
            # Planned for the world before a ResetWorld (queued, or a controller that has not seen the fresh
            # robot yet): it answered that world's tick, but its set-point means nothing for this robot.
            return Refusal('reset', f'ignoring a JointImpedanceCommand stamped {stamp_ns * 1e-9:.3f} s, at or '
                                    f'before the world reset at {self.reset_ns * 1e-9:.3f} s')
        refused = self.resume_refused(stamp_ns, joint_names, publishers) if self.watchdog.tripped else ''
        if refused:
            return Refusal('stale', f'WATCHDOG: ignoring a JointImpedanceCommand {refused} (still holding)')
        return None

    def resume_refused(self, stamp_ns: int, joint_names: Sequence[str], publishers: Callable[[], int]) -> str:
        """While tripped: why this command must not end the hold ('' = it may). Stale (CommandWatchdog.stale),
        stamped ahead of sim time, or not naming every held joint (a command for some of them must not report
        'ok' while the others stay held)."""
        stale = self.watchdog.stale(stamp_ns * 1e-9, publishers())
        if stale:
            return stale
        if self.last_tick_ns is not None and stamp_ns > self.last_tick_ns:
            # answers no tick (wall-clock stamps, a bag): not proof of a controller following this robot
            return f'stamped {stamp_ns * 1e-9:.3f} s, ahead of sim time {self.last_tick_ns * 1e-9:.3f} s'
        missing = [n for n in self.held_joints if n not in joint_names]
        return f'that does not name the held joints {missing}' if missing else ''

    @property
    def needs_held_pose(self) -> bool:
        """The next accepted command starts a ramp: the shell keeps the set-point it replaces."""
        return self.watchdog.tripped or self.ramp_next_command

    def accepted(self, t: float) -> Acceptance:
        """The world took a command at sim time ``t`` [s]."""
        after_reset, self.ramp_next_command = self.ramp_next_command, False
        return Acceptance(after_reset=after_reset, resumed=self.watchdog.command_accepted(t))

    # ---------------------------------------------------------------------------------- lockstep
    def lockstep_gate(self, waited: float, timeout: float, wait_for_controller: bool,
                      controller_ready: Callable[[], bool], command_publishers: Callable[[], int]) -> Gate:
        """After a tick: advance or wait. ``waited`` [s wall] since the last tick, ``timeout`` =
        lockstep_timeout [s wall]; ``wait_for_controller``: before the first tick, wait until
        ``controller_ready()`` (a command publisher and a joint_states subscriber matched);
        ``command_publishers()``: matched command publishers (queried only when it matters)."""
        if self.last_tick_ns is None:
            # Start only once the controller can hear the first tick and answer it.
            return Gate.WAIT if wait_for_controller and not controller_ready() else Gate.ADVANCE
        if self.watchdog.tripped:
            return Gate.ADVANCE     # holding without a controller: free-run until a fresh command answers
        if command_publishers() == 0 or self.last_cmd_ns >= self.last_tick_ns:
            return Gate.ADVANCE
        if waited > timeout:
            return Gate.TIMED_OUT   # the controller is stuck or dead: the watchdog holds
        return Gate.WAIT
