"""Phase motions of valveTurnModule on top of the control core (paper Sec. III-A): pure, no rclpy.

Each primitive becomes a :class:`PhaseMotion`: a timeline of Cartesian segments for both hands (quintic
point-to-point for Reach/Disengage and the Grasp approach, the valve arc of Fig. 4 for Rotate, holds while the
SoftHands close or open) plus the SoftHand synergy set-points. :meth:`PhaseMotion.step` integrates streaming CLIK
(SR inverse + Chan & Dubey null space, :class:`~coman_valve_ros.core.clik.DualArmClik`) on the *desired* joint
configuration ``q_d``, so the compliant arm's lag never feeds back into the equilibrium it is pulled toward - the
impedance (planner node) turns the difference into force.

Joint vectors here are 14 long: left arm then right arm, each in ``names.ARM_JOINTS`` order. Poses are 4x4
homogeneous matrices in torso [m].
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from coman_valve_ros import names
from coman_valve_ros.core import cycle_kernel
from coman_valve_ros.core.clik import ClikGains, DualArmClik, null_space_velocity, sr_inverse
from coman_valve_ros.core.errors import CoreError, ModelError, all_finite
from coman_valve_ros.core.grasp_planner import (GraspGeometry, GraspVariant, grasp_variants,
                                                height_grasp_variant, plan_grasp_geometry)
from coman_valve_ros.core.kinematics import ARMS, DualArmKinematics, axis_angle_matrix
from coman_valve_ros.core.posture import realizable_posture
from coman_valve_ros.core.rotations import quaternion_to_matrix
from coman_valve_ros.core.trajectories import CartesianQuintic, ValveArc, quintic_profile
from coman_valve_ros.interfaces import ArmPhase
from coman_valve_ros.manipulation.state_machine import State

ARM_JOINT_NAMES: tuple[str, ...] = (*names.ARM_JOINTS['left'], *names.ARM_JOINTS['right'])

#: ArmTargets.phase of each motion state
PHASE_OF: dict[State, ArmPhase] = {
    State.REACHING: ArmPhase.REACH, State.GRASPING: ArmPhase.GRASP, State.ROTATING: ArmPhase.ROTATE,
    State.RELEASING: ArmPhase.RELEASE, State.DISENGAGING: ArmPhase.DISENGAGE,
}

Sample = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]   # (p [m], R, v [m/s], w [rad/s])
HandPoses = dict[str, tuple[np.ndarray, np.ndarray]]               # arm -> (p [m], R) in torso


#: a hand pose counts as reachable when CLIK gets within these of it [m], [rad]
REACH_TOL_POS = 0.01
REACH_TOL_ROT = math.radians(5.0)
#: random restarts of each reachability solve, beside the retry from a neutral posture [-]. An unreachable pose
#: costs (1 + restarts) x 100 iterations: with 5, a Reach with spokes to avoid planned for 10-90 s under load (the
#: pilot gave up, a re-grasp held the control loop for a minute); 1 chose the same grasps in 12 of 12 sampled
#: valve poses and spoke patterns (0 changed 2), 7x faster
REACH_RESTARTS = 1
#: a Rotate whose arc end is not reachable turns the largest of these fractions of its angle that is [-]
ROTATE_FRACTIONS = (0.9, 0.8, 0.7, 0.6, 0.5)
#: grasp candidates checked together (one vectorised CLIK solve per arm and check): the best one alone first
#: (usually reachable), then this many at once, since an unreachable candidate costs every iteration and
#: restart of the solver and a batch of them costs about what one does (spokes at the nominal grasp: 7 s one
#: by one, 2.7 s in batches of 12; 1 or 32 at once cost more) [-]
GRASP_CANDIDATE_BATCH = 12


class MotionPlanningError(RuntimeError):
    """A phase motion cannot be planned or continued (unreachable pose, missing valve data, NaN).

    Attributes: ``motion`` (the motion state), ``detail`` (text), ``data`` (dict of the offending values).
    """

    def __init__(self, motion: State, detail: str, **data: object) -> None:
        super().__init__(f'{motion.value}: {detail}' + (f' {data!r}' if data else ''))
        self.motion = motion
        self.detail = detail
        self.data = data


@dataclass(frozen=True)
class ValveEstimate:
    """The valve in torso: ``center [3]`` [m], ``R [3,3]`` (z = rotation axis, out of the face toward the robot),
    ``radius`` [m], ``spokes``: the spoke directions perception saw, about z from R's x [rad] (() = unseen)."""

    center: np.ndarray
    R: np.ndarray
    radius: float
    spokes: tuple[float, ...] = ()


def _unreachable(motion: State, what: str, errors: Mapping[str, tuple[float, float]]) -> MotionPlanningError:
    """The error for hand poses ``what`` that CLIK missed: ``errors`` = arm -> (pos_err [m], rot_err [rad])."""
    bad = sorted(errors)
    return MotionPlanningError(motion, f'{what} not reachable by the {"/".join(bad)} arm',
                               pos_err={a: round(errors[a][0], 4) for a in bad},
                               rot_err_deg={a: round(math.degrees(errors[a][1]), 1) for a in bad})


def _unreachable_text(motion: State, what: str, errors: Mapping[str, tuple[float, float]]) -> str:
    return str(_unreachable(motion, what, errors))


def valve_estimate(position: np.ndarray, quaternion_xyzw: np.ndarray, radius: float,
                   spokes: Sequence[float] = ()) -> ValveEstimate:
    """Validated :class:`ValveEstimate` from a pose (position [m], quaternion x y z w), radius [m] and the
    perceived spoke directions [rad] (see :class:`ValveEstimate`)."""
    p = np.asarray(position, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f'valve centre must be 3 finite numbers, got {p.tolist()}')
    if not (math.isfinite(radius) and radius > 0.0):
        raise ValueError(f'valve radius must be finite and > 0, got {radius}')
    spokes = tuple(float(a) for a in spokes)
    if not all(math.isfinite(a) for a in spokes):
        raise ValueError(f'spoke angles must be finite, got {list(spokes)}')
    return ValveEstimate(p, quaternion_to_matrix(*quaternion_xyzw), float(radius), spokes)


def homogeneous(p: np.ndarray, R: np.ndarray) -> np.ndarray:
    """4x4 pose from position [m] and rotation."""
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


@dataclass
class MotionConfig:
    """Timing and geometry of the phase motions (the defaults of manipulation_node's parameters).

    Attributes:
        reach_speed: mean Cartesian hand speed of Reach/Disengage quintics [m/s].
        reach_min_duration: shortest Reach/Disengage [s].
        pregrasp_offset: pre-grasp standoff from the rim along -approach (hand -z) [m].
        approach_duration: Grasp, approach from pre-grasp to grasp pose [s].
        close_duration: Grasp, SoftHand closing ramp [s].
        grasp_settle: Grasp, wait after closing before grasped [s].
        grasp_closure: SoftHand synergy set-point when grasped [0..1].
        rotate_speed: mean valve angular speed of Rotate [rad/s].
        rotate_settle: Rotate, hold at the arc end before rotated (Eq. (6) keeps adapting) [s].
        open_duration: Release, SoftHand opening ramp [s].
        release_settle: Release, wait after opening [s].
        disengage_retreat: Disengage, retreat from the rim along -approach [m].
        clik_gain: streaming CLIK task-error gain [1/s].
        null_gain: Chan & Dubey joint-limit gradient gain in the CLIK null space [rad^2/s].
        null_max: clamp of that null-space joint velocity [rad/s].
        posture_gain: Rotate: pull of the CLIK null space towards the arm posture that best realizes
            ``posture_stiffness`` (core/posture.py, chosen when the Rotate is planned) [1/s]; 0 = off.
        posture_stiffness: the hand-frame stiffness diagonal that posture is chosen for [N/m x3, Nm/rad x3]
            (the Rotate profile with k_x where Eq. (6) takes it at the default friction).
        grasp_squeeze: how far past the rim centre line the approach ends along hand z [m] (< 0: stop short, the
            closing fingers pull the hand onto the tube).
        min_elbow_bend: Reach first bends an elbow straighter than this [rad] ...
        preshape_elbow: ... to this elbow angle [rad] ...
        preshape_duration: ... in this time [s] (joint space: CLIK cannot leave the stretched-arm singularity
            along the arm).
        arc_centering: fraction of the planned rotation the grasp points are moved back (0.5 = arc centred on
            3/9 o'clock, 0 = start there) [-].
        grasp_pitch: hand tilt about its y axis at the grasp (see :func:`plan_grasp_geometry`) [rad].
        follow_while_closing: while the SoftHands close (and settle) the joint set-point follows the measured
            arm, so the impedance does not fight the hand being dragged onto the rim.
        approach_contact_force: a change of the wrist force along hand y or z larger than this during the Grasp
            approach means the fingers hit something before the rim (a spoke): re-grasp [N]
            (:class:`~coman_valve_ros.manipulation.grasp_monitor.GraspMonitor`).
        regrasp_shift: how far along the rim a re-grasp without a felt obstacle moves the grasp points [rad].
        max_regrasps: re-grasps before a Grasp gives up [-].
        spoke_clearance: grasp points keep this angle from every remembered spoke (spoke memory: where a blocked
            approach felt an obstacle, valve body frame, advanced by the measured turn since) [rad].
        max_grasp_shift: largest shift of the grasp points along the rim from the nominal plan to clear the
            spokes, with the whole Rotate arc reachable [rad] ...
        grasp_shift_step: ... tried in steps of this, smallest shift first [rad].
        approach_closure: SoftHand pre-shape during Reach and the Grasp approach (fingers nearly straight, not
            splayed, tips not yet curled in: the narrowest envelope that still clears the rim tube) [0..1].
        start_from_measured: Rotate, Release and Disengage start from the measured arm pose (no pre-load).
        reach_standoff: Reach passes through the pre-grasp pose moved this much further back first [m].
        adapt_grasp_to_height: grasp points and approach adapted to the valve height
            (:func:`height_grasp_variant`, with :func:`grasp_variants` as fallbacks); off = always 9/3 o'clock.
        backend: numeric path of the streaming CLIK steps: 'auto' (the compiled kernel of ``_clik_kernel.c`` if
            built, else numpy), 'c' (raises :class:`~coman_valve_ros.core.errors.ModelError` if not built) or
            'numpy' (the reference).
    """

    reach_speed: float = 0.12
    reach_min_duration: float = 1.5
    pregrasp_offset: float = 0.08
    approach_duration: float = 1.5
    close_duration: float = 1.0
    grasp_settle: float = 0.5
    grasp_closure: float = 1.0
    rotate_speed: float = 0.5
    rotate_settle: float = 2.0
    open_duration: float = 0.8
    release_settle: float = 0.3
    disengage_retreat: float = 0.12
    clik_gain: float = 20.0
    null_gain: float = 0.5
    null_max: float = 0.5
    posture_gain: float = 1.0
    posture_stiffness: tuple[float, ...] = (1000.0, 100.0, 100.0, 50.0, 50.0, 50.0)
    grasp_squeeze: float = -0.008
    min_elbow_bend: float = 0.3
    preshape_elbow: float = -0.6
    preshape_duration: float = 1.0
    arc_centering: float = 0.5
    grasp_pitch: float = 0.17
    follow_while_closing: bool = True
    approach_contact_force: float = 6.0
    regrasp_shift: float = math.radians(15.0)
    max_regrasps: int = 2
    spoke_clearance: float = math.radians(25.0)
    max_grasp_shift: float = math.radians(35.0)
    grasp_shift_step: float = math.radians(5.0)
    approach_closure: float = 0.15
    start_from_measured: bool = True
    reach_standoff: float = 0.08
    adapt_grasp_to_height: bool = True
    backend: str = 'auto'


