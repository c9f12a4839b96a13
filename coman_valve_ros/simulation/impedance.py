"""COMAN-DSP-like joint impedance controller (pure numpy, no PyBullet, no rclpy).

Per joint, at the physics rate (1 kHz):

    tau = K (q_d - q) + D (qd_d - qd) + tau_ff + g(q)        saturated at the joint's effort limit

K [Nm/rad] and D [Nm s/rad] are clamped to per-joint bounds. A command is validated as a whole: one
bad field rejects the whole message (:class:`CommandRejected`) and the last good command is kept.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np


class CommandRejected(ValueError):
    """A joint impedance command was refused; ``reason`` says why, ``joint`` names the culprit if any."""

    def __init__(self, reason: str, joint: str | None = None, field_name: str | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.joint = joint
        self.field_name = field_name


@dataclass
class ImpedanceCommand:
    """One JointImpedanceCommand as numpy arrays. Empty arrays mean "keep" (position, stiffness,
    damping) or "zero" (velocity, effort); otherwise every array has len(names)."""

    names: Sequence[str]
    position: np.ndarray                      # q_d [rad]
    velocity: np.ndarray                      # qd_d [rad/s]
    stiffness: np.ndarray                     # K [Nm/rad]
    damping: np.ndarray                       # D [Nm s/rad]
    effort: np.ndarray                        # tau_ff [Nm]
    stamp: float = 0.0                        # [s] sim time


@dataclass
class ClampReport:
    """What the controller changed while accepting a command (joint names)."""

    stiffness_clamped: list[str] = field(default_factory=list)
    damping_clamped: list[str] = field(default_factory=list)
    position_clamped: list[str] = field(default_factory=list)
    ignored: list[str] = field(default_factory=list)       # accepted names that are not torque-driven

    def any(self) -> bool:
        return bool(self.stiffness_clamped or self.damping_clamped or self.position_clamped)


@dataclass
class JointBounds:
    """Per-joint controller bounds, arrays in the controller's joint order."""

    k_min: np.ndarray       # [Nm/rad]
    k_max: np.ndarray       # [Nm/rad]
    d_min: np.ndarray       # [Nm s/rad]
    d_max: np.ndarray       # [Nm s/rad]
    effort: np.ndarray      # saturation [Nm] (URDF effort limits)
    q_min: np.ndarray       # [rad] URDF position limits (q_d is clamped into them)
    q_max: np.ndarray       # [rad]


