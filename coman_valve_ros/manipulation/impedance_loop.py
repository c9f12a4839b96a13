"""The impedance planner's per-cycle logic (pure, no rclpy): phase profile -> joint impedance, safety, fault latch.

impedance_planner_node is a thin shell around :class:`ImpedanceLoop`; benchmarks drive it directly against the
pure simulator. One :meth:`ImpedanceLoop.cycle` per joint_states sample:

1. the control core's :class:`~coman_valve_ros.core.impedance.ImpedancePlanner` plans both arms: fixed compliant
   stiffness in torso (Eq. (1)) for hold/reach/grasp/release/disengage, the hand-frame profile (Eqs. (2)-(5))
   with the update law (Eq. (6)) for rotate, damping by Eqs. (7)-(8), realized stiffness (Chen & Kao);
2. the joint stiffness is clipped to the per-joint bounds (never outside them, whatever the planner did);
3. safety: the wrist force along hand y or z (the constrained directions during Rotate; low-pass filtered) and
   the joint efforts are compared with their limits; a violation *trips* the loop: from then on it holds the
   measured pose of that instant with the compliant fixed profile and zero velocity, until the manipulation
   module acknowledged the fault (a ``hold`` target) and then commands a new motion.

Eq. (6) gain: ``ImpedanceConfig.c_x_per_s`` is per second of adaptation [N/m per m of e_x per s]; each cycle
applies ``c_x_per_s * dt`` so the behaviour does not depend on the joint_states rate (the paper's per-iteration
gain c_x at 1 kHz is ``c_x_per_s / 1000``).

:meth:`ImpedanceLoop.answer` is what the node calls per joint_states sample (:func:`read_joint_states` validated
it first): one cycle, and the fault fallback when the control core raises (latch the fault, plan the hold, or
give up for this cycle).
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from coman_valve_ros import names
from coman_valve_ros.core import cycle_kernel
from coman_valve_ros.core.errors import CoreError, NonFiniteInput, all_finite
from coman_valve_ros.core.impedance import (K_JOINT_MAX_DEFAULT, K_JOINT_MIN_DEFAULT, ImpedanceConfig, ImpedanceCycle,
                                            ImpedancePlanner)
from coman_valve_ros.core.kinematics import ARMS, DualArmKinematics
from coman_valve_ros.interfaces import ArmPhase

ARM_JOINTS: tuple[str, ...] = (*names.ARM_JOINTS['left'], *names.ARM_JOINTS['right'])
PHASES = tuple(phase.value for phase in ArmPhase)     # ArmTargets.phase values, in the .msg's order
#: joint stiffness bounds per arm joint (shoulder -> wrist) [Nm/rad]: the core's (where they are measured)
K_JOINT_MIN, K_JOINT_MAX = K_JOINT_MIN_DEFAULT, K_JOINT_MAX_DEFAULT
#: longest step a cycle integrates (force filter, Eq. (6)) [s]: 10 cycles at 200 Hz; a longer gap between
#: joint_states is a pause of the loop, not a time to integrate over
MAX_CYCLE_STEP = 0.05
#: after a fault is cleared, how long [s sim] a wrist force still above the limit may decay (the filter's tail of
#: the force that tripped it) without tripping again, as long as it does not rise by FAULT_DECAY_MARGIN [N]
#: above its lowest value since: the ack, release and re-trip cascade counted 4 faults in 40 ms otherwise
FAULT_DECAY_GRACE = 0.25
FAULT_DECAY_MARGIN = 0.5
#: how often the weight below the F/T sensors is recomputed for the contact wrench [s sim]
SENSOR_LOAD_PERIOD = 0.02
#: how far a set-point may lie outside the URDF joint range [rad] (a hold of a measured pose at a limit)
TARGET_POSITION_MARGIN = 0.1
#: a velocity set-point may reach this multiple of the URDF joint speed [-]
TARGET_VELOCITY_FACTOR = 2.0
#: validated ArmTargets name orders -> index into ARM_JOINTS (a sender uses one order; checked once)
_TARGET_ORDERS: dict[tuple[str, ...], np.ndarray] = {}
#: JointPositions name orders -> index of each ARM_JOINTS entry in the message (None: an arm joint is missing)
_STATE_ORDERS: dict[tuple[str, ...], np.ndarray | None] = {}


class JointPositions(NamedTuple):
    """A joint_states sample as it arrives: parallel ``names`` and ``positions`` [rad] (all joints; the arms
    are used). The 1 kHz path of :meth:`ImpedanceLoop.cycle`: no per-sample name -> value dict."""

    names: Sequence[str]
    positions: np.ndarray


class JointSample(NamedTuple):
    """A joint_states sample checked by :func:`read_joint_states`: ``q`` (None when the sample is unusable),
    the arm efforts [Nm] in :data:`ARM_JOINTS` order (None when there is not one per joint), and ``problem``:
    '' or why the sample is dropped (the last command stays)."""

    q: JointPositions | None
    effort: np.ndarray | None
    problem: str


def read_joint_states(joint_names: Sequence[str], position: Sequence[float],
                      effort: Sequence[float]) -> JointSample:
    """Check a joint_states sample before planning: one position per name, every arm joint present, every
    position finite (all joints, not only the arms': the kinematic model reads the waist too, and a NaN there
    is as wrong). Efforts are optional: without one per joint the effort limit is not checked."""
    n = len(joint_names)
    if len(position) != n:
        return JointSample(None, None, f'{n} names but {len(position)} positions')
    idx = arm_index(joint_names)
    if idx is None:
        return JointSample(None, None, f'an arm joint is missing (has {list(joint_names)})')
    positions = np.asarray(position, dtype=float)
    if not all_finite(positions):
        bad = [j for j, v in zip(joint_names, positions.tolist()) if not math.isfinite(v)]
        return JointSample(None, None, f'non-finite positions {bad}')
    arm_effort = np.asarray(effort, dtype=float)[idx] if len(effort) == n else None
    return JointSample(JointPositions(joint_names, positions), arm_effort, '')


class Answer(NamedTuple):
    """What :meth:`ImpedanceLoop.answer` gives for one sample.

    ``command``: the command, or None (nothing commanded yet: answer with a keep-alive; or see ``error``);
    ``fault``: a fault reason to report now (a trip of this cycle, or the latched fault when the hold cannot be
    planned), else None; ``error``: '' or why there is no command at all this cycle (not even a keep-alive: the
    robot keeps its last command, and its watchdog holds compliantly if this lasts)."""

    command: JointCommand | None
    fault: str | None
    error: str


def arm_index(joint_names: Sequence[str]) -> np.ndarray | None:
    """Index of each :data:`ARM_JOINTS` entry in ``joint_names`` (cached per name order), None when an arm
    joint is missing."""
    key = tuple(joint_names)
    try:
        return _STATE_ORDERS[key]
    except KeyError:
        pos = {n: i for i, n in enumerate(key)}
        idx = np.array([pos[j] for j in ARM_JOINTS], dtype=np.intp) if all(j in pos for j in ARM_JOINTS) else None
        if len(_STATE_ORDERS) < 64:
            _STATE_ORDERS[key] = idx
        return idx


class TargetError(ValueError):
    """Arm targets that cannot be used (wrong joints, lengths, NaN, phase); ``field`` names the culprit."""

    def __init__(self, message: str, field: str) -> None:
        super().__init__(message)
        self.field = field


@dataclass(frozen=True)
class Targets:
    """Desired motion of both arms (from ArmTargets), in :data:`ARM_JOINTS` order.

    ``q_d`` [14] [rad], ``qd_d`` [14] [rad/s], ``desired`` {'left'|'right': (p [m], R)} hand poses in torso,
    ``phase`` one of :data:`PHASES`, ``stamp`` [s] sim time received, ``reset`` restart Eq. (6).
    """

    q_d: np.ndarray
    qd_d: np.ndarray
    desired: dict[str, tuple[np.ndarray, np.ndarray]]
    phase: str
    stamp: float
    reset: bool = False

    @staticmethod
    def build(joint_names: list[str], position: list[float], velocity: list[float],
              desired: dict[str, tuple[np.ndarray, np.ndarray]], phase: str, stamp: float,
              reset: bool = False) -> 'Targets':
        """Validated targets from per-name arrays (any order of the 14 arm joints); raises TargetError."""
        n = len(joint_names)
        if len(position) != n or len(velocity) != n:
            raise TargetError(f'array lengths differ (names {n}, position {len(position)}, velocity '
                              f'{len(velocity)})', 'position')
        key = tuple(joint_names)
        order = _TARGET_ORDERS.get(key)
        if order is None:
            if sorted(joint_names) != sorted(ARM_JOINTS):
                raise TargetError(f'joint_names must be the 14 arm joints, got {list(joint_names)}', 'joint_names')
            idx = {j: i for i, j in enumerate(ARM_JOINTS)}
            order = np.array([idx[j] for j in joint_names], dtype=np.intp)
            if len(_TARGET_ORDERS) < 64:
                _TARGET_ORDERS[key] = order
        if phase not in PHASES:
            raise TargetError(f'unknown phase {phase!r} (expected one of {PHASES})', 'phase')
        # 1 kHz path: one fancy-index store per array instead of a Python loop over the names.
        q_d, qd_d = np.empty(14), np.empty(14)
        q_d[order] = np.asarray(position, dtype=float)
        qd_d[order] = np.asarray(velocity, dtype=float)
        # One test over every number (the 1 kHz path); only a failure looks for the culprit.
        (pl, Rl), (pr, Rr) = desired['left'], desired['right']
        if not all_finite(np.concatenate((q_d, qd_d, np.ravel(pl), np.ravel(Rl), np.ravel(pr), np.ravel(Rr)))):
            if not (all_finite(q_d) and all_finite(qd_d)):
                raise TargetError('non-finite joint set-points', 'position')
            bad = next(a for a in ARMS if not all(all_finite(np.asarray(x, dtype=float)) for x in desired[a]))
            raise TargetError(f'non-finite {bad} hand pose', f'{bad}_hand')
        return Targets(q_d, qd_d, desired, phase, stamp, reset)


@dataclass
class SafetyLimits:
    """``wrist_force_limit`` [N] along hand y and z; ``force_filter`` low-pass time constant [s] applied after a
    running median over ``median_window`` samples (the lower middle one while an even number has been taken;
    single-sample contact impulses of the rigid-body simulator, hundreds of N for one step, are not interaction
    forces); ``effort_fraction`` [-] of the URDF effort limit; ``effort_duration`` [s] it must be exceeded;
    ``target_timeout`` [s]: a stale target stream is held, never extrapolated."""

    wrist_force_limit: float = 30.0
    force_filter: float = 0.02
    effort_fraction: float = 0.95
    effort_duration: float = 0.05
    median_window: int = 5
    #: ArmTargets older than this [s] (sim time) are held: the last q_d with zero velocity
    target_timeout: float = 0.5


@dataclass(frozen=True)
class JointCommand:
    """A JointImpedanceCommand for the 14 arm joints (:data:`ARM_JOINTS` order): q_d [rad], qd_d [rad/s],
    K [Nm/rad], D [Nm s/rad]; ``cycle`` = the planner output (None for a keep-alive)."""

    q_d: np.ndarray
    qd_d: np.ndarray
    K: np.ndarray
    D: np.ndarray
    cycle: ImpedanceCycle | None
    phase: str


@dataclass
class LoopStats:
    """Running maxima for benchmarks and tests (reset with :meth:`ImpedanceLoop.reset_stats`)."""

    peak_force_yz: np.ndarray = field(default_factory=lambda: np.zeros((2, 2)))   # filtered [N], arm x (y, z)
    peak_e_x: float = 0.0


class ImpedanceLoop:
    """Per-cycle impedance planning + safety for both arms (see module docstring)."""

    def __init__(self, kin: DualArmKinematics, config: ImpedanceConfig | None = None,
                 limits: SafetyLimits | None = None) -> None:
        """``config``: the planner's (default: :class:`ImpedanceConfig` with the per-joint bounds
        :data:`K_JOINT_MIN`, :data:`K_JOINT_MAX`)."""
        self.kin = kin
        self.config = config if config is not None else ImpedanceConfig(
            k_min=np.array(K_JOINT_MIN), k_max=np.array(K_JOINT_MAX))
        self.limits = limits if limits is not None else SafetyLimits()
        self.planner = ImpedancePlanner(kin, self.config)
        self.k_lo = np.tile(np.broadcast_to(np.asarray(self.config.k_min, float), (7,)), 2)
        self.k_hi = np.tile(np.broadcast_to(np.asarray(self.config.k_max, float), (7,)), 2)
        self.effort_limit = np.concatenate([kin.effort_limits(a) for a in ARMS])
        # Bounds of acceptable set-points (ARM_JOINTS order): the URDF range widened by the margin of a measured
        # hold (the simulated joints overshoot their limits by a few hundredths of a radian), and the URDF speed.
        self.q_lo = np.concatenate([kin.joint_limits(a)[0] for a in ARMS]) - TARGET_POSITION_MARGIN
        self.q_hi = np.concatenate([kin.joint_limits(a)[1] for a in ARMS]) + TARGET_POSITION_MARGIN
        self.qd_max = np.concatenate([kin.velocity_limits(a) for a in ARMS]) * TARGET_VELOCITY_FACTOR
        self.targets: Targets | None = None
        self.fault = ''
        self._fault_q: np.ndarray | None = None
        self._fault_acked = False
        # after a clear: (sim time of the clear [s] or None, lowest filtered |force| per channel since [N])
        self._decay: tuple[float | None, np.ndarray] = (None, np.zeros((2, 2)))
        self._force_filt = np.zeros((2, 2))
        # ring buffer of the last median_window |hand-frame force| samples along y, z [N]: (window, arm, y|z)
        self._force_hist = np.zeros((max(1, self.limits.median_window), 2, 2))
        self._force_n = 0                         # samples taken (the buffer is full from median_window on)
        self._effort_since: float | None = None
        self._t_last: float | None = None
        self._loads: tuple[float, np.ndarray] | None = None   # (sim time [s], kin.sensor_loads() then)
        self._prev_phase = ''
        self.stats = LoopStats()
        self.last_hand_force = np.zeros((2, 3))   # measured wrist force in the hand frames [N]
        self._sense, self._sense_buf = self._compiled_sensing()
        #: the sensing path in use: 'c' (``_sense_kernel.c``) or 'numpy'
        self.sense_backend = 'numpy' if self._sense is None else 'c'

    def _compiled_sensing(self) -> tuple:
        """``(kernel or None, its buffers with their addresses)``: the compiled sensing runs with the
        planner's compiled core, when the arm chains carry their F/T frames and the median window fits."""
        fn = cycle_kernel.load_planner_sense() if self.planner.backend == 'c' else None
        ft = cycle_kernel.pack_ft_frames(self.kin.chains)
        if fn is None or ft is None or len(self._force_hist) > cycle_kernel.SENSE_MAX_WINDOW:
            return None, {}
        out = np.zeros(cycle_kernel.SENSE_OUT_SIZE)
        b = {'chains': cycle_kernel.pack_chains(self.kin.chains), 'ft': ft, 'q': np.zeros(14), 'W': np.zeros((2, 6)),
             'effort': np.zeros(14), 'effort_limit': np.ascontiguousarray(self.effort_limit, dtype=float),
             'hist': self._force_hist, 'filt': self._force_filt, 'J': self.planner.jacobians, 'out': out}
        for k in list(b):
            b[k + '_ptr'] = b[k].ctypes.data
        hw = out[24:36].reshape(2, 6)
        b.update(hands=(out[:6].reshape(2, 3), out[6:24].reshape(2, 3, 3)), fh=out[36:42].reshape(2, 3),
                 hand_wrench={'left': hw[0], 'right': hw[1]}, peak=(None, 0))
        return fn, b

    # ---------------------------------------------------------------------------------- inputs
    def set_targets(self, targets: Targets) -> str | None:
        """New targets. Returns a log line when the fault latch changed (cleared), else None.

        Raises :class:`TargetError` (nothing changes: the targets in force stay, and go stale after
        ``target_timeout``) for a set-point outside the joint range by more than :data:`TARGET_POSITION_MARGIN`
        or faster than :data:`TARGET_VELOCITY_FACTOR` x the URDF speed: the simulator would clamp such a q_d to
        the limit and drive the arm there at the commanded stiffness, or saturate the damping torque. A
        ``hold`` is clipped into those bounds instead (never refused)."""
        targets = self._check_range(targets)
        if targets.reset or (targets.phase == 'rotate' and self._prev_phase != 'rotate'):
            self.planner.reset_adaptation()
        self._prev_phase = targets.phase
        self.targets = targets
        if self.fault:
            # Handshake: manipulation acknowledges with 'hold'; a later motion clears the fault.
            if targets.phase == 'hold':
                self._fault_acked = True
            elif self._fault_acked:
                msg = f'fault cleared by a new {targets.phase} motion (was: {self.fault})'
                self.fault, self._fault_q, self._fault_acked = '', None, False
                self._decay = (self._t_last, self._force_filt.copy())
                return msg
        return None

    def _check_range(self, targets: Targets) -> Targets:
        """``targets``, or raises :class:`TargetError`; a ``hold`` is never refused (manipulation acknowledges a
        fault with one, from a measured pose that may lie past a limit): it is clipped into the bounds."""
        q, qd = targets.q_d, targets.qd_d
        out = (q < self.q_lo) | (q > self.q_hi)
        fast = np.abs(qd) > self.qd_max
        if not (out.any() or fast.any()):
            return targets
        if targets.phase == 'hold':
            return dataclasses.replace(targets, q_d=np.clip(q, self.q_lo, self.q_hi),
                                       qd_d=np.clip(qd, -self.qd_max, self.qd_max))
        if out.any():
            i = int(np.argmax(out))
            raise TargetError(f'{ARM_JOINTS[i]} set-point {q[i]:.3f} rad outside its range [{self.q_lo[i]:.2f}, '
                              f'{self.q_hi[i]:.2f}] rad (URDF limits +- {TARGET_POSITION_MARGIN} rad)', 'position')
        i = int(np.argmax(fast))
        raise TargetError(f'{ARM_JOINTS[i]} velocity set-point {qd[i]:.3f} rad/s above {self.qd_max[i]:.1f} rad/s '
                          f'({TARGET_VELOCITY_FACTOR} x the URDF limit)', 'velocity')

    def reset_stats(self) -> None:
        self.stats = LoopStats()

    def carry_over(self, old: 'ImpedanceLoop') -> None:
        """Take over the running state of ``old`` (the loop this one replaces after a parameter change): the
        targets and the phase memory, the fault latch and its handshake, the wrist force filter and peaks, the
        effort timer, the cycle clock, and Eq. (6)'s k_x (within this loop's [k_rotate[0], k_x_max]). Without
        it a parameter set mid-Rotate restarted k_x at k_rotate[0] and the force filter at zero."""
        self.targets, self._prev_phase = old.targets, old._prev_phase
        self.fault, self._fault_q, self._fault_acked = old.fault, old._fault_q, old._fault_acked
        self._decay = old._decay
        self._force_filt[...] = old._force_filt           # in place: the compiled sensing holds these buffers
        if old._force_hist.shape == self._force_hist.shape:
            self._force_hist[...] = old._force_hist
            self._force_n = old._force_n
        self.last_hand_force[...] = old.last_hand_force
        self._effort_since, self._t_last = old._effort_since, old._t_last
        self.stats = old.stats
        law, prev = self.planner.update_law, old.planner.update_law
        law.k_x = min(max(prev.k_x, law.k_init), law.k_max)
        law.e_x, law.adapting = prev.e_x, prev.adapting

    def restart_clock(self, t: float) -> None:
        """Time went back to ``t`` [s] (a sim reset, a bag loop): the next cycle steps nothing (no filter or
        Eq. (6) step over a negative dt), the effort timer restarts, and the targets count as received now."""
        self._t_last = None
        self._effort_since = None
        if self.targets is not None:
            self.targets = dataclasses.replace(self.targets, stamp=t)

    # ---------------------------------------------------------------------------------- the cycle
    def answer(self, q: Mapping[str, float] | JointPositions, t: float, effort: np.ndarray | None = None,
               wrench_sensor: dict[str, np.ndarray] | None = None) -> Answer:
        """:meth:`cycle` with the fault fallback, for one joint_states sample (arguments as there).

        A planning failure (the control core raising :class:`CoreError`) is a fault like any other: it is
        latched with the measured pose, which this cycle then holds compliantly (planned again without the
        wrench); a fault latched already keeps its reason and pose (it was the cause), and one latched by this
        very cycle's safety check before the planning failed is still reported. If not even the hold plans,
        there is no command this cycle and the latched fault is reported again."""
        latched_before = self.fault
        try:
            cmd, tripped = self.cycle(q, t, effort, wrench_sensor)
        except CoreError as exc:
            reason = f'impedance planning failed: {exc}'
            self.latch_fault(reason, _arm_positions(q))
            tripped = None if latched_before else self.fault
            try:
                cmd, _ = self.cycle(q, t, effort, None)
            except CoreError as again:
                return Answer(None, self.fault,
                              f'SAFETY: {reason}; the hold cannot be planned either ({again}): no command')
        return Answer(cmd, tripped, '')

    def cycle(self, q_by_name: Mapping[str, float] | JointPositions, t: float, effort: np.ndarray | None = None,
              wrench_sensor: dict[str, np.ndarray] | None = None) -> tuple[JointCommand | None, str | None]:
        """One planning cycle at sim time ``t`` [s].

        Args:
            q_by_name: measured joint positions [rad] (all joints of joint_states; the arms are used), as a
                name -> angle mapping or as :class:`JointPositions` (the node's fast path; every arm joint must
                be in it).
            effort: measured efforts [Nm] of :data:`ARM_JOINTS` (or None).
            wrench_sensor: per arm the F/T wrench [N, Nm] in the sensor frame, as the simulator reports it
                (what hand + environment exert on the sensor).
        Returns:
            ``(command or None when nothing is commanded yet, fault reason when this cycle tripped or None)``.
        Raises:
            CoreError (see :meth:`answer` for the fallback), KeyError when an arm joint is missing.
        """
        # A gap in joint_states (a pause of this node, not another timeline) is not integrated: one filter or
        # Eq. (6) step over seconds would throw k_x to k_x_max on one sample.
        dt = 0.0 if self._t_last is None else min(max(0.0, t - self._t_last), MAX_CYCLE_STEP)
        self._t_last = t
        q = self._take_positions(q_by_name)
        both = wrench_sensor is not None and len(wrench_sensor) == 2
        # the phase planned unless this cycle's safety checks trip (then: hold)
        rotate_before = self._phase() == 'rotate'
        if self._sense is not None:
            hands, hand_wrench, tripped = self._sense_compiled(q, t, dt, effort, wrench_sensor if both else None,
                                                               rotate_before)
        else:
            hands, hand_wrench, tripped = self._sense_numpy(q, t, dt, effort, wrench_sensor if both else None)
        phase = self._phase()
        if phase is None:
            return None, tripped
        if hand_wrench is None and both:
            # Core convention (ImpedancePlanner.cycle, geometric_stiffness): the EXTERNAL wrench on the hand. The
            # sensor reports what the hand side exerts on it, i.e. that load itself: no sign change. (Non-finite
            # values raise NonFiniteInput here, as before.)
            hand_wrench = {a: self.kin.sensor_wrench_to_hand(a, wrench_sensor[a]) for a in ARMS}
        if hands is not None and (phase == 'rotate') != rotate_before:
            # this cycle tripped during Rotate: the sensing wrote hand-frame Jacobians, the hold needs torso ones
            J, R = self.planner.jacobians, hands[1]
            J[:, :3], J[:, 3:] = R @ J[:, :3], R @ J[:, 3:]
        return self._plan(phase, t, dt, hand_wrench, hands), tripped

    def _take_positions(self, q_by_name: Mapping[str, float] | JointPositions) -> np.ndarray:
        """Give the kinematics the measured positions; returns the arms' ``[14]`` [rad] (ARM_JOINTS order)."""
        if isinstance(q_by_name, JointPositions):
            idx = arm_index(q_by_name.names)
            if idx is None:
                raise KeyError(f'joint_states lacks arm joints (has {list(q_by_name.names)})')
            positions = np.asarray(q_by_name.positions, dtype=float)
            self.kin.update_positions(q_by_name.names, positions)
            return positions[idx]
        self.kin.update(q_by_name)
        return np.array([q_by_name[j] for j in ARM_JOINTS], dtype=float)

    def _sense_numpy(self, q: np.ndarray, t: float, dt: float, effort: np.ndarray | None,
                     wrench_sensor: dict[str, np.ndarray] | None) -> tuple:
        """The numpy reference of :meth:`_sense_compiled` (same returns; ``hands`` is None: the planner takes
        them from the kinematics): the sensor -> hand re-expression once per cycle, shared by the safety check
        and the planner, then the safety checks."""
        hand_wrench = None
        if wrench_sensor is not None:
            try:
                hand_wrench = self.kin.sensor_wrenches_to_hands(wrench_sensor['left'], wrench_sensor['right'])
            except NonFiniteInput:
                hand_wrench = None      # the safety check skips this cycle; the planner raises
        return None, hand_wrench, self._safety(q, t, dt, effort, hand_wrench)

    def _plan(self, phase: str, t: float, dt: float, hand_wrench: dict[str, np.ndarray] | None,
              hands: tuple | None) -> JointCommand:
        """The command of ``phase``: the fault's hold, or the targets (held with zero velocity once stale),
        planned by the core and clipped to the joint bounds."""
        if self._holding_fault():
            q_d, qd_d, desired = self._fault_q, np.zeros(14), None
        else:
            tg = self.targets
            assert tg is not None
            q_d, qd_d, desired = tg.q_d, tg.qd_d, tg.desired
            if t - tg.stamp > self.limits.target_timeout:
                qd_d = np.zeros(14)   # stale stream: hold the last set-point, never extrapolate
        if hand_wrench is not None and self.config.use_wrench and self.config.contact_wrench_only:
            loads = self._sensor_loads(t)
            hand_wrench = {a: hand_wrench[a] - loads[k] for k, a in enumerate(ARMS)}
        cyc = self.planner.cycle(None, phase, desired, hand_wrench, hands=hands, dt=dt)
        # (np.minimum/np.maximum: the same as np.clip, without its ~5 us of dispatch)
        K = np.minimum(np.maximum(cyc.K_joint.reshape(14), self.k_lo), self.k_hi)
        D = np.minimum(np.maximum(cyc.D_joint.reshape(14), self.config.d_min), self.config.d_max)
        if phase == 'rotate':
            self.stats.peak_e_x = max(self.stats.peak_e_x, float(cyc.e_x))
        return JointCommand(q_d.copy(), qd_d.copy(), K, D, cyc, phase)

    def _sensor_loads(self, t: float) -> np.ndarray:
        """The arms' own weight below the F/T sensors (kin.sensor_loads, [2, 6] [N, Nm]), recomputed every
        SENSOR_LOAD_PERIOD of sim time (it changes with the wrist posture only; one evaluation is ~60 us)."""
        if self._loads is None or not 0.0 <= t - self._loads[0] < SENSOR_LOAD_PERIOD:
            self._loads = (t, self.kin.sensor_loads())
        return self._loads[1]

    def _holding_fault(self) -> bool:
        """A tripped fault holds its pose (until a new motion clears it, see :meth:`set_targets`)."""
        return bool(self.fault) and self._fault_q is not None

    def _phase(self) -> str | None:
        """The phase a cycle plans now: 'hold' while a fault holds, else the targets' (None: nothing yet)."""
        if self._holding_fault():
            return 'hold'
        return None if self.targets is None else self.targets.phase

    def _filter_gain(self, dt: float) -> float:
        """Gain [-] of the wrist force low-pass for a cycle of ``dt`` [s] (1 = no filter, 0 = no step)."""
        tau = self.limits.force_filter
        if tau <= 0.0:
            return 1.0
        # No time step (the first cycle, a repeated stamp): no filter step, or one raw sample (the contact
        # impulses the median is there for) would become the filtered force.
        return min(1.0, dt / tau) if dt > 0.0 else 0.0

    def _sense_compiled(self, q: np.ndarray, t: float, dt: float, effort: np.ndarray | None,
                        wrench_sensor: dict[str, np.ndarray] | None, local: bool) -> tuple:
        """Kinematics, wrench re-expression and the safety checks in one kernel call (``_sense_kernel.c``; the
        reference is the numpy path: :meth:`DualArmKinematics.sensor_wrenches_to_hands`, :meth:`_safety`).

        Returns ``(hands (p [2,3] [m], R [2,3,3]) for the planner, per arm the hand wrench in torso [N, Nm] or
        None when the reading is missing or not finite, fault reason or None)``. The Jacobians are written into
        the planner's buffer, in the hand frame when ``local`` (the phase before this cycle's checks is Rotate).
        """
        lim = self.limits
        b = self._sense_buf
        b['q'][:] = q
        w_ptr = None
        if wrench_sensor is not None:
            W = b['W']
            W[0], W[1] = wrench_sensor['left'], wrench_sensor['right']     # (a shape error raises here)
            w_ptr = b['W_ptr']
        e_ptr = None
        if effort is not None:
            b['effort'][:] = effort
            e_ptr = b['effort_ptr']
        peak = self.stats.peak_force_yz
        if peak is not b['peak'][0]:            # reset_stats: a new LoopStats
            b['peak'] = (peak, peak.ctypes.data)
        flags = self._sense(b['chains_ptr'], b['q_ptr'], local, b['ft_ptr'], w_ptr, b['hist_ptr'],
                            len(self._force_hist), self._force_n, self._filter_gain(dt), lim.wrist_force_limit,
                            b['filt_ptr'],
                            b['peak'][1], e_ptr, b['effort_limit_ptr'], b['J_ptr'], b['out_ptr'])
        hand_wrench = None
        if w_ptr is not None and not flags & 16:
            self._force_n += 1
            self.last_hand_force[...] = b['fh']
            hand_wrench = b['hand_wrench']
        ratio = None if effort is None or flags & 32 else b['out'][42]
        reason = self._verdict(q, t, flags & 15, ratio, int(b['out'][43]), effort)
        return b['hands'], hand_wrench, reason

    def _safety(self, q: np.ndarray, t: float, dt: float, effort: np.ndarray | None,
                hand_wrench: dict[str, np.ndarray] | None) -> str | None:
        """The numpy path of the safety checks. ``hand_wrench``: per arm the finite wrench re-expressed at the
        hand in torso [N, Nm] (or None)."""
        lim = self.limits
        over = 0
        if hand_wrench is not None:
            alpha = self._filter_gain(dt)
            # Hand rotations from the planner's fast path (the planner cycle reuses them for this q).
            Rh = self.kin.hand_rotations()
            # f_hand[k] = Rh[k]^T f_torso[k] = f_torso[k] Rh[k] (a vector-matrix product: np.einsum's parsing
            # costs more than the two products)
            lhf = self.last_hand_force
            np.matmul(hand_wrench['left'][:3], Rh[0], out=lhf[0])
            np.matmul(hand_wrench['right'][:3], Rh[1], out=lhf[1])
            hist = self._force_hist
            np.abs(self.last_hand_force[:, 1:3], out=hist[self._force_n % len(hist)])
            self._force_n += 1
            n = min(self._force_n, len(hist))
            # the middle of the sorted samples, the lower middle one for an even count (the first samples after
            # a start: a spike among two must not pass at half its size)
            med = np.sort(hist[:n], axis=0)[(n - 1) // 2]
            filt = self._force_filt
            filt += alpha * (med - filt)
            np.maximum(self.stats.peak_force_yz, filt, out=self.stats.peak_force_yz)
            over = sum(1 << c for c, v in enumerate(filt.ravel().tolist()) if v > lim.wrist_force_limit)
        ratio, joint = None, -1
        if effort is not None and all_finite(effort):
            r = np.abs(effort) / self.effort_limit
            joint = int(np.argmax(r))
            ratio = float(r[joint])
        return self._verdict(q, t, over, ratio, joint, effort)

    def _verdict(self, q: np.ndarray, t: float, force_over: int, effort_ratio: float | None, effort_joint: int,
                 effort: np.ndarray | None) -> str | None:
        """The safety decision of both paths: ``force_over`` bit mask of the filtered forces above the limit
        (left y, left z, right y, right z), the largest effort ratio [-] (None: no usable efforts) and its joint.
        Trips the loop (holds ``q``) on the first violation; returns its reason, else None."""
        lim = self.limits
        reason = None
        force_over = self._past_decay(t, force_over)
        if force_over:
            c = (force_over & -force_over).bit_length() - 1        # the first channel over the limit
            k, j = divmod(c, 2)
            reason = (f'wrist force {self._force_filt[k, j]:.1f} N along {ARMS[k]} hand {"yz"[j]} exceeds '
                      f'{lim.wrist_force_limit:.1f} N')
        if effort_ratio is not None:
            if effort_ratio > lim.effort_fraction:
                if self._effort_since is None:
                    self._effort_since = t
                if t - self._effort_since >= lim.effort_duration and reason is None:
                    i = effort_joint
                    reason = (f'joint effort {effort[i]:.1f} Nm of {ARM_JOINTS[i]} exceeds '
                              f'{lim.effort_fraction:.2f} x {self.effort_limit[i]:.0f} Nm')
            else:
                self._effort_since = None
        if reason is not None and self.latch_fault(reason, q):
            return reason
        return None

    def _past_decay(self, t: float, force_over: int) -> int:
        """``force_over`` (bit mask: left y, left z, right y, right z) without the channels still decaying after a
        cleared fault: within :data:`FAULT_DECAY_GRACE` of the clear, a filtered force above the limit that has
        not risen more than :data:`FAULT_DECAY_MARGIN` above its lowest value since does not trip again."""
        t_clear, low = self._decay
        if t_clear is None:
            return force_over
        if t - t_clear > FAULT_DECAY_GRACE or t < t_clear:
            self._decay = (None, low)
            return force_over
        f = self._force_filt.ravel()
        lowest = low.ravel()
        np.minimum(lowest, f, out=lowest)
        for c in range(4):
            if force_over >> c & 1 and f[c] <= lowest[c] + FAULT_DECAY_MARGIN:
                force_over &= ~(1 << c)
        return force_over

    def latch_fault(self, reason: str, q: np.ndarray) -> bool:
        """Trip the loop: from now on (this cycle's plan included) it holds ``q`` [14] [rad] (ARM_JOINTS order)
        with the compliant fixed profile until the handshake of :meth:`set_targets` clears it. Returns False
        (nothing changes) when a fault is latched already: the first reason is the cause, later ones are
        consequences."""
        if self.fault:
            return False
        self.fault, self._fault_q, self._fault_acked = reason, np.array(q, dtype=float), False
        return True


def _arm_positions(q: Mapping[str, float] | JointPositions) -> np.ndarray:
    """The ``[14]`` arm positions [rad] (ARM_JOINTS order) of a sample :meth:`ImpedanceLoop.cycle` took."""
    if isinstance(q, JointPositions):
        return np.asarray(q.positions, dtype=float)[arm_index(q.names)]
    return np.array([q[j] for j in ARM_JOINTS], dtype=float)