@dataclass
class Segment:
    """One piece of a phase timeline: ``duration`` [s], hand ``sampler(t) -> {'left': Sample, 'right': ...}``
    (local time), SoftHand set-points ``closure(t) -> (left, right)`` and valve ``progress(t)`` [rad]."""

    duration: float
    sampler: Callable[[float], Mapping[str, Sample]]
    closure: Callable[[float], tuple[float, float]]
    progress: Callable[[float], float] = field(default=lambda t: 0.0)
    #: joint-space segment: ``joint(t) -> (q [14] [rad], qd [14] [rad/s])`` replaces CLIK (``sampler`` = its FK)
    joint: Callable[[float], tuple[np.ndarray, np.ndarray]] | None = None
    #: the set-point follows the measured arm (when :meth:`PhaseMotion.step` is given it)
    follow: bool = False
    #: the same hand timeline as ``cvr_sample_targets``' parameter block (:func:`quintic_block`,
    #: :func:`hold_block`, :meth:`_RigidArc.block`), for the compiled 1 kHz path; None: sampled in Python
    block: np.ndarray | None = None
    block_ptr: int = field(default=0, init=False, repr=False)   # its address, taken once

    def __post_init__(self) -> None:
        if self.block is not None:
            self.block = np.ascontiguousarray(self.block, dtype=float)
            self.block_ptr = self.block.ctypes.data


def quintic_block(trajs: Mapping[str, CartesianQuintic]) -> np.ndarray:
    """``cvr_sample_targets`` block (kind 1) of a quintic per arm: T, p0, p1 - p0, R0, log(R0^T R1)."""
    return np.concatenate([[1.0]] + [np.concatenate(([trajs[a].T], trajs[a].p0, trajs[a].p1 - trajs[a].p0,
                                                      trajs[a].R0.ravel(), trajs[a]._axis_angle)) for a in ARMS])


def hold_block(poses: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """``cvr_sample_targets`` block of a hold of both hands at ``poses`` (a quintic that does not move)."""
    z = np.zeros(3)
    return np.concatenate([[1.0]] + [np.concatenate(([1.0], poses[a][0], z, np.asarray(poses[a][1]).ravel(), z))
                                     for a in ARMS])


def _hold_segment(duration: float, poses: Mapping[str, tuple[np.ndarray, np.ndarray]],
                  closure: Callable[[float], tuple[float, float]], progress: Callable[[float], float] | None = None,
                  follow: bool = False) -> Segment:
    """Both hands held at ``poses`` for ``duration`` [s]."""
    return Segment(duration, lambda t, f=poses: {a: _hold(*f[a]) for a in ARMS}, closure,
                   progress if progress is not None else (lambda t: 0.0), follow=follow, block=hold_block(poses))


@dataclass(frozen=True)
class ArmSetpoint:
    """What :meth:`PhaseMotion.step` streams: ``q_d``/``qd_d`` [14] [rad, rad/s], desired hand poses
    ``left``/``right`` (4x4, torso), SoftHand ``closure`` (left, right) [0..1], valve ``progress`` [rad]."""

    q_d: np.ndarray
    qd_d: np.ndarray
    left: np.ndarray
    right: np.ndarray
    closure: tuple[float, float]
    progress: float


def _hold(p: np.ndarray, R: np.ndarray) -> Sample:
    return p, R, np.zeros(3), np.zeros(3)


def _ramp(a: float, b: float, T: float) -> Callable[[float], float]:
    """Smooth (quintic) ramp from a to b over T [s]."""
    def f(t: float) -> float:
        tau = min(max(t / T, 0.0), 1.0) if T > 0 else 1.0
        return a + (b - a) * tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)
    return f