class JointImpedanceController:
    """Holds the current set-points of the torque-driven joints and computes their torques.

    ``joints`` are the torque-driven joints (in order). ``accepted_names`` may add joints that are
    valid in a command but not torque-driven here (the kinematic legs): their entries are validated and
    stored, and reported as ``ignored``.
    """

    def __init__(self, joints: Sequence[str], bounds: JointBounds, q_init: np.ndarray,
                 k_init: np.ndarray, d_init: np.ndarray, accepted_names: Sequence[str] = ()) -> None:
        self.joints = tuple(joints)
        self.index = {n: i for i, n in enumerate(self.joints)}
        self.accepted = set(self.joints) | set(accepted_names)
        self.bounds = bounds
        n = len(self.joints)
        #: the command in effect, one row per JointImpedanceCommand array (in its order): q_d [rad],
        #: qd_d [rad/s], k [Nm/rad], d [Nm s/rad], tau_ff [Nm]; the attributes of those names are views of the
        #: rows (updated in place, never rebound), so an accepted command is stored with one assignment
        self.command_state = np.zeros((5, n))
        self.q_d, self.qd_d, self.k, self.d, self.tau_ff = self.command_state
        self.q_d[:] = np.asarray(q_init, dtype=float)
        self.k[:] = np.clip(np.asarray(k_init, dtype=float), bounds.k_min, bounds.k_max)
        self.d[:] = np.clip(np.asarray(d_init, dtype=float), bounds.d_min, bounds.d_max)
        self.tau = np.zeros(n)          # last applied torque [Nm] (the "measured effort")
        self.saturated = np.zeros(n, dtype=bool)
        self.last_stamp = -math.inf
        self._resume_from: np.ndarray | None = None   # soft_resume: held pose the set-point ramps from [rad]
        self._resume_steps = 0
        self._resume_done = 0
        self.commanded = np.zeros(n, dtype=bool)   # named in an accepted command since construction
        self._plans: dict[tuple[str, ...], tuple] = {}   # see _plan

    # -- build: validate a command against the contract --------------------------------------------
    def validate(self, cmd: ImpedanceCommand) -> None:
        """Raise :class:`CommandRejected` unless the whole command is acceptable."""
        names = list(cmd.names)
        if tuple(names) not in self._plans:   # name checks depend on the names only: done once per order
            if not names:
                raise CommandRejected('empty name list')
            if len(set(names)) != len(names):
                dup = sorted({n for n in names if names.count(n) > 1})
                raise CommandRejected(f'duplicate joint names {dup}', joint=dup[0])
            for n in names:
                if n not in self.accepted:
                    raise CommandRejected(f'unknown joint name {n!r}', joint=n)
        for fname in ('position', 'velocity', 'stiffness', 'damping', 'effort'):
            arr = np.asarray(getattr(cmd, fname), dtype=float)
            if arr.size not in (0, len(names)) or arr.ndim > 1:
                raise CommandRejected(f'{fname} has {arr.size} entries for {len(names)} names',
                                      field_name=fname)
            if not arr.size:
                continue
            # (a dot product instead of isfinite + all: NaN/inf propagate; the exact test only when it fails,
            # which also sorts out a huge finite value whose square overflows)
            if not math.isfinite(arr @ arr) and not np.isfinite(arr).all():
                bad = names[int(np.flatnonzero(~np.isfinite(arr))[0])]
                raise CommandRejected(f'{fname} of {bad} is not finite', joint=bad, field_name=fname)
            if fname in ('stiffness', 'damping') and arr.min() < 0.0:
                bad = names[int(np.flatnonzero(arr < 0)[0])]
                raise CommandRejected(f'negative {fname} for {bad}', joint=bad, field_name=fname)

    def _plan(self, names: list[str]) -> tuple:
        """For a validated name order: (positions in the command of the torque-driven joints, their controller
        indices, the ignored names, their bounds (q_min, q_max, k_min, k_max, d_min, d_max), the same as [5, n]
        lower and upper bounds of (position, velocity, stiffness, damping, effort) with velocity and effort
        unbounded); cached (a controller sends one order at 1 kHz)."""
        key = tuple(names)
        plan = self._plans.get(key)
        if plan is None:
            sel = [j for j, n in enumerate(names) if n in self.index]
            idx = np.array([self.index[names[j]] for j in sel], dtype=np.intp)
            b = self.bounds
            # the bounds of these joints, gathered once (fancy indexing per command costs)
            q_lo, q_hi, k_lo, k_hi, d_lo, d_hi = bounds = tuple(
                getattr(b, f)[idx] for f in ('q_min', 'q_max', 'k_min', 'k_max', 'd_min', 'd_max'))
            inf = np.full(len(idx), np.inf)
            plan = (np.array(sel, dtype=np.intp), idx, [n for n in names if n not in self.index], bounds,
                    (np.stack((q_lo, -inf, k_lo, d_lo, -inf)), np.stack((q_hi, inf, k_hi, d_hi, inf))))
            if len(self._plans) < 64:
                self._plans[key] = plan
        return plan

    # -- apply a validated command ----------------------------------------------------------------
    def apply(self, cmd: ImpedanceCommand) -> ClampReport:
        """Validate and take over ``cmd`` (joints not named keep their set-points)."""
        rep = self._apply_full(cmd)
        if rep is not None:
            return rep
        self.validate(cmd)
        rep = ClampReport()
        names = list(cmd.names)
        sel, idx, ignored, (q_lo, q_hi, k_lo, k_hi, d_lo, d_hi), _ = self._plan(names)
        pos, vel, stf, dmp, eff = (np.asarray(getattr(cmd, f), dtype=float)
                                   for f in ('position', 'velocity', 'stiffness', 'damping', 'effort'))
        # One vectorised pass over the named joints (the 1 kHz path; names are unique after validate()).
        rep.ignored.extend(ignored)
        self.commanded[idx] = True

        def clamp(x: np.ndarray, lo: np.ndarray, hi: np.ndarray, clamped: list[str]) -> np.ndarray:
            y = np.minimum(np.maximum(x, lo), hi)
            ch = y != x
            if ch.any():
                clamped.extend(names[j] for j in sel[ch])
            return y
        if pos.size:
            self.q_d[idx] = clamp(pos[sel], q_lo, q_hi, rep.position_clamped)
        self.qd_d[idx] = vel[sel] if vel.size else 0.0
        self.tau_ff[idx] = eff[sel] if eff.size else 0.0
        if stf.size:
            self.k[idx] = clamp(stf[sel], k_lo, k_hi, rep.stiffness_clamped)
        if dmp.size:
            self.d[idx] = clamp(dmp[sel], d_lo, d_hi, rep.damping_clamped)
        self.last_stamp = cmd.stamp
        return rep

    def _apply_full(self, cmd: ImpedanceCommand) -> ClampReport | None:
        """The 1 kHz path of :meth:`apply`, for a command whose five fields all have one entry per name and a
        name order seen before: the five fields checked and clamped as one [5, n] array (a dozen numpy calls
        instead of ~30). Returns None when that does not apply or something is wrong; :meth:`apply` then runs
        the field-by-field path, which names the culprit."""
        names = cmd.names
        plan = self._plans.get(tuple(names))
        if plan is None:
            return None
        n = len(names)
        try:
            M = np.array((cmd.position, cmd.velocity, cmd.stiffness, cmd.damping, cmd.effort), dtype=float)
        except ValueError:          # ragged: some field is empty or of another length
            return None
        if M.shape != (5, n) or not math.isfinite(np.vdot(M, M)) or M[2:4].min() < 0.0:
            return None
        sel, idx, ignored, _, (lo, hi) = plan
        X = M[:, sel]
        Y = np.minimum(np.maximum(X, lo), hi)
        rep = ClampReport()
        rep.ignored.extend(ignored)
        ch = Y != X
        if ch.any():
            for row, clamped in ((0, rep.position_clamped), (2, rep.stiffness_clamped), (3, rep.damping_clamped)):
                if ch[row].any():
                    clamped.extend(names[j] for j in sel[ch[row]])
        self.commanded[idx] = True
        self.command_state[:, idx] = Y
        self.last_stamp = cmd.stamp
        return rep

    def hold(self, q: np.ndarray) -> None:
        """Set q_d to ``q`` (zero velocity and feed-forward), keeping K and D."""
        self.q_d[:] = np.clip(np.asarray(q, dtype=float), self.bounds.q_min, self.bounds.q_max)
        self.qd_d[:] = 0.0
        self.tau_ff[:] = 0.0

    def compliant_hold(self, q: np.ndarray, k_hold: float, d_hold: float,
                       mask: np.ndarray | None = None) -> np.ndarray:
        """Watchdog hold of the joints in ``mask`` (default: :attr:`commanded`): q_d = measured ``q`` [rad]
        (clamped into the URDF limits), qd_d = 0, tau_ff = 0, K = min(K, ``k_hold`` [Nm/rad]) and
        D = ``d_hold`` [Nm s/rad], both clamped to the joint's bounds. Other joints are untouched (never
        commanded: they still hold the initial posture at their default gains). Returns the held mask."""
        m = self.commanded.copy() if mask is None else np.asarray(mask, dtype=bool)
        b = self.bounds
        # A resume ramp still running must not blend the hold set-point back toward the earlier held pose.
        self.soft_resume(q, 0)
        q = np.clip(np.asarray(q, dtype=float), b.q_min, b.q_max)
        self.q_d[m] = q[m]
        self.qd_d[m] = 0.0
        self.tau_ff[m] = 0.0
        self.k[m] = np.clip(np.minimum(self.k, k_hold), b.k_min, b.k_max)[m]
        self.d[m] = np.clip(np.full(len(self.joints), float(d_hold)), b.d_min, b.d_max)[m]
        return m

    def soft_resume(self, q_from: np.ndarray, steps: int) -> None:
        """After a watchdog hold: for the next ``steps`` torque evaluations the set-point moves linearly from
        ``q_from`` [rad] (the held pose) to the commanded q_d, with qd_d and tau_ff scaled alike, so a resumed
        command never snaps the arm to a set-point that moved on while it was held (the DSP's soft start).
        ``steps`` <= 0 cancels it."""
        self._resume_from = np.asarray(q_from, dtype=float).copy() if steps > 0 else None
        self._resume_steps = max(0, int(steps))
        self._resume_done = 0

    def resume_step(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """During a :meth:`soft_resume`: advance it by one torque evaluation and return the blended set-point
        ``(q_d [rad], qd_d [rad/s], tau_ff [Nm])`` to use for it; None when no resume runs (the plain
        command applies). Both torque paths call it once per physics step: :meth:`torque` and the simulator's
        fused law (``ComanWorld.step``)."""
        q_from = self._resume_from
        if q_from is None:
            return None
        self._resume_done += 1
        s = min(1.0, self._resume_done / self._resume_steps)
        if s >= 1.0:
            self._resume_from = None
        return q_from + s * (self.q_d - q_from), s * self.qd_d, s * self.tau_ff

    # -- solve: torques for the current state ----------------------------------------------------
    def torque(self, q: np.ndarray, qd: np.ndarray, gravity: np.ndarray) -> np.ndarray:
        """tau = K (q_d - q) + D (qd_d - qd) + tau_ff + g(q), saturated [Nm] (during a :meth:`soft_resume`,
        with the blended set-point)."""
        blend = self.resume_step()
        if blend is not None:
            q_d, qd_d, tau_ff = blend
            tau = self.k * (q_d - q) + self.d * (qd_d - qd) + tau_ff + gravity
        else:
            tau = self.k * (self.q_d - q) + self.d * (self.qd_d - qd) + self.tau_ff + gravity
        lim = self.bounds.effort
        self.saturated = np.abs(tau) > lim
        self.tau = np.minimum(np.maximum(tau, -lim), lim)
        return self.tau
