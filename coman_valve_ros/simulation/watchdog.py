"""Controller watchdog of the simulated DSP boards (pure, no rclpy, no PyBullet).

A real joint-impedance robot must not keep the last stiff set-point of a controller that died: if the
impedance planner is killed mid-Rotate, its last command may be 800 Nm/rad with a set-point pushing into the
valve. :class:`CommandWatchdog` decides *when* the simulator stops trusting the command stream; the world then
applies a compliant hold (:meth:`ComanWorld.hold_compliant`): q_d = measured q, qd_d = 0, tau_ff = 0,
K = min(K, hold_stiffness), D = hold_damping (gravity stays compensated), so the robot stays where it is,
softly.

Trip rules (only after a first valid command has armed the watchdog: before that the sim holds its initial
posture, as always):

* no valid (accepted) JointImpedanceCommand for ``command_timeout`` seconds of SIM time;
* the command publisher disappeared (a poll saw >= 1 matched publisher before, now 0);
* lockstep only: a tick stayed unanswered for the whole ``lockstep_timeout`` (wall) although a publisher is
  matched (a SIGKILLed process stays "matched" until its DDS lease expires, ~20 s with Fast DDS).

The next valid command stamped after the trip instant (it answers a state published after the trip), from a
matched publisher, clears the trip and is followed as usual (the controller is responsible for not jumping: a
resumed command may raise the stiffness at once). Commands stamped at or before the trip are stale (queued from
a dead publisher, such as one killed right after answering the tick at the trip instant, or a stalled
controller catching up on old joint_states) and are ignored while tripped; so is any command delivered while
no publisher is matched: it was queued by a publisher that is gone, whatever its stamp. (sim_node also keeps
the hold until a command names every held joint.)
"""
from __future__ import annotations

import math
from dataclasses import dataclass


class WatchdogConfigError(ValueError):
    """Invalid watchdog configuration; ``field_name`` and ``value`` say which."""

    def __init__(self, field_name: str, value: float, reason: str) -> None:
        super().__init__(f'watchdog.{field_name} = {value!r}: {reason}')
        self.field_name = field_name
        self.value = value


@dataclass
class WatchdogConfig:
    """``command_timeout`` [s sim] (0 = watchdog off), ``hold_stiffness`` [Nm/rad] (upper bound of the hold
    stiffness of each held joint, then clamped to the joint's bounds), ``hold_damping`` [Nm s/rad] (clamped
    to the joint's bounds)."""

    command_timeout: float = 0.25
    hold_stiffness: float = 40.0
    hold_damping: float = 4.0

    def validate(self) -> None:
        for name in ('command_timeout', 'hold_stiffness', 'hold_damping'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise WatchdogConfigError(name, v, 'must be finite and >= 0')


STATUS_OK = 'ok'
STATUS_DISABLED = 'disabled'
TRIPPED_PREFIX = 'tripped: '


class CommandWatchdog:
    """Tracks the command stream in sim time [s]; :meth:`check` says when to trip (see the module doc)."""

    def __init__(self, config: WatchdogConfig | None = None) -> None:
        self.config = config or WatchdogConfig()
        self.config.validate()
        self.reset()

    def reset(self) -> None:
        """Forget the controller (world reset): disarmed until the next valid command."""
        self.armed = False                  # a valid command arrived since start / reset
        self.tripped = False
        self.reason = ''
        self.trip_time = math.nan           # [s sim] of the last trip
        self.last_command_time = -math.inf  # [s sim] of the last valid command
        self._had_publisher = False         # a poll saw a matched command publisher since arming

    @property
    def enabled(self) -> bool:
        return self.config.command_timeout > 0.0

    @property
    def watching(self) -> bool:
        """True while a trip is possible (enabled, armed, not tripped): only then is :meth:`check` needed."""
        return self.enabled and self.armed and not self.tripped

    def command_accepted(self, t: float) -> bool:
        """A valid command arrived at sim time ``t`` [s]. Returns True if it cleared a trip (resume)."""
        self.last_command_time = t
        self.armed = True
        if self.tripped:
            self.tripped = False
            self.reason = ''
            return True
        return False

    def stale(self, stamp: float, publishers: int | None = None) -> str:
        """While tripped: why a command stamped ``stamp`` [s sim] must not end the hold ('' = it may).
        ``publishers``: matched command publishers when it was delivered (None = not polled).

        Stale: stamped at or before the trip (computed from a state the hold started from: still queued from a
        dead publisher, or a stalled controller catching up), or delivered with no publisher matched (queued by
        one that is gone). The first command from a matched publisher answering a state published after the
        trip ends the hold."""
        if not self.tripped:
            return ''
        if stamp <= self.trip_time + 5e-10:
            return f'stamped {stamp:.3f} s, not after the trip at {self.trip_time:.3f} s'
        if publishers == 0:
            return f'stamped {stamp:.3f} s, but its publisher is gone (no command publisher matched)'
        return ''

    def check(self, t: float, publishers: int | None = None, lockstep_unanswered: float | None = None) -> str:
        """Should the sim trip at sim time ``t`` [s]? ``publishers``: matched command publishers now (None =
        not polled); ``lockstep_unanswered``: the lockstep timeout [s wall] that just expired, if any.
        Returns the reason ('' = no trip) and latches it."""
        if not self.watching:
            return ''
        reason = ''
        if publishers is not None:
            if publishers > 0:
                self._had_publisher = True
            elif self._had_publisher:
                reason = 'joint impedance command publisher gone'
        if not reason and lockstep_unanswered is not None:
            reason = f'lockstep: no joint impedance command answered a tick within {lockstep_unanswered:g} s (wall)'
        timeout = self.config.command_timeout
        if not reason and t - self.last_command_time >= timeout - 1e-9:
            reason = f'no joint impedance command for {timeout:g} s'
        if reason:
            self.tripped, self.reason, self.trip_time = True, reason, t
            self._had_publisher = False     # a resumed controller must be seen again before "gone" counts
        return reason

    def hold_description(self, joints: int) -> str:
        """The warning of a trip that holds ``joints`` commanded joints (after :meth:`check` tripped)."""
        cfg = self.config
        return (f'WATCHDOG tripped at sim time {self.trip_time:.3f} s: {self.reason}. Holding the measured posture '
                f'compliantly (K <= {cfg.hold_stiffness:g} Nm/rad, D {cfg.hold_damping:g} Nm s/rad, gravity '
                f'compensated) on {joints} commanded joints; SoftHands keep their closure. The next valid '
                f'JointImpedanceCommand is followed again.')

    def status(self) -> str:
        """The diagnostic: 'tripped: <reason> (sim time <t> s)', 'disabled' or 'ok'."""
        if self.tripped:
            return f'{TRIPPED_PREFIX}{self.reason} (sim time {self.trip_time:.3f} s)'
        return STATUS_OK if self.enabled else STATUS_DISABLED