class PhaseMotion:
    """A running primitive: a timeline of :class:`Segment` and the CLIK-integrated joint set-point."""

    def __init__(self, state: State, segments: list[Segment], q_d0: np.ndarray, clik: DualArmClik,
                 compiled: CompiledClikStep | None = None, posture: np.ndarray | None = None) -> None:
        if not segments:
            raise MotionPlanningError(state, 'empty motion')
        self.state = state
        self.phase: ArmPhase = PHASE_OF[state]
        self.segments = segments
        self.duration = float(sum(s.duration for s in segments))
        self._clik = clik
        self._compiled = compiled
        #: numeric path of the CLIK steps: 'c' (:class:`CompiledClikStep`) or 'numpy'
        self.backend = 'numpy' if compiled is None else 'c'
        #: per-arm limits stacked [2, 7] for the batched CLIK: (lower [rad], upper [rad], |qdot| max [rad/s])
        self._limits = (np.stack([clik.limits[a][0] for a in ARMS]), np.stack([clik.limits[a][1] for a in ARMS]),
                        np.stack([clik.qdot_max[a] for a in ARMS]))
        self._q = {'left': np.array(q_d0[:7], float), 'right': np.array(q_d0[7:], float)}
        #: the preferred arm posture [2, 7] [rad] the CLIK's null-space motion is pulled towards, or None
        self.posture = None if posture is None else np.asarray(posture, float).reshape(2, 7)
        self._t_last: float | None = None
        self._reset_flag = state == State.ROTATING
        self._approach_index: int | None = None    # Grasp: index of the approach segment (set_approach_segment)
        self.rotation: float | None = None          # Rotate: the valve rotation it turns [rad] (set by the planner)
        self.final: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        last = segments[-1].sampler(segments[-1].duration)
        self.final = {a: (last[a][0].copy(), last[a][1].copy()) for a in ARMS}

    def _locate(self, t: float) -> tuple[Segment, float, float]:
        """(segment, local time, progress offset of earlier segments) at phase time ``t`` [s]."""
        t0 = 0.0
        for seg in self.segments:
            if t < t0 + seg.duration:
                return seg, max(0.0, t - t0), 0.0
            t0 += seg.duration
        seg = self.segments[-1]
        return seg, seg.duration, 0.0

    def targets(self, t: float) -> tuple[dict[str, Sample], tuple[float, float], float]:
        """Hand targets, SoftHand set-points and valve progress [rad] at phase time ``t`` [s]."""
        seg, tl, _ = self._locate(t)
        return dict(seg.sampler(tl)), seg.closure(tl), float(seg.progress(tl))

    def step(self, t: float, q_meas: np.ndarray | None = None) -> ArmSetpoint:
        """Advance CLIK to phase time ``t`` [s] (first call: integrate nothing) and return the set-point.
        ``q_meas`` [14] [rad]: the measured arm, used by ``follow`` segments."""
        seg, tl, _ = self._locate(t)
        dt = 0.0 if self._t_last is None else max(0.0, t - self._t_last)
        self._t_last = t
        if seg.follow and q_meas is not None and all_finite(np.asarray(q_meas, float)):
            q = np.asarray(q_meas, float).copy()
            self._q = {'left': q[:7].copy(), 'right': q[7:].copy()}
            P, Rs, _ = self._fk_both(q)
            self.final = {a: (P[k].copy(), Rs[k].copy()) for k, a in enumerate(ARMS)}
            return ArmSetpoint(q, np.zeros(14), homogeneous(P[0], Rs[0]), homogeneous(P[1], Rs[1]),
                               seg.closure(tl), float(seg.progress(tl)))
        if seg.joint is not None:
            q, qd = seg.joint(tl)
            self._q = {'left': q[:7].copy(), 'right': q[7:].copy()}
            # The segment's sampler is this FK too, but on the numpy chains (~10x slower than Pinocchio's).
            P, Rs, _ = self._fk_both(q)
            return ArmSetpoint(q.copy(), qd.copy(), homogeneous(P[0], Rs[0]), homogeneous(P[1], Rs[1]),
                               seg.closure(tl), float(seg.progress(tl)))
        if self._compiled is not None:
            return self._step_compiled(seg, tl, dt)
        tgt, closure, progress = seg.sampler(tl), seg.closure(tl), float(seg.progress(tl))
        tl_, tr_ = tgt['left'], tgt['right']
        kin = self._clik.kin
        kin.set_arm_q('left', self._q['left'])
        kin.set_arm_q('right', self._q['right'])
        fk = kin.hands()
        p_d, R_d = np.stack((tl_[0], tr_[0])), np.stack((tl_[1], tr_[1]))
        if not (np.all(np.isfinite(p_d)) and np.all(np.isfinite(R_d))):
            a = 'left' if not (np.all(np.isfinite(p_d[0])) and np.all(np.isfinite(R_d[0]))) else 'right'
            raise MotionPlanningError(self.state, f'non-finite {a} hand target')
        twist = np.stack((np.concatenate((tl_[2], tl_[3])), np.concatenate((tr_[2], tr_[3]))))
        q2 = np.stack((self._q['left'], self._q['right']))
        lo, hi, qd_max = self._limits
        qdot = clamped_clik_velocity_both(self._clik.gains, q2, fk, p_d, R_d, twist, dt, lo, hi, qd_max, self.posture)
        q2 = np.clip(q2 + dt * qdot, lo, hi)
        self._q = {'left': q2[0], 'right': q2[1]}
        return ArmSetpoint(q2.reshape(14).copy(), qdot.reshape(14), homogeneous(*tl_[:2]), homogeneous(*tr_[:2]),
                           closure, progress)

    def _step_compiled(self, seg: Segment, tl: float, dt: float) -> ArmSetpoint:
        """The 1 kHz path: CLIK stepped in C, the targets sampled in C too when the segment has a block."""
        k = self._compiled
        assert k is not None
        if k.posture_of is not self:     # one kernel buffer for every motion of the planner
            k.set_posture(self.posture)
            k.posture_of = self
        k.q[:7], k.q[7:] = self._q['left'], self._q['right']
        if seg.block is not None:
            ok = k.sample(seg.block_ptr, tl)
        else:
            tgt = seg.sampler(tl)
            k.set_target(0, tgt['left'])
            k.set_target(1, tgt['right'])
            ok = True
        T = k.targets
        if not (ok and k.run(dt)):
            for i, a in enumerate(ARMS):
                if not np.isfinite(T[i, :12]).all():        # position and rotation
                    raise MotionPlanningError(self.state, f'non-finite {a} hand target')
            raise MotionPlanningError(self.state, 'CLIK step produced non-finite joint values',
                                      q=k.q.tolist(), targets=T.tolist())
        out = k.out
        self._q = {'left': out[:7].copy(), 'right': out[7:14].copy()}
        return ArmSetpoint(out[:14].copy(), out[14:28].copy(), homogeneous(T[0, :3], T[0, 3:12].reshape(3, 3)),
                           homogeneous(T[1, :3], T[1, 3:12].reshape(3, 3)), seg.closure(tl), float(seg.progress(tl)))

    def _fk_both(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        kin = self._clik.kin
        kin.set_arm_q('left', q[:7])
        kin.set_arm_q('right', q[7:])
        return kin.hands()

    def set_approach_segment(self, index: int) -> None:
        """Segment ``index`` is the Grasp's approach (what :meth:`in_approach` reports)."""
        if not 0 <= index < len(self.segments):
            raise MotionPlanningError(self.state, f'approach segment {index} of {len(self.segments)}')
        self._approach_index = index

    def in_approach(self, t: float) -> bool:
        """True while a Grasp is in its approach (the segment before the SoftHands close)."""
        if self._approach_index is None:
            return False
        t0 = 0.0
        for i, seg in enumerate(self.segments):
            if t < t0 + seg.duration:
                return i == self._approach_index
            t0 += seg.duration
        return False

    def done(self, t: float) -> bool:
        """True once phase time ``t`` [s] passed the end of the timeline."""
        return t >= self.duration

    def take_reset_flag(self) -> bool:
        """True exactly once for a Rotate (ArmTargets.reset_stiffness_adaptation on its first message)."""
        flag, self._reset_flag = self._reset_flag, False
        return flag


def clamped_clik_velocity(clik: DualArmClik, arm: str, q: np.ndarray, fk: tuple[np.ndarray, np.ndarray, np.ndarray],
                          p_d: np.ndarray, R_d: np.ndarray, twist_ff: np.ndarray, dt: float,
                          posture: np.ndarray | None = None) -> np.ndarray:
    """Streaming CLIK joint velocity [rad/s] of one arm with joint-limit clamping.

    ``qdot = J# (xdot_ff + K e) + N qdot_0`` as in :meth:`DualArmClik.velocity` (SR inverse of Chiaverini,
    Chan & Dubey gradient in the null space), but a joint that sits at a limit and would be driven outward is
    removed from the Jacobian and the step recomputed, so the other joints take over instead of the clipped
    integration drifting away from the target. ``fk`` = (p [m], R, J [6,7]) of the hand at ``q`` in torso;
    ``posture`` [7] [rad]: a preferred posture the null-space motion is pulled towards (``gains.k_posture``).
    """
    g = clik.gains
    lo, hi = clik.limits[arm]
    p, R, J = fk
    e = np.concatenate((p_d - p, pin.log3(R_d @ R.T)))
    xdot = twist_ff + np.concatenate((g.k_pos * e[:3], g.k_rot * e[3:]))
    qd0_full = null_space_velocity(q, lo, hi, g.k_null, g.null_max, posture, g.k_posture)
    free = np.ones(7)
    margin = max(dt, 1e-3)
    qdot = np.zeros(7)
    for _ in range(3):
        Jf = J * free
        Jp, _smin, N = sr_inverse(Jf, g.sigma_eps, g.lambda_max)
        # A removed joint keeps only its null-space (limit-avoidance) motion, which points inward: that is
        # what lets a stretched arm at the elbow limit bend out of the singularity.
        qdot = Jp @ xdot + N @ qd0_full
        nxt = q + margin * qdot
        out = ((nxt < lo) & (qdot < 0)) | ((nxt > hi) & (qdot > 0))
        if not np.any(out & (free > 0)):
            break
        free[out] = 0.0
    at_lo, at_hi = q <= lo + 1e-9, q >= hi - 1e-9
    qdot = np.where((at_lo & (qdot < 0)) | (at_hi & (qdot > 0)), 0.0, qdot)
    lim = g.velocity_scale * clik.qdot_max[arm]
    ratio = float(np.max(np.abs(qdot) / np.maximum(lim, 1e-9)))
    return qdot / ratio if ratio > 1.0 else qdot


def clamped_clik_velocity_both(gains: ClikGains, q: np.ndarray, fk: tuple[np.ndarray, np.ndarray, np.ndarray],
                               p_d: np.ndarray, R_d: np.ndarray, twist_ff: np.ndarray, dt: float, lo: np.ndarray,
                               hi: np.ndarray, qdot_max: np.ndarray, posture: np.ndarray | None = None) -> np.ndarray:
    """:func:`clamped_clik_velocity` of both arms in one pass (the 1 kHz path of :meth:`PhaseMotion.step`).

    ``q`` [2, 7] [rad] (left, right); ``fk`` = (p [2, 3] [m], R [2, 3, 3], J [2, 6, 7]) in torso as
    :meth:`DualArmKinematics.hands` returns them; ``p_d`` [2, 3] [m], ``R_d`` [2, 3, 3], ``twist_ff`` [2, 6]
    [m/s, rad/s]; ``lo``/``hi`` [2, 7] [rad] and ``qdot_max`` [2, 7] [rad/s] the per-arm limits; ``posture``
    [2, 7] [rad] or None as there. Returns qdot [2, 7] [rad/s]. Same algorithm as two calls of
    :func:`clamped_clik_velocity` (test_manipulation_motion checks they agree): the numpy work is batched,
    halving the per-call overhead that dominates at this size.
    An arm whose clamped set stopped changing is recomputed with the same mask (same result) while the other
    one still iterates.
    """
    g = gains
    p, R, J = fk
    e_rot = np.stack((pin.log3(R_d[0] @ R[0].T), pin.log3(R_d[1] @ R[1].T)))
    xdot = twist_ff + np.concatenate((g.k_pos * (p_d - p), g.k_rot * e_rot), axis=1)
    qd0_full = null_space_velocity(q, lo, hi, g.k_null, g.null_max, posture, g.k_posture)
    free = np.ones((2, 7))
    margin = max(dt, 1e-3)
    qdot = np.zeros((2, 7))
    for _ in range(3):
        Jp, _smin, N = sr_inverse(J * free[:, None, :], g.sigma_eps, g.lambda_max)
        qdot = np.einsum('aij,aj->ai', Jp, xdot) + np.einsum('aij,aj->ai', N, qd0_full)
        nxt = q + margin * qdot
        new = (((nxt < lo) & (qdot < 0)) | ((nxt > hi) & (qdot > 0))) & (free > 0)
        if not np.any(new):
            break
        free[new] = 0.0
    at_lo, at_hi = q <= lo + 1e-9, q >= hi - 1e-9
    qdot = np.where((at_lo & (qdot < 0)) | (at_hi & (qdot > 0)), 0.0, qdot)
    ratio = np.max(np.abs(qdot) / np.maximum(g.velocity_scale * qdot_max, 1e-9), axis=1)
    return qdot / np.maximum(ratio, 1.0)[:, None]


class CompiledClikStep:
    """The compiled 1 kHz path of :meth:`PhaseMotion.step`: ``cvr_clik_step`` of ``core/_clik_kernel.c`` does the
    forward kinematics of both arm chains, :func:`clamped_clik_velocity_both` and the clipped integration in one
    call (the numpy path is the reference; ``test_core_cycle_kernel.py`` checks that they agree).

    Holds the packed chains, gains and limits of one :class:`DualArmClik` and the input/output buffers, so a
    step costs one ctypes call plus the copies in and out. Not thread-safe (one per planner).
    """

    def __init__(self, clik: DualArmClik) -> None:
        fn = cycle_kernel.load_clik_step()
        if fn is None:
            raise CoreError(f'CLIK kernel unavailable: {cycle_kernel.UNAVAILABLE_REASON}')
        g = clik.gains
        self._fn = fn
        self._chains = cycle_kernel.pack_chains(clik.chains)
        self._gains = np.array([g.k_pos, g.k_rot, g.k_null, g.null_max, g.sigma_eps, g.lambda_max,
                                g.velocity_scale, 0.0], float)
        self._k_posture = g.k_posture
        # lower, upper [rad], |qdot| max [rad/s], the preferred posture [rad] (row 3, read when gains[7] > 0)
        self._limits = np.stack([np.concatenate([clik.limits[a][i] for a in ARMS]) for i in (0, 1)]
                                + [np.concatenate([clik.qdot_max[a] for a in ARMS]), np.zeros(14)])
        #: inputs: the joint set-point [14] [rad]; per hand p_d [3] [m], R_d [9], v [3] [m/s], w [3] [rad/s]
        self.q = np.zeros(14)
        self.targets = np.zeros((2, 18))
        #: output: q_next [14] [rad], qdot [14] [rad/s], per hand p [3] [m], R [9] at q
        self.out = np.zeros(cycle_kernel.CLIK_OUT_SIZE)
        self._args = tuple(a.ctypes.data for a in (self._chains, self._gains, self.q, self.targets))
        self._limits_ptr, self._out_ptr = self._limits.ctypes.data, self.out.ctypes.data
        self._targets_ptr = self.targets.ctypes.data
        self._sample = cycle_kernel.load_sample_targets()
        #: the PhaseMotion whose posture the buffers hold
        self.posture_of: object = None

    def set_gains(self, g: ClikGains) -> None:
        """Take over ``g`` (the kernel reads its gains buffer at every step)."""
        on = self._gains[7] > 0.0
        self._gains[:7] = (g.k_pos, g.k_rot, g.k_null, g.null_max, g.sigma_eps, g.lambda_max, g.velocity_scale)
        self._k_posture = g.k_posture
        self._gains[7] = g.k_posture if on else 0.0

    def set_posture(self, posture: np.ndarray | None) -> None:
        """The preferred posture [2, 7] [rad] of the next steps, or None (no posture term)."""
        if posture is None:
            self._gains[7] = 0.0
        else:
            self._limits[3] = np.asarray(posture, float).reshape(14)
            self._gains[7] = self._k_posture

    def set_target(self, i: int, sample: Sample) -> None:
        """Hand ``i`` (0 = left, 1 = right) target: a trajectory :data:`Sample` (p, R, v, w)."""
        row = self.targets[i]
        row[0:3] = sample[0]
        row[3:12] = sample[1].reshape(9)
        row[12:15] = sample[2]
        row[15:18] = sample[3]

    def sample(self, block_ptr: int, t: float) -> bool:
        """:attr:`targets` from a segment's ``cvr_sample_targets`` block (its address) at local time ``t`` [s]."""
        return self._sample(block_ptr, t, self._targets_ptr) == 0

    def run(self, dt: float) -> bool:
        """One step of ``dt`` [s] from :attr:`q` to :attr:`targets`; False if an output is not finite."""
        return self._fn(*self._args, dt, self._limits_ptr, self._out_ptr) == 0


@dataclass(frozen=True)
class _PlanRequest:
    """What :meth:`MotionPlanner.plan` was asked: the motion state, the start configuration ``q0`` [14] [rad]
    (set-point or measured), the measured arm ``q_meas`` [14] [rad], the valve, the Rotate angle [rad], the
    SoftHand set-points now (left, right) [0..1] and, for a re-grasp, the old pre-grasp poses to back out to."""

    motion: State
    q0: np.ndarray
    q_meas: np.ndarray | None
    valve: ValveEstimate | None
    rotate_angle: float
    closure: tuple[float, float]
    regrasp_from: dict[str, tuple[np.ndarray, np.ndarray]] | None


@dataclass
class _PhasePlan:
    """A planned motion before it runs: its segments, the joint configuration it starts from [14] [rad], the
    Rotate's turn [rad] (None for the others) and the Grasp's approach segment (None for the others)."""

    segments: list[Segment]
    q0: np.ndarray
    rotation: float | None = None
    approach_index: int | None = None
    posture: np.ndarray | None = None


class MotionPlanner:
    """Builds the :class:`PhaseMotion` of each primitive from the valve estimate and the current set-points.

    Keeps between primitives the desired hand poses the last motion ended in (``hand_goal``), so that a Rotate
    continues from the Grasp set-point (the squeeze is kept) and repeated Rotates continue along the rim.
    """

    def __init__(self, config: MotionConfig | None = None, kin: DualArmKinematics | None = None) -> None:
        self.config = config if config is not None else MotionConfig()
        self.kin = kin if kin is not None else DualArmKinematics.from_urdf()
        self.clik = DualArmClik(self.kin, ClikGains(k_pos=self.config.clik_gain, k_rot=self.config.clik_gain,
                                                    k_null=self.config.null_gain, null_max=self.config.null_max,
                                                    k_posture=self.config.posture_gain))
        if self.config.backend not in cycle_kernel.BACKENDS:
            raise ValueError(f'backend must be one of {cycle_kernel.BACKENDS}, got {self.config.backend!r}')
        self._compiled: CompiledClikStep | None = None
        if self.config.backend != 'numpy':
            try:
                self._compiled = CompiledClikStep(self.clik)
            except CoreError as exc:
                if self.config.backend == 'c':
                    raise ModelError(f'backend c requested: {exc}') from exc
        #: numeric path of the phase motions' CLIK steps: 'c' or 'numpy'
        self.backend = 'numpy' if self._compiled is None else 'c'
        self.arm_joint_names = ARM_JOINT_NAMES
        self.hand_goal: dict[str, tuple[np.ndarray, np.ndarray]] | None = None
        self._last_motion: PhaseMotion | None = None
        self.geometry: GraspGeometry | None = None
        self.valve: ValveEstimate | None = None
        #: spoke memory: (angle [rad] when felt (:meth:`rim_angle`), ``turned_total`` then [rad])
        self.spokes: list[tuple[float, float]] = []
        #: valve turn measured from the hands over all Rotates with this valve [rad]
        self.turned_total = 0.0
        self.grasp_shift = 0.0                         # shift [rad] of the current grasp plan
        self._blocked_shifts: list[float] = []         # shifts blocked during the current Grasp [rad]
        self._rotate_start: dict[str, float] | None = None   # hand rim angles at the Rotate start [rad]

    # ---------------------------------------------------------------------------------- kinematics
    def hand_poses(self, q14: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hand poses (4x4, torso) of a 14-joint arm configuration [rad]."""
        out = []
        for k, a in enumerate(ARMS):
            p, R, _ = self.kin.chains[a].fk(np.asarray(q14[7 * k:7 * k + 7], float))
            out.append(homogeneous(p, R))
        return out[0], out[1]

    def _fk(self, q14: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        L, R = self.hand_poses(q14)
        return {'left': (L[:3, 3].copy(), L[:3, :3].copy()), 'right': (R[:3, 3].copy(), R[:3, :3].copy())}

    def _check_reachable(self, motion: State, q14: np.ndarray, goals: dict[str, tuple[np.ndarray, np.ndarray]],
                         what: str, tol_pos: float = REACH_TOL_POS, tol_rot: float = REACH_TOL_ROT,
                         retry_seed: bool = True) -> np.ndarray:
        """Raise :class:`MotionPlanningError` unless CLIK reaches ``goals`` from ``q14`` (or, ``retry_seed``,
        from a neutral posture); returns the solution [14] [rad]."""
        ok, q, errors = self._reachable_rows(np.asarray(q14, float)[None, :], [goals], tol_pos, tol_rot, retry_seed)
        if not ok[0]:
            raise _unreachable(motion, what, errors[0])
        return q[0]

    def _reachable_rows(self, q0: np.ndarray, goals: Sequence[Mapping[str, tuple[np.ndarray, np.ndarray]]],
                        tol_pos: float = REACH_TOL_POS, tol_rot: float = REACH_TOL_ROT,
                        retry_seed: bool = True) -> tuple[np.ndarray, np.ndarray, list[dict[str, tuple[float, float]]]]:
        """Can CLIK reach each of N pairs of hand ``goals`` (torso frame [m]) from the rows of ``q0`` [N, 14]
        [rad] (or, ``retry_seed``, from a neutral posture)? One vectorised solve per arm for all rows: an
        unreachable goal costs every iteration and restart of the solver, so N of them together cost about
        what one alone does.

        Returns ``(ok [N], q [N, 14] [rad], errors)``; ``errors[i]``: per arm that missed its goal in row i
        (from q0), ``(pos_err [m], rot_err [rad])``."""
        n = len(goals)
        q = np.array(np.broadcast_to(q0, (n, 14)), dtype=float)
        conv = np.ones(n, bool)
        errors: list[dict[str, tuple[float, float]]] = [{} for _ in range(n)]
        sl = {'left': slice(0, 7), 'right': slice(7, 14)}
        targets = {a: (np.array([g[a][0] for g in goals]), np.array([g[a][1] for g in goals])) for a in ARMS}
        for a in ARMS:
            qa, ca, pe, re, _ = self.clik.solve_batch(a, q[:, sl[a]], *targets[a], tol_pos, tol_rot,
                                                      max_iter=100, restarts=REACH_RESTARTS)
            q[:, sl[a]] = qa
            conv &= ca
            for i in np.nonzero(~ca)[0]:
                errors[i][a] = (float(pe[i]), float(re[i]))
        retry = np.nonzero(~conv)[0]
        if retry.size and retry_seed:
            # A local solver from a poor seed (an arm pressed against something, at a limit): retry from a
            # neutral bent-elbow posture before calling the pose unreachable.
            seed = self._ready_posture(np.zeros(14))
            q2 = np.empty((retry.size, 14))
            conv2 = np.ones(retry.size, bool)
            for a in ARMS:
                qa, ca, *_ = self.clik.solve_batch(a, seed[sl[a]], targets[a][0][retry], targets[a][1][retry],
                                                   tol_pos, tol_rot, max_iter=100, restarts=REACH_RESTARTS)
                q2[:, sl[a]] = qa
                conv2 &= ca
            for k, i in enumerate(retry):
                if conv2[k]:
                    q[i], conv[i], errors[i] = q2[k], True, {}
        return conv, q, errors

    # ------------------------------------------------------------------------------------ planning
    def plan(self, motion: State, q_meas: np.ndarray | None, q_d: np.ndarray | None,
             valve: ValveEstimate | None, rotate_angle: float,
             closure: tuple[float, float] = (0.0, 0.0),
             regrasp_from: dict[str, tuple[np.ndarray, np.ndarray]] | None = None) -> PhaseMotion:
        """The :class:`PhaseMotion` for ``motion`` (a motion state), starting from the set-point ``q_d`` [14]
        when one is in force, else from the measured ``q_meas`` [14]. Raises :class:`MotionPlanningError`."""
        if self._last_motion is not None:          # where the last motion ended (follow segments update it)
            self.hand_goal = self._last_motion.final
        q0 = q_d if q_d is not None else q_meas
        if q0 is None or not np.all(np.isfinite(q0)):
            raise MotionPlanningError(motion, 'no valid joint configuration to start from')
        q0 = np.asarray(q0, float)
        if motion in (State.ROTATING, State.RELEASING, State.DISENGAGING) and q_meas is not None \
                and self.config.start_from_measured:
            # In contact the grasp holds the hands where the rim is, not where they were commanded: start from
            # the measured pose so no spring pre-load (Cartesian stiffness x offset) squeezes the grasp.
            q0 = np.asarray(q_meas, float)
            self.hand_goal = self._fk(q0)
        planner = self._PLANNERS.get(motion)
        if planner is None:
            raise MotionPlanningError(motion, 'not a motion state')
        phase = planner(self, _PlanRequest(motion, q0, q_meas, valve, rotate_angle, closure, regrasp_from))
        pm = PhaseMotion(motion, phase.segments, phase.q0, self.clik, self._compiled, phase.posture)
        pm.rotation = phase.rotation
        if phase.approach_index is not None:
            pm.set_approach_segment(phase.approach_index)
        self._last_motion = pm
        self.hand_goal = pm.final
        return pm

    def _start(self, q0: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """The hand poses a motion starts from: where the last one ended, else the FK of ``q0`` [14] [rad]."""
        return self.hand_goal or self._fk(q0)

    def _plan_reach(self, req: _PlanRequest) -> _PhasePlan:
        """Reach: (elbows pre-shaped,) stand-off behind the pre-grasp, pre-grasp; grasp points chosen here."""
        c, motion = self.config, req.motion
        # Reach always starts from where the arms are (measured), not from a stale set-point.
        q0 = np.asarray(req.q_meas, float) if req.q_meas is not None else req.q0
        valve = req.valve
        if valve is None:
            raise MotionPlanningError(motion, 'no valve data')
        if self.valve is not None and float(np.linalg.norm(valve.center - self.valve.center)) > 0.05:
            self.forget_spokes()      # another valve (or the robot moved): the memory no longer applies
        self.see_spokes(valve)
        # Grasp points clear of the spokes felt so far, with pre-grasp, grasp and arc end reachable.
        geo, self.grasp_shift = self.choose_grasp(motion, q0, valve, req.rotate_angle)
        self._blocked_shifts, self._rotate_start = [], None
        self.valve, self.geometry = valve, geo
        segs = []
        pre = (c.approach_closure, c.approach_closure)
        q_ready = self._ready_posture(q0)
        if q_ready is not None:
            segs.append(self._joint_quintic(q0, q_ready, c.preshape_duration, pre))
        start = self._fk(q_ready if q_ready is not None else q0)
        if c.reach_standoff > 0.0:
            # Turn the hands to the grasp orientation well back from the rim first, so that the fingers
            # never sweep through the wheel on the way up from the start posture.
            far = {a: (geo.pregrasp[a][0] - c.reach_standoff * geo.pregrasp[a][1][:, 2], geo.pregrasp[a][1])
                   for a in ARMS}
            segs.append(self._quintic(start, far, self._travel_time(start, far), pre))
            start = far
        segs.append(self._quintic(start, geo.pregrasp, self._travel_time(start, geo.pregrasp), pre))
        return _PhasePlan(segs, q0)

    def _plan_grasp(self, req: _PlanRequest) -> _PhasePlan:
        """Grasp: (re-grasp: open, back out, slide at the stand-off,) approach, close the SoftHands, settle."""
        c = self.config
        geo = self._need_geometry(req.motion)
        start = self._start(req.q0)
        g = self._squeezed(geo.grasp)
        segs = []
        if req.regrasp_from is not None:
            segs, start = self._regrasp_segments(start, req.regrasp_from, geo.pregrasp, req.closure)
        closed = (c.grasp_closure, c.grasp_closure)
        pre = (c.approach_closure, c.approach_closure)
        # While the fingers close they drag the hand onto the rim tube (about 1 cm): the set-point follows
        # the measured arm (``follow``) so the arm spring does not fight the grasp being formed.
        follow = c.follow_while_closing
        approach_idx = len(segs)
        segs += [self._quintic(start, g, c.approach_duration, pre),
                 _hold_segment(c.close_duration, g,
                               lambda t: (_ramp(pre[0], closed[0], c.close_duration)(t),
                                          _ramp(pre[1], closed[1], c.close_duration)(t)), follow=follow)]
        if c.grasp_settle > 0:
            segs.append(_hold_segment(c.grasp_settle, g, lambda t: closed, follow=follow))
        return _PhasePlan(segs, req.q0, approach_index=approach_idx)

    def _regrasp_segments(self, start: HandPoses, back: HandPoses, pre_new: HandPoses,
                          closure: tuple[float, float]) -> tuple[list[Segment], HandPoses]:
        """Re-grasp: back out from ``start`` to the old pre-grasp ``back``, slide along the rim at the stand-off
        to ``pre_new``; returns the segments and where they end."""
        c = self.config
        segs = []
        if max(closure) > c.approach_closure + 1e-9:
            # A hand closed on the rim (the other closed on air) would drag the wheel out with it: open
            # both where they are first, as a Release does (Monte Carlo: 30-34 N along hand z, 4 faults).
            opening = tuple(_ramp(closure[k], c.approach_closure, c.open_duration) for k in (0, 1))
            segs += [_hold_segment(c.open_duration, start, lambda t: (opening[0](t), opening[1](t))),
                     _hold_segment(c.release_settle, start, lambda t: (c.approach_closure,) * 2)]
        segs += [self._quintic(start, back, max(0.6, self._travel_time(start, back) * 0.5),
                               (c.approach_closure,) * 2),
                 self._quintic(back, pre_new, self._travel_time(back, pre_new), (c.approach_closure,) * 2)]
        return segs, pre_new

    def _plan_rotate(self, req: _PlanRequest) -> _PhasePlan:
        """Rotate: both hands carried rigidly along the valve arc (shortened when its end is not reachable),
        then held at its end while Eq. (6) keeps adapting."""
        c, motion, closure = self.config, req.motion, req.closure
        if self.valve is None:
            raise MotionPlanningError(motion, 'no valve estimate from the reach')
        start = self._start(req.q0)
        if not (math.isfinite(req.rotate_angle) and req.rotate_angle != 0.0):
            raise MotionPlanningError(motion, f'invalid rotation angle {req.rotate_angle}')
        rotation = self._reachable_rotation(motion, req.q0, start, req.rotate_angle)
        arc = self._arc(start, rotation)
        end = arc.sample(arc.duration)
        if self._rotate_start is None:      # measured valve turn: from here to the Release
            self._rotate_start = {a: self.rim_angle(start[a][0]) for a in ARMS}
        segs = [Segment(arc.duration, arc.sample, lambda t: closure,
                        lambda t, arc=arc: arc.angle(t)[0], block=arc.block())]
        if c.rotate_settle > 0:
            fin = {a: (end[a][0], end[a][1]) for a in ARMS}
            segs.append(_hold_segment(c.rotate_settle, fin, lambda t: closure, lambda t: float(rotation)))
        return _PhasePlan(segs, req.q0, rotation=float(rotation), posture=self._rotate_posture(req.q0))

    def _rotate_posture(self, q0: np.ndarray) -> np.ndarray | None:
        """Per arm the self-motion of ``q0`` [14] [rad] (same hand poses) whose realized stiffness best fits
        ``posture_stiffness`` in the hand frame (core.posture.realizable_posture), as [2, 7] [rad]; None when
        ``posture_gain`` is 0."""
        c = self.config
        if c.posture_gain <= 0.0:
            return None
        K_d = np.diag(np.asarray(c.posture_stiffness, float))
        q = np.asarray(q0, float)
        return np.stack([realizable_posture(self.kin.chains[a], q[7 * k:7 * k + 7], K_d, self.kin.joint_limits(a)).q
                         for k, a in enumerate(ARMS)])

    def _plan_release(self, req: _PlanRequest) -> _PhasePlan:
        """Release: open the SoftHands in place, settle; the hands' turn since the Rotate start is counted."""
        c, closure = self.config, req.closure
        start = self._start(req.q0)
        if self._rotate_start is not None and self.valve is not None:
            # The hands still hold the rim: their angle change is the valve's turn (spoke memory advances).
            self.turned_total += float(np.mean([_wrap(self.rim_angle(start[a][0]) - self._rotate_start[a])
                                                for a in ARMS]))
            self._rotate_start = None
        segs = [_hold_segment(c.open_duration, start,
                              lambda t: (_ramp(closure[0], 0.0, c.open_duration)(t),
                                         _ramp(closure[1], 0.0, c.open_duration)(t)))]
        if c.release_settle > 0:
            segs.append(_hold_segment(c.release_settle, start, lambda t: (0.0, 0.0)))
        return _PhasePlan(segs, req.q0)

    def _plan_disengage(self, req: _PlanRequest) -> _PhasePlan:
        """Disengage: back off along each hand's approach axis (-z_hand), hands open (opening again is
        harmless)."""
        start = self._start(req.q0)
        goal = {a: (start[a][0] - self.config.disengage_retreat * start[a][1][:, 2], start[a][1]) for a in ARMS}
        return _PhasePlan([self._quintic(start, goal, self._travel_time(start, goal), (0.0, 0.0))], req.q0)

    #: the planner of each motion state
    _PLANNERS: dict[State, Callable[[MotionPlanner, _PlanRequest], _PhasePlan]] = {
        State.REACHING: _plan_reach, State.GRASPING: _plan_grasp, State.ROTATING: _plan_rotate,
        State.RELEASING: _plan_release, State.DISENGAGING: _plan_disengage,
    }

    def hand_wrenches(self, q_meas: np.ndarray, wrench_sensor: Mapping[str, np.ndarray]) -> np.ndarray:
        """``[2, 6]`` wrist wrenches (force [N], moment about the hand origin [Nm]) in the hand frames
        (0 = left) from the F/T wrenches in the sensor frames, at the measured arm ``q_meas`` [14] [rad]."""
        kin = self.kin
        kin.set_arm_q('left', q_meas[:7])
        kin.set_arm_q('right', q_meas[7:])
        out = np.zeros((2, 6))
        for k, a in enumerate(ARMS):
            _, R = kin.hand_pose(a)
            w = kin.sensor_wrench_to_hand(a, np.asarray(wrench_sensor[a], float))
            out[k] = np.concatenate((R.T @ w[:3], R.T @ w[3:]))
        return out

    def regrasp_direction(self, arm: str, dwrench_hand: np.ndarray) -> float:
        """+1 / -1: the rim direction (right-handed about the valve axis) away from an obstacle felt by ``arm``
        during the approach, from the change of its wrench in the hand frame: an approach force F_z at a
        contact point offset x_c along hand x gives M_y = -x_c F_z, so x_c = -M_y / F_z; 0 when unclear."""
        if self.valve is None or self.geometry is None:
            return 0.0
        fz, my = float(dwrench_hand[2]), float(dwrench_hand[4])
        if abs(fz) < 1e-6:
            return 0.0
        x_c = -my / fz
        if abs(x_c) < 0.005:
            return 0.0
        p, R = self.geometry.grasp[arm]
        radial = (p - self.valve.center) / max(np.linalg.norm(p - self.valve.center), 1e-9)
        t = np.cross(self.valve.R[:, 2], radial)
        s = 1.0 if float(R[:, 0] @ t) >= 0.0 else -1.0    # hand x = s * rim tangent
        return -s * float(np.sign(x_c))

    def regrasp(self, q_meas: np.ndarray, rotate_angle: float, attempt: int, direction: float = 0.0,
                arm: str | None = None, dwrench_hand: np.ndarray | None = None,
                closure: tuple[float, float] | None = None) -> PhaseMotion:
        """A Grasp whose approach was blocked (contact before the rim, e.g. a finger on a spoke): move the grasp
        points ``regrasp_shift`` [rad] along the rim (first in ``direction`` (+1/-1 about the valve axis, from
        :meth:`regrasp_direction`), or against the turn when 0; the other way if unreachable; repeated attempts
        move further), keep the whole Rotate arc reachable, and return the new Grasp motion (back out, slide at
        the stand-off, approach, close).
        With the blocked ``arm`` and its wrench change ``dwrench_hand`` [6] (hand frame) the obstacle is
        remembered (:meth:`remember_spoke`) and the new grasp is the smallest shift that clears every remembered
        spoke (:meth:`choose_grasp`; shifts blocked in this Grasp are not tried again).
        ``closure``: the SoftHand set-points now (left, right) [0..1]; closed hands open in place first.
        Raises :class:`MotionPlanningError` when no shifted grasp is reachable."""
        c = self.config
        if self.geometry is None or self.valve is None:
            raise MotionPlanningError(State.GRASPING, 'no grasp plan to shift')
        closure = closure if closure is not None else (c.approach_closure,) * 2
        old = self.geometry
        v = self.valve
        q0 = np.asarray(q_meas, float)
        if arm is not None and dwrench_hand is not None:
            self.remember_spoke(arm)
            self._blocked_shifts.append(self.grasp_shift)
            geo, self.grasp_shift = self.choose_grasp(State.GRASPING, q0, v, rotate_angle,
                                                      avoid=tuple(self._blocked_shifts))
            self.geometry = geo
            self.hand_goal = self._fk(q0)
            self._last_motion = None
            return self.plan(State.GRASPING, q0, q0, v, rotate_angle, closure, regrasp_from=old.pregrasp)
        sgn = 1.0 if rotate_angle >= 0 else -1.0
        errors = []
        first = direction if direction != 0.0 else -sgn    # away from the obstacle, else back against the turn
        for shift in (first * c.regrasp_shift, -first * c.regrasp_shift):
            Rs = axis_angle_matrix(v.R[:, 2], shift)
            geo = GraspGeometry(*({a: (v.center + Rs @ (d[a][0] - v.center), Rs @ d[a][1]) for a in ARMS}
                                  for d in (old.pregrasp, old.grasp)), {a: old.angles[a] + shift for a in ARMS})
            Re = axis_angle_matrix(v.R[:, 2], rotate_angle)
            end = {a: (v.center + Re @ (geo.grasp[a][0] - v.center), Re @ geo.grasp[a][1]) for a in ARMS}
            try:
                self._check_reachable(State.GRASPING, q0, geo.grasp, f'grasp shifted by {math.degrees(shift):.0f} deg')
                self._check_reachable(State.GRASPING, q0, end, f'arc end after a {math.degrees(shift):.0f} deg shift')
            except MotionPlanningError as exc:
                errors.append(str(exc))
                continue
            break
        else:
            raise MotionPlanningError(State.GRASPING, '; '.join(errors))
        back = old.pregrasp
        self.geometry = geo
        self.hand_goal = self._fk(q0)
        self._last_motion = None
        return self.plan(State.GRASPING, q0, q0, v, rotate_angle, closure, regrasp_from=back)

    def grasp_summary(self) -> str:
        """The current grasp plan in words: its shift along the rim and the spokes remembered [deg]."""
        spokes = ', '.join(f'{math.degrees(a):.0f}' for a in self.known_spokes())
        return f'grasp shift {math.degrees(self.grasp_shift):+.0f} deg; spokes felt at [{spokes}] deg'

    def forget_spokes(self) -> None:
        """Clear the spoke memory and the measured turn (a new valve)."""
        self.spokes, self.turned_total, self._rotate_start = [], 0.0, None

    def set_clik_gains(self, gain: float, null_gain: float, posture_gain: float | None = None) -> None:
        """Streaming CLIK task-error gain ``gain`` [1/s] (position and orientation), null-space gain
        ``null_gain`` [rad^2/s] and posture gain ``posture_gain`` [1/s] (None: unchanged), for both CLIK paths;
        call it between motions (the running one uses them too)."""
        k_post = self.clik.gains.k_posture if posture_gain is None else posture_gain
        if not (math.isfinite(gain) and gain > 0.0 and math.isfinite(null_gain) and null_gain >= 0.0
                and math.isfinite(k_post) and k_post >= 0.0):
            raise ValueError('CLIK gains must be finite, gain > 0 and the null and posture gains >= 0, got '
                             f'{gain}, {null_gain}, {k_post}')
        self.clik.gains = dataclasses.replace(self.clik.gains, k_pos=float(gain), k_rot=float(gain),
                                              k_null=float(null_gain), k_posture=float(k_post))
        if self._compiled is not None:
            self._compiled.set_gains(self.clik.gains)

    def abandon(self, q_hold: np.ndarray | None) -> None:
        """A motion was halted: the next primitive starts from the held pose (re-read from ``q_hold``)."""
        self.hand_goal = self._fk(q_hold) if q_hold is not None else None
        self._last_motion = None

    # ------------------------------------------------------------------------------------- helpers
    def _ready_posture(self, q14: np.ndarray) -> np.ndarray | None:
        """Elbows bent to ``preshape_elbow`` [rad] when a stretched arm would start CLIK at its singularity."""
        c = self.config
        q = np.asarray(q14, float).copy()
        idx = [ARM_JOINT_NAMES.index('LElbj'), ARM_JOINT_NAMES.index('RElbj')]
        if all(q[i] <= -c.min_elbow_bend for i in idx):
            return None
        for i in idx:
            q[i] = min(q[i], c.preshape_elbow)
        return q

    def _joint_quintic(self, q0: np.ndarray, q1: np.ndarray, T: float, closure: tuple[float, float]) -> Segment:
        q0, q1 = np.asarray(q0, float).copy(), np.asarray(q1, float).copy()

        def joint(t: float) -> tuple[np.ndarray, np.ndarray]:
            s, sd, _ = quintic_profile(t, T)
            return q0 + float(s) * (q1 - q0), float(sd) * (q1 - q0)

        def sampler(t: float) -> dict[str, Sample]:
            fk = self._fk(joint(t)[0])
            return {a: _hold(*fk[a]) for a in ARMS}

        return Segment(T, sampler, lambda t: closure, joint=joint)

    def _need_geometry(self, motion: State) -> GraspGeometry:
        if self.geometry is None:
            raise MotionPlanningError(motion, 'no grasp plan: reach the valve first')
        return self.geometry

    def _travel_time(self, a: Mapping[str, tuple[np.ndarray, np.ndarray]],
                     b: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> float:
        d = max(float(np.linalg.norm(b[k][0] - a[k][0])) for k in ARMS)
        return max(self.config.reach_min_duration, d / self.config.reach_speed)

    @staticmethod
    def _quintic(start: Mapping[str, tuple[np.ndarray, np.ndarray]],
                 goal: Mapping[str, tuple[np.ndarray, np.ndarray]], T: float,
                 closure: tuple[float, float]) -> Segment:
        trajs = {a: CartesianQuintic(start[a][0], start[a][1], goal[a][0], goal[a][1], T) for a in ARMS}
        return Segment(T, lambda t: {a: trajs[a].sample(t) for a in ARMS}, lambda t: closure,
                       block=quintic_block(trajs))

    def _squeezed(self, grasp: dict[str, tuple[np.ndarray, np.ndarray]]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        s = self.config.grasp_squeeze
        return {a: (grasp[a][0] + s * grasp[a][1][:, 2], grasp[a][1]) for a in ARMS}

    def _reachable_rotation(self, motion: State, q0: np.ndarray, start: Mapping[str, tuple[np.ndarray, np.ndarray]],
                            rotation: float) -> float:
        """``rotation`` [rad] when the arc's end is reachable from the grasped arms ``q0`` [14] [rad], else the
        largest of :data:`ROTATE_FRACTIONS` of it that is (the next cycle turns the rest: a Rotate refused for
        1.2 cm at its end turned nothing and ended the mission). Raises :class:`MotionPlanningError` when none
        is."""
        def end(angle: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
            arc = self._arc(start, angle)
            e = arc.sample(arc.duration)
            return {a: (e[a][0], e[a][1]) for a in ARMS}

        try:
            self._check_reachable(motion, q0, end(rotation), 'end of the arc')
            return rotation
        except MotionPlanningError as exc:
            full = exc
        ok, _, _ = self._reachable_rows(np.asarray(q0, float), [end(f * rotation) for f in ROTATE_FRACTIONS])
        for f, reachable in zip(ROTATE_FRACTIONS, ok):
            if reachable:
                return f * rotation
        raise MotionPlanningError(motion, f'{full.detail}, nor {ROTATE_FRACTIONS[-1]:.0%} of the turn', **full.data)

    def _arc(self, start: Mapping[str, tuple[np.ndarray, np.ndarray]], rotation: float) -> ValveArc:
        """Arc of both hands from their current desired poses, about the valve axis by ``rotation`` [rad]."""
        v = self.valve
        assert v is not None
        angles = {}
        for a in ARMS:
            d = start[a][0] - v.center
            angles[a] = math.atan2(float(d @ v.R[:, 1]), float(d @ v.R[:, 0]))
        T = max(0.5, abs(rotation) / self.config.rotate_speed)
        arc = ValveArc(v.center, v.R, v.radius, angles, rotation, T,
                       hand_frames={a: start[a][1] for a in ARMS})
        # ValveArc puts the hand on the rim circle at its angle; keep the hands' actual offset from it
        # (e.g. the squeeze along the approach) by rotating the start pose rigidly instead.
        return _RigidArc(arc, start)

    def grasp_geometry(self, valve: ValveEstimate, rotate_angle: float, shift: float = 0.0,
                       variant: GraspVariant | None = None) -> GraspGeometry:
        """Grasp, pre-grasp poses on the rim for both hands (delegates to the control core's grasp planner),
        moved ``shift`` [rad] along the rim; ``variant`` None = the one for the valve's height
        (:func:`height_grasp_variant`; the nominal 9/3 o'clock grasp when ``adapt_grasp_to_height`` is off)."""
        if variant is None:
            variant = self.default_variant(valve)
        with _grasp_planning():
            return plan_grasp_geometry(valve, rotate_angle, self.config.pregrasp_offset, self.config.arc_centering,
                                       self.config.grasp_pitch, shift, variant)

    def default_variant(self, valve: ValveEstimate) -> GraspVariant:
        """The grasp variant the walking placement checks for this valve (see :func:`height_grasp_variant`)."""
        if not self.config.adapt_grasp_to_height:
            return GraspVariant()
        with _grasp_planning():
            return height_grasp_variant(valve.center[2])

    def variants(self, valve: ValveEstimate) -> list[GraspVariant]:
        """Grasp variants in the order :meth:`choose_grasp` tries them."""
        if not self.config.adapt_grasp_to_height:
            return [GraspVariant()]
        with _grasp_planning():
            return grasp_variants(valve.center[2])

    # ------------------------------------------------------------------------------ spoke memory
    def rim_angle(self, p: np.ndarray, valve: ValveEstimate | None = None) -> float:
        """Angle [rad] of torso point ``p`` about the valve axis, right-handed, from the valve's 12 o'clock
        (torso z projected on the valve face). Robot-fixed on purpose: perception's in-plane rotation of the
        valve frame is arbitrary, the robot does not move between cycles."""
        v = valve if valve is not None else self.valve
        assert v is not None
        n = v.R[:, 2]
        up = np.array([0.0, 0.0, 1.0]) - n[2] * n
        if np.linalg.norm(up) < 1e-6:          # horizontal valve: any fixed in-plane axis
            up = v.R[:, 0]
        e_x = up / np.linalg.norm(up)
        e_y = np.cross(n, e_x)
        d = np.asarray(p, float) - v.center
        return math.atan2(float(d @ e_y), float(d @ e_x))

    def known_spokes(self) -> list[float]:
        """Remembered obstacle angles [rad] (:meth:`rim_angle` convention) now: each felt angle advanced by the
        valve turn measured since it was felt."""
        return [_wrap(a + self.turned_total - t) for a, t in self.spokes]

    def see_spokes(self, valve: ValveEstimate) -> bool:
        """Seed the spoke memory with the spokes perception saw (``valve.spokes``), so the first grasp already
        keeps clear of them instead of finding them by touch. Only while nothing is remembered and the valve has
        not been turned since the memory began: at the stance the estimate is the one seen from farther away,
        carried over by odometry, and after a turn it shows the spokes where they were. Returns whether seeded."""
        if not valve.spokes or self.spokes or self.turned_total != 0.0:
            return False
        for a in valve.spokes:
            p = valve.center + valve.radius * (math.cos(a) * valve.R[:, 0] + math.sin(a) * valve.R[:, 1])
            self.spokes.append((_wrap(self.rim_angle(p, valve)), self.turned_total))
        return True

    def remember_spoke(self, arm: str) -> float:
        """Record the obstacle ``arm`` felt during a blocked approach at that hand's planned grasp angle; returns
        the angle [rad]. (The contact offset x_c = -M_y / F_z along hand x, which :meth:`regrasp_direction`
        uses for the side, put the spoke 6 deg off in the 3-spoke rig; the hand angle was within 2 deg.)
        Remembered spokes closer than half the clearance to it are replaced (a newer reading)."""
        assert self.geometry is not None and self.valve is not None
        ang = _wrap(self.rim_angle(self.geometry.grasp[arm][0]))
        now = self.known_spokes()
        keep = [(a, t) for (a, t), a_now in zip(self.spokes, now)
                if abs(_wrap(a_now - ang)) >= 0.5 * self.config.spoke_clearance]
        self.spokes = keep + [(ang, self.turned_total)]
        return ang

    def spoke_clearance(self, geo: GraspGeometry) -> float:
        """Smallest angle [rad] between a grasp point of ``geo`` and a remembered spoke (inf: none known)."""
        spokes = self.known_spokes()
        if not spokes:
            return math.inf
        return min(abs(_wrap(self.rim_angle(geo.grasp[a][0]) - s)) for a in ARMS for s in spokes)

    def choose_grasp(self, motion: State, q0: np.ndarray, valve: ValveEstimate, rotate_angle: float,
                     avoid: tuple[float, ...] = ()) -> tuple[GraspGeometry, float]:
        """The grasp geometry and its shift [rad] for a Rotate of ``rotate_angle`` [rad]: the smallest shift
        (multiples of ``grasp_shift_step`` up to ``max_grasp_shift``) whose grasp points clear every remembered
        spoke by ``spoke_clearance`` and whose pre-grasp, grasp and arc-end poses are reachable from ``q0``
        (shifts within a step of ``avoid`` [rad] are skipped: they were blocked already), in every grasp variant
        before any grasp that is not clear. Then a clear grasp whose arc end is reachable for only part of the
        turn (:data:`ROTATE_FRACTIONS`, largest first: the Rotate then turns that much, the next cycle the rest),
        since a grasp on a spoke fails in the approach. Without a clear shift: the reachable one with the largest
        clearance. Raises :class:`MotionPlanningError` if none is reachable."""
        c = self.config
        prev_valve = self.valve
        self.valve = valve
        try:
            n = int(round(c.max_grasp_shift / max(c.grasp_shift_step, 1e-3)))
            # Smallest first; of equal size, against the turn first (the arc end is what leaves the reach).
            sgn = 1.0 if rotate_angle >= 0.0 else -1.0
            shifts = sorted((k * c.grasp_shift_step for k in range(-n, n + 1)), key=lambda s: (abs(s), sgn * s))
            shifts = [s for s in shifts if all(abs(s - b) >= 0.99 * c.grasp_shift_step for b in avoid)]
            errors: list[str] = []
            spokes_known = bool(self.known_spokes() or avoid)
            clear, rest = [], []
            for k, variant in enumerate(self.variants(valve)):
                if not spokes_known:
                    clear.append((0.0, self.grasp_geometry(valve, rotate_angle, 0.0, variant), k))
                    continue
                for sh in shifts:
                    geo = self.grasp_geometry(valve, rotate_angle, sh, variant)
                    gap = self.spoke_clearance(geo)
                    (clear if gap >= c.spoke_clearance - 1e-6 else rest).append((sh, geo, k, gap))
            rest.sort(key=lambda x: -x[3])       # stable: variant, then shift order among equals
            passes = [(clear, rotate_angle)]
            if spokes_known:
                passes += [(clear, f * rotate_angle) for f in ROTATE_FRACTIONS] + [(rest, rotate_angle)]
            memo: dict[int, tuple[np.ndarray | None, str]] = {}   # pre-grasp and grasp checks, once per grasp
            for cands, angle in passes:
                found = self._first_reachable_candidate(motion, q0, valve, angle, [x[:3] for x in cands], errors,
                                                        spokes_known, memo)
                if found is not None:
                    return found
        finally:
            self.valve = prev_valve
        raise MotionPlanningError(motion, 'no reachable grasp: ' + ('; '.join(errors[:3]) or 'no candidate'),
                                  spokes_deg=[round(math.degrees(a), 1) for a in self.known_spokes()])

    def _first_reachable_candidate(self, motion: State, q0: np.ndarray, valve: ValveEstimate, angle: float,
                                   candidates: list[tuple[float, GraspGeometry, int]], errors: list[str],
                                   check_arc: bool, memo: dict[int, tuple[np.ndarray | None, str]]
                                   ) -> tuple[GraspGeometry, float] | None:
        """In order, a batch at a time (the best alone, then :data:`GRASP_CANDIDATE_BATCH` at once: the same
        first-passing choice as one by one), the first candidate of :meth:`_first_reachable_grasp` for an arc of
        ``angle`` [rad] (``memo``: see there); None if none passes."""
        Re = axis_angle_matrix(valve.R[:, 2], angle)
        first, size = 0, 1
        while first < len(candidates):
            found = self._first_reachable_grasp(motion, q0, valve, Re, candidates[first:first + size], errors,
                                                check_arc, memo)
            if found is not None:
                return found
            first, size = first + size, GRASP_CANDIDATE_BATCH
        return None

    def _first_reachable_grasp(self, motion: State, q0: np.ndarray, valve: ValveEstimate, Re: np.ndarray,
                               batch: list[tuple[float, GraspGeometry, int]], errors: list[str],
                               check_arc: bool, memo: dict[int, tuple[np.ndarray | None, str]] | None = None
                               ) -> tuple[GraspGeometry, float] | None:
        """The first of ``batch`` (shift [rad], geometry, variant index) whose pre-grasp and grasp poses are
        reachable from ``q0`` [14] [rad] and, with ``check_arc`` (spokes felt or grasps to avoid) or for a
        fallback variant, whose arc end (``Re``: the turn's rotation) is reachable from the grasp solution; else None,
        with why each failed appended to ``errors``. ``memo`` (by geometry): the pre-grasp and grasp checks of
        candidates seen before, ``(grasp solution [14] or None, why not)``: another arc for them checks only its end.

        Nothing felt yet, the height's variant: the nominal plan with the original checks (pre-grasp, grasp; the
        arc end is checked at the Rotate, from the grasped arm: from the start posture the local solver misses
        the nominal 90 deg arc end by ~5 cm / 14 deg, yet the Rotate plans and turns it). Else (spokes felt, or
        a fallback variant) the arc end too, from the grasp solution."""
        memo = {} if memo is None else memo
        what = [f'(grasp shift {math.degrees(s):+.0f} deg, variant {k})' for s, _, k in batch]
        todo = [i for i, (_, geo, _) in enumerate(batch) if id(geo) not in memo]
        if todo:
            ok_pre, _, err_pre = self._reachable_rows(q0, [batch[i][1].pregrasp for i in todo])
            rows = [i for m, i in enumerate(todo) if ok_pre[m]]
            ok_grasp, q_grasp, err_grasp = (self._reachable_rows(q0, [batch[i][1].grasp for i in rows]) if rows
                                            else (np.zeros(0, bool), np.zeros((0, 14)), []))
            for m, i in enumerate(todo):
                memo[id(batch[i][1])] = (None, _unreachable_text(motion, f'pre-grasp pose {what[i]}', err_pre[m]))
            for j, i in enumerate(rows):
                memo[id(batch[i][1])] = ((q_grasp[j], '') if ok_grasp[j] else
                                         (None, _unreachable_text(motion, f'grasp pose {what[i]}', err_grasp[j])))
        why = [memo[id(geo)][1] for _, geo, _ in batch]
        passed = [memo[id(geo)][0] is not None and not (check_arc or k > 0) for _, geo, k in batch]
        arc_rows = [i for i, (_, geo, k) in enumerate(batch) if memo[id(geo)][0] is not None and (check_arc or k > 0)]
        if arc_rows:
            ends = [{a: (valve.center + Re @ (batch[i][1].grasp[a][0] - valve.center), Re @ batch[i][1].grasp[a][1])
                     for a in ARMS} for i in arc_rows]
            q_start = np.array([memo[id(batch[i][1])][0] for i in arc_rows])
            ok_arc, _, err_arc = self._reachable_rows(q_start, ends, retry_seed=False)
            for m, i in enumerate(arc_rows):
                passed[i] = bool(ok_arc[m])
                if not ok_arc[m]:
                    why[i] = _unreachable_text(motion, f'arc end {what[i]}', err_arc[m])
        for i, (s, geo, _) in enumerate(batch):
            if passed[i]:
                return geo, s
            errors.append(why[i])
        return None


@contextmanager
def _grasp_planning() -> Iterator[None]:
    """The core grasp planner's :class:`CoreError` as the :class:`MotionPlanningError` of the Reach that asked."""
    try:
        yield
    except CoreError as exc:
        raise MotionPlanningError(State.REACHING, str(exc)) from exc


def _wrap(a: float) -> float:
    """Angle wrapped to [-pi, pi) [rad]."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class _RigidArc:
    """Both hands' start poses carried rigidly about the valve axis by the ValveArc's angle profile."""

    def __init__(self, arc: ValveArc, start: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> None:
        self.arc = arc
        self.start = {a: (np.asarray(start[a][0], float), np.asarray(start[a][1], float)) for a in ARMS}
        self.duration = arc.duration

    def angle(self, t: float) -> tuple[float, float, float]:
        return self.arc.angle(t)

    def block(self) -> np.ndarray:
        """``cvr_sample_targets`` block (kind 2): T, rotation, centre, axis, per arm p0 - c and R0."""
        a = self.arc
        return np.concatenate([[2.0, a.T, a.rotation], a.center, a.axis]
                              + [np.concatenate((self.start[arm][0] - a.center, self.start[arm][1].ravel()))
                                 for arm in ARMS])

    def sample(self, t: float) -> dict[str, Sample]:
        th, thd, _ = self.arc.angle(float(t))
        axis, c = self.arc.axis, self.arc.center
        rot = pin.exp3(axis * th)          # = axis_angle_matrix(axis, th), one C++ call at 1 kHz
        w = axis * thd
        wx, wy, wz = w.tolist()
        out = {}
        for a in ARMS:
            r = rot @ (self.start[a][0] - c)
            rx, ry, rz = r.tolist()
            # v = w x r, written out (np.cross costs ~20x more on 3-vectors)
            v = np.array((wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx))
            out[a] = (c + r, rot @ self.start[a][1], v, w)
        return out
