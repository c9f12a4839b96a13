"""Kinematic base walking for the simulator (pure numpy).

A step request moves the base by a planar displacement (forward, lateral [m], rotate [rad]) expressed
in the base frame at the start of the step. The base follows a quintic (minimum-jerk) profile whose
duration is the requested one, lengthened until the peak velocities and accelerations respect the
limits (quintic: v_peak = 1.875 D / T, a_peak = 5.774 D / T^2). The legs animate a two-phase gait
(left swing, then right swing) that is cosmetic: the feet do not carry the robot (see sim/README.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..interfaces import BaseStepStatusCode as Status

V_PEAK, A_PEAK = 1.875, 5.7735


@dataclass
class WalkerLimits:
    max_linear_velocity: float = 0.25      # [m/s]
    max_linear_acceleration: float = 0.5   # [m/s^2]
    max_angular_velocity: float = 0.6      # [rad/s]
    max_angular_acceleration: float = 1.5  # [rad/s^2]
    max_step_forward: float = 0.5          # [m] per step, |forward|
    max_step_lateral: float = 0.3          # [m]
    max_step_rotate: float = 0.8           # [rad]
    min_step_duration: float = 0.4         # [s]
    max_step_duration: float = 30.0        # [s] requests above are rejected
    gait_lift: float = 0.35                # [rad] hip flexion amplitude of the swing leg


@dataclass
class StepEvent:
    """A status change of a step."""

    step_id: int
    status: Status
    reason: str = ''
    done: tuple[float, float, float] = (0.0, 0.0, 0.0)     # forward, lateral [m], rotate [rad]


@dataclass
class _Active:
    step_id: int
    start: np.ndarray         # x, y, yaw (world)
    delta: np.ndarray         # forward, lateral, rotate (base frame at start)
    duration: float
    t: float = 0.0


@dataclass
class BaseWalker:
    """Base pose (x, y, yaw in world) driven by step requests."""

    limits: WalkerLimits = field(default_factory=WalkerLimits)
    pose: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))       # world vx, vy, yaw rate
    acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))   # world ax, ay, yaw acc
    active: _Active | None = None

    def reset(self, pose: tuple[float, float, float]) -> None:
        self.pose = np.asarray(pose, dtype=float).copy()
        self.velocity = np.zeros(3)
        self.acceleration = np.zeros(3)
        self.active = None

    @property
    def busy(self) -> bool:
        return self.active is not None

    def duration_for(self, forward: float, lateral: float, rotate: float, requested: float) -> float:
        """Step time [s]: ``requested`` lengthened to respect the velocity/acceleration limits."""
        lim = self.limits
        d_lin = math.hypot(forward, lateral)
        d_rot = abs(rotate)
        t = max(requested, lim.min_step_duration,
                V_PEAK * d_lin / lim.max_linear_velocity, math.sqrt(A_PEAK * d_lin / lim.max_linear_acceleration),
                V_PEAK * d_rot / lim.max_angular_velocity, math.sqrt(A_PEAK * d_rot / lim.max_angular_acceleration))
        return t

    def request(self, step_id: int, forward: float, lateral: float, rotate: float, duration: float,
                stop: bool = False) -> list[StepEvent]:
        """Start (or with ``stop`` abort) a step; returns the resulting events."""
        if stop:
            if self.active is None:
                return [StepEvent(step_id, Status.DONE, 'stop while standing')]
            ev = StepEvent(self.active.step_id, Status.ABORTED, f'stopped by step {step_id}', self.done())
            self.active = None
            self.velocity[:] = 0.0
            self.acceleration[:] = 0.0
            return [ev]
        lim = self.limits
        vals = (forward, lateral, rotate, duration)
        if not all(math.isfinite(v) for v in vals):
            return [StepEvent(step_id, Status.REJECTED, 'non-finite field')]
        if self.active is not None:
            return [StepEvent(step_id, Status.REJECTED, f'busy with step {self.active.step_id}')]
        if abs(forward) > lim.max_step_forward or abs(lateral) > lim.max_step_lateral \
                or abs(rotate) > lim.max_step_rotate:
            return [StepEvent(step_id, Status.REJECTED,
                              f'step ({forward:.3f} m, {lateral:.3f} m, {rotate:.3f} rad) exceeds limits '
                              f'({lim.max_step_forward}, {lim.max_step_lateral}, {lim.max_step_rotate})')]
        if duration < 0.0 or duration > lim.max_step_duration:
            return [StepEvent(step_id, Status.REJECTED, f'duration {duration} outside 0..{lim.max_step_duration} s')]
        t = self.duration_for(forward, lateral, rotate, duration)
        self.active = _Active(step_id, self.pose.copy(), np.array([forward, lateral, rotate]), t)
        return [StepEvent(step_id, Status.ACCEPTED)]

    def done(self) -> tuple[float, float, float]:
        """Executed displacement of the active step (base frame at its start)."""
        if self.active is None:
            return (0.0, 0.0, 0.0)
        s = _quintic(self.active.t / self.active.duration)[0]
        return tuple(float(x) for x in s * self.active.delta)

    def update(self, dt: float) -> list[StepEvent]:
        """Advance by ``dt`` [s]; returns a DONE event when a step finishes."""
        a = self.active
        if a is None:
            return []
        a.t = min(a.t + dt, a.duration)
        s, sd, sdd = _quintic(a.t / a.duration)
        c, sn = math.cos(a.start[2]), math.sin(a.start[2])
        dw = np.array([c * a.delta[0] - sn * a.delta[1], sn * a.delta[0] + c * a.delta[1], a.delta[2]])
        self.pose = a.start + s * dw
        self.velocity = sd / a.duration * dw
        self.acceleration = sdd / a.duration ** 2 * dw
        if a.t >= a.duration:
            ev = StepEvent(a.step_id, Status.DONE, '', tuple(float(x) for x in a.delta))
            self.active = None
            self.velocity[:] = 0.0
            self.acceleration[:] = 0.0
            return [ev]
        return []

    def leg_offsets(self) -> dict[str, float]:
        """Gait animation: joint angle offsets [rad] of the swing leg (suffix -> angle, per side)."""
        a = self.active
        out = {}
        if a is None:
            return out
        phase = a.t / a.duration
        side = 'L' if phase < 0.5 else 'R'
        lift = self.limits.gait_lift * math.sin(2.0 * math.pi * (phase % 0.5))
        out[side + 'HipSag'] = -lift
        out[side + 'KneeSag'] = 2.0 * lift
        out[side + 'AnkSag'] = -lift
        return out


def _quintic(tau: float) -> tuple[float, float, float]:
    """Minimum-jerk profile s(tau), ds/dtau, d2s/dtau2 on tau in [0, 1]."""
    tau = min(max(tau, 0.0), 1.0)
    s = tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)
    sd = 30 * tau ** 2 * (1 - tau) ** 2
    sdd = 60 * tau * (1 - tau) * (1 - 2 * tau)
    return s, sd, sdd
