"""Grasp planning on the valve rim (paper Sec. III-A and Fig. 4).

Pure module (no rclpy). Everything in the torso frame [m]. From the valve data (centre, axis, radius) and
the rotation to perform, plan for each hand: pre-grasp (a small offset back from the valve), grasp (on the
rim), release (on the rim, where the Rotate arc ends) and disengage (the offset back from the release).

Grasp points are the rim points at the robot's left and right (9 and 3 o'clock as seen by the robot):
the radial direction is torso +y (left hand) / -y (right hand) projected onto the valve plane. Hand frames
follow Fig. 4: z into the valve face (= -valve z), x tangent to the rim, y = z x x. The tangent's sign is
chosen per hand so that x points "up" (torso +z): for a vertical valve in front of the robot both hands
then have the same orientation (least wrist roll), and the Eq. (6) error |x_d - x_m| is sign-independent.

Two grasp models live here, both in use:

* :func:`plan_grasps` is the paper's plan (Fig. 4): grasp points at 9/3 o'clock, with the release and disengage
  poses and the Rotate arc. :func:`check_reachability` and :func:`max_reachable_rotation` use it, and so does
  walking_node's stance check when ``ik.grasp_model`` is ``core``.
* :func:`plan_grasp_geometry` is what manipulation_node commands: :func:`plan_grasps`' grasp moved back along the
  rim to centre the Rotate arc (``arc_centering``), the hands pitched off the wrist limit (``grasp_pitch``),
  shifted away from spokes and adapted to the valve height (:class:`GraspVariant`, :func:`height_grasp_variant`).
  walking_node checks stances with it by default (``ik.grasp_model: manipulation``): the stance is then
  checked for the poses the arms will really be sent to. ``core`` stays as the paper's reference plan.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from coman_valve_ros.core.clik import DualArmClik
from coman_valve_ros.core.errors import CoreError, check_finite
from coman_valve_ros.core.kinematics import ARMS, axis_angle_matrix
from coman_valve_ros.core.trajectories import ValveArc

Pose = tuple[np.ndarray, np.ndarray]


@dataclass(frozen=True)
class ValveModel:
    """Valve in torso: ``center [3]`` [m], ``R [3,3]`` (z = rotation axis, out of the face toward the robot),
    ``radius`` of the rim (tube centre line) [m]."""

    center: np.ndarray
    R: np.ndarray
    radius: float

    def __post_init__(self) -> None:
        c = check_finite('valve center', self.center).reshape(3)
        R = check_finite('valve rotation', self.R).reshape(3, 3)
        if abs(np.linalg.det(R) - 1.0) > 1e-3 or np.abs(R.T @ R - np.eye(3)).max() > 1e-3:
            raise CoreError(f'valve R is not a rotation matrix: {R.tolist()}')
        if not (np.isfinite(self.radius) and self.radius > 0.0):
            raise CoreError(f'valve radius must be positive, got {self.radius!r}')
        object.__setattr__(self, 'center', c)
        object.__setattr__(self, 'R', R)

    @property
    def axis(self) -> np.ndarray:
        """Rotation axis (valve z) in torso."""
        return self.R[:, 2]

    @classmethod
    def facing_robot(cls, center: np.ndarray, radius: float) -> ValveModel:
        """A vertical valve whose face looks at the robot (axis = torso -x), x horizontal (torso -y)."""
        R = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        return cls(np.asarray(center, dtype=float), R, float(radius))


@dataclass(frozen=True)
class ArmGraspPlan:
    """Poses ``(p [3] [m], R [3,3])`` in torso of one hand through a valve turn.

    Attributes: pregrasp, grasp, release, disengage; rim_angle: grasp-point angle on the rim from valve x [rad].
    """

    pregrasp: Pose
    grasp: Pose
    release: Pose
    disengage: Pose
    rim_angle: float


@dataclass(frozen=True)
class GraspPlan:
    """Both hands' plan for turning ``valve`` by ``rotation`` [rad] (right-handed about the valve axis).

    ``arc`` is the Rotate trajectory (both hands on the rim, x tangent) lasting ``rotate_duration`` [s];
    :meth:`make_arc` builds it with another duration.
    """

    valve: ValveModel
    rotation: float
    left: ArmGraspPlan
    right: ArmGraspPlan
    arc: ValveArc

    def arm(self, arm: str) -> ArmGraspPlan:
        """Plan of ``arm`` ('left' | 'right')."""
        return {'left': self.left, 'right': self.right}[arm]

    def poses(self, which: str) -> dict[str, Pose]:
        """``{'left': pose, 'right': pose}`` of ``which`` in ('pregrasp', 'grasp', 'release', 'disengage')."""
        return {a: getattr(self.arm(a), which) for a in ARMS}

    def make_arc(self, T: float) -> ValveArc:
        """The Rotate arc with duration ``T`` [s]."""
        return ValveArc(self.valve.center, self.valve.R, self.valve.radius, self.arc.hand_angles, self.rotation,
                        T, self.arc.hand_frames)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def plan_grasps(valve: ValveModel, rotation: float, pregrasp_offset: float = 0.08,
                disengage_offset: float | None = None, rotate_duration: float = 6.0,
                grasp_angle_offset: float | str = 0.0) -> GraspPlan:
    """Plan grasp, pre-grasp, release and disengage poses of both hands and the Rotate arc.

    Args:
        valve: the valve in torso.
        rotation: valve rotation to perform [rad] (positive = right-handed about the valve axis).
        pregrasp_offset: distance [m] of the pre-grasp pose back from the grasp, along -hand z.
        disengage_offset: distance [m] of the disengage pose back from the release (default: pregrasp_offset).
        rotate_duration: duration of the Rotate arc [s].
        grasp_angle_offset: rotation [rad] of both grasp points along the rim (about the valve axis) away from
            9/3 o'clock; ``'centered'`` = ``-rotation / 2``, so the arc is symmetric about 9/3 o'clock and each
            wrist rolls only +-rotation/2 from its neutral (a 90 deg turn needs 45 deg of forearm roll
            instead of 90).
    Raises:
        CoreError: the valve axis is (nearly) parallel to the torso y axis (no left/right grasp points).
    """
    rotation = float(check_finite('rotation', rotation))
    if pregrasp_offset < 0.0:
        raise CoreError(f'pregrasp_offset must be >= 0, got {pregrasp_offset!r}')
    d_off = pregrasp_offset if disengage_offset is None else float(disengage_offset)
    z_v = valve.axis
    y_t, z_t = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    radial_left = y_t - (y_t @ z_v) * z_v
    if np.linalg.norm(radial_left) < 0.2:
        raise CoreError(f'valve axis {z_v.round(3).tolist()} is too close to the torso y axis for a '
                        'left/right grasp')
    radial_left = _unit(radial_left)
    offset = -0.5 * rotation if grasp_angle_offset == 'centered' else float(grasp_angle_offset)
    radial_left = axis_angle_matrix(z_v, offset) @ radial_left
    plans = {}
    angles, frames = {}, {}
    rot_end = axis_angle_matrix(z_v, rotation)
    for arm, radial in (('left', radial_left), ('right', -radial_left)):
        angle = float(np.arctan2(radial @ valve.R[:, 1], radial @ valve.R[:, 0]))
        tangent = np.cross(z_v, radial)
        # Both hands' x "up" (toward torso +z) for the least wrist roll; fall back to the rotation direction
        # when the tangent is horizontal (valve face up/down). With an offset grasp the sign is that of the
        # 9/3 o'clock tangent carried along, so both hands keep the same convention.
        up = axis_angle_matrix(z_v, -offset) @ tangent @ z_t
        sign = np.sign(up) if abs(up) > 1e-6 else (1.0 if rotation >= 0.0 else -1.0)
        x = sign * tangent
        z = -z_v
        R_grasp = np.column_stack((x, np.cross(z, x), z))
        p_grasp = valve.center + valve.radius * radial
        R_rel = rot_end @ R_grasp
        p_rel = valve.center + rot_end @ (p_grasp - valve.center)
        plans[arm] = ArmGraspPlan(pregrasp=(p_grasp - pregrasp_offset * z, R_grasp), grasp=(p_grasp, R_grasp),
                                  release=(p_rel, R_rel), disengage=(p_rel - d_off * R_rel[:, 2], R_rel),
                                  rim_angle=angle)
        angles[arm], frames[arm] = angle, R_grasp
    arc = ValveArc(valve.center, valve.R, valve.radius, angles, rotation, rotate_duration, frames)
    return GraspPlan(valve, rotation, plans['left'], plans['right'], arc)


@dataclass(frozen=True)
class ReachabilityReport:
    """Result of :func:`check_reachability`.

    Attributes:
        reachable: every pose (pre-grasp, grasp, arc samples, release, disengage) solved within tolerance.
        failures: names of the poses that did not converge, e.g. ``'left arc 3'``.
        min_margin: per arm, the smallest distance of any joint to its limit over all poses [rad].
        margin_joint: per arm, the name of the joint with that smallest margin.
        max_pos_err, max_rot_err: worst residuals [m], [rad].
        q_arc: per arm ``[n_arc, 7]`` joint solutions along the arc [rad].
    """

    reachable: bool
    failures: tuple[str, ...]
    min_margin: dict[str, float]
    margin_joint: dict[str, str]
    max_pos_err: float
    max_rot_err: float
    q_arc: dict[str, np.ndarray]


def check_reachability(clik: DualArmClik, plan: GraspPlan, q0: dict | None = None, n_arc: int = 13,
                       tol_pos: float = 1e-3, tol_rot: float = np.deg2rad(0.5)) -> ReachabilityReport:
    """Solve CLIK for every pose of ``plan`` in order (pre-grasp, grasp, ``n_arc`` arc samples, release,
    disengage), each warm-started from the previous one as the primitives would move, and report the
    joint-limit margins. ``q0``: start configuration per arm (default: the kinematics' current one)."""
    from coman_valve_ros import names

    q0 = q0 if q0 is not None else {a: clik.kin.arm_q(a) for a in ARMS}
    failures: list[str] = []
    margin = {a: np.inf for a in ARMS}
    mj = {a: '' for a in ARMS}
    pe_max = re_max = 0.0
    q_arc = {a: np.empty((n_arc, 7)) for a in ARMS}
    ts = np.linspace(0.0, plan.arc.duration, n_arc)
    for arm in ARMS:
        lo, hi = clik.limits[arm]
        ap = plan.arm(arm)
        seq = [('pregrasp', ap.pregrasp), ('grasp', ap.grasp)]
        seq += [(f'arc {i}', plan.arc.sample_arm(arm, float(t))[:2]) for i, t in enumerate(ts)]
        seq += [('release', ap.release), ('disengage', ap.disengage)]
        q = clik._arm_q(q0, arm)
        for name, pose in seq:
            # Random restarts only to find the first configurations; afterwards each pose is solved from the
            # previous one without restarts, as the arm moves continuously (no branch jumps).
            res = clik.solve({arm: q}, {arm: pose}, tol_pos, tol_rot,
                             restarts=5 if name in ('pregrasp', 'grasp') else 0)
            q = res.q[arm]
            pe_max, re_max = max(pe_max, res.pos_err[arm]), max(re_max, res.rot_err[arm])
            if not res.converged[arm]:
                failures.append(f'{arm} {name}')
            m = np.minimum(q - lo, hi - q)
            if m.min() < margin[arm]:
                margin[arm] = float(m.min())
                mj[arm] = names.ARM_JOINTS[arm][int(np.argmin(m))]
            if name.startswith('arc '):
                q_arc[arm][int(name[4:])] = q
    return ReachabilityReport(not failures, tuple(failures), margin, mj, pe_max, re_max, q_arc)


def max_reachable_rotation(clik: DualArmClik, valve: ValveModel, direction: float = 1.0,
                           limit: float = np.pi / 2, step: float = np.deg2rad(2.5), q0: dict | None = None,
                           tol_pos: float = 1e-3, tol_rot: float = np.deg2rad(0.5),
                           grasp_angle_offset: float | str = 0.0) -> tuple[float, dict]:
    """Largest valve rotation [rad] (sign of ``direction``, up to ``limit``) both hands can follow
    continuously from the planned grasp: each arc point is solved warm-started from the previous one without
    random restarts (as a tracking controller would move), so a branch jump does not count as reachable.

    Returns ``(angle [rad] with the sign of direction, {'left': q [7], 'right': q [7]} at that angle)``.
    """
    plan = plan_grasps(valve, float(np.sign(direction)) * limit, grasp_angle_offset=grasp_angle_offset)
    q = q0 if q0 is not None else {a: clik.kin.arm_q(a) for a in ARMS}
    res = clik.solve(q, plan.poses('grasp'), tol_pos, tol_rot)
    if not res.all_converged:
        return 0.0, res.q
    q = res.q
    reached = 0.0
    n = int(np.ceil(limit / step))
    for i in range(1, n + 1):
        th = float(np.sign(direction)) * min(i * step, limit)
        rot = axis_angle_matrix(valve.axis, th)
        targets = {a: (valve.center + rot @ (plan.arm(a).grasp[0] - valve.center), rot @ plan.arm(a).grasp[1])
                   for a in ARMS}
        r = clik.solve(q, targets, tol_pos, tol_rot, max_iter=100, restarts=0)
        if not r.all_converged:
            break
        q, reached = r.q, th
    return reached, q


# ------------------------------------------------------------------ the grasp manipulation_node commands
class RimValve(Protocol):
    """What :func:`plan_grasp_geometry` reads of a valve (a :class:`ValveModel` or manipulation's
    ``ValveEstimate``): ``center [3]`` [m] and ``R [3,3]`` in torso (z = rotation axis), rim ``radius`` [m]."""

    center: np.ndarray
    R: np.ndarray
    radius: float


@dataclass
class GraspGeometry:
    """Where the hands go on the rim (torso): per arm ``pregrasp``/``grasp`` (p [m], R) and the rim ``angles``
    [rad] of the grasp points in the valve x-y plane (from valve x, right-handed about valve z)."""

    pregrasp: dict[str, tuple[np.ndarray, np.ndarray]]
    grasp: dict[str, tuple[np.ndarray, np.ndarray]]
    angles: dict[str, float]


@dataclass(frozen=True)
class GraspVariant:
    """Where on the rim and from which side the hands grasp: ``droop`` [rad] both grasp points moved down the
    rim from 9/3 o'clock (negative: up), ``approach_tilt`` [rad] each hand turned about its own x (the rim
    tangent; positive approaches from above on the left, mirrored on the right)."""

    droop: float = 0.0
    approach_tilt: float = 0.0


# Valve centre height in torso [m] -> (droop, approach tilt) [deg], from a reachability sweep of sim/coman.urdf
# (IkStanceEvaluator over droop x tilt, 60 deg turns, radius 0.10/0.15/0.20 m, stances 0.20-0.33 m, lateral
# +-0.04 m; the best of each height row kept): with the hands at 9/3 o'clock COMAN turns valves whose centre is
# at most ~0.03 m from the torso origin's height (Wrj1 +-0.52 rad and the shoulder limit the palm-forward
# wrist); lower grasp points serve higher valves, higher grasp points lower ones. Flat at 0 around the torso
# height, where the paper's grasp works (the default mission).
_HEIGHT_TABLE_Z = (-0.08, -0.033, 0.0, 0.03, 0.067, 0.117, 0.217, 0.317)
_HEIGHT_TABLE_DROOP = (-40.0, -20.0, 0.0, 0.0, 20.0, 30.0, 40.0, 60.0)
_HEIGHT_TABLE_TILT = (40.0, 40.0, 0.0, 0.0, 0.0, 0.0, -40.0, -30.0)


def height_grasp_variant(center_z: float) -> GraspVariant:
    """The grasp variant for a valve centre ``center_z`` [m] above the torso origin (interpolated in the
    measured table above, held constant beyond its ends). Raises :class:`CoreError` if it is not finite."""
    z = float(center_z)
    if not math.isfinite(z):
        raise CoreError(f'valve centre height {center_z!r} is not finite')
    return GraspVariant(math.radians(float(np.interp(z, _HEIGHT_TABLE_Z, _HEIGHT_TABLE_DROOP))),
                        math.radians(float(np.interp(z, _HEIGHT_TABLE_Z, _HEIGHT_TABLE_TILT))))


def grasp_variants(center_z: float, step: float = math.radians(15.0)) -> list[GraspVariant]:
    """:func:`height_grasp_variant` first, then its neighbours (droop +-``step``, tilt +-``step`` [rad]),
    nearest first: the fallbacks manipulation's grasp choice tries when the first is unreachable."""
    v = height_grasp_variant(center_z)
    out = [v]
    for dd, dt in ((step, 0.0), (-step, 0.0), (0.0, step), (0.0, -step), (step, -step), (-step, step)):
        out.append(GraspVariant(v.droop + dd, v.approach_tilt + dt))
    return out


def plan_grasp_geometry(valve: RimValve, rotate_angle: float, pregrasp_offset: float,
                        arc_centering: float = 0.5, grasp_pitch: float = 0.0,
                        grasp_shift: float = 0.0, variant: GraspVariant = GraspVariant()) -> GraspGeometry:
    """Grasp and pre-grasp poses of both hands from :func:`plan_grasps` (rim points at the robot's left/right,
    hand z into the face, x tangent and "up", pre-grasp ``pregrasp_offset`` [m] back along hand z), turned back
    about the valve axis by ``arc_centering`` x ``rotate_angle`` [rad] so that the Rotate arc is centred on the 3
    and 9 o'clock points (0 = start there as :func:`plan_grasps` plans). Centred, a 90 deg turn stays within
    COMAN's wrist and shoulder ranges; starting at 3/9 o'clock it does not (measured with the reachability check).
    ``grasp_pitch`` [rad] tilts each hand about its own y axis (mirrored: +left, -right) so that the wrist
    pitch joint Wrj1 (+-0.52 rad), which a 90 deg turn sweeps over ~1 rad, starts away from its limit; the rim
    tangent stays within cos(pitch) of hand x (the SoftHand captures up to 45 deg).
    ``grasp_shift`` [rad]: both grasp points moved further along the rim (right-handed about the valve axis),
    e.g. away from a spoke (manipulation's grasp choice); 0 = the nominal grasp the walking placement checks.
    ``variant``: the grasp adapted to the valve height (:func:`height_grasp_variant`): both grasp points moved
    ``variant.droop`` [rad] down the rim (mirrored about the valve's vertical), each hand turned
    ``variant.approach_tilt`` [rad] about its own x (the rim tangent: still a wrap grasp of the tube, approached
    from below or above).

    Raises:
        CoreError: ``'grasp planning failed: ...'`` when :func:`plan_grasps` does (invalid valve, axis along y).
    """
    try:
        plan = plan_grasps(ValveModel(valve.center, valve.R, valve.radius), rotate_angle, pregrasp_offset)
    except CoreError as exc:
        raise CoreError(f'grasp planning failed: {exc}') from exc
    shift = -arc_centering * rotate_angle + grasp_shift
    Rs = axis_angle_matrix(valve.R[:, 2], shift)

    mirror = {'left': 1.0, 'right': -1.0}
    # A positive angle about the valve axis (toward the robot) moves the left (robot's left) rim point down and
    # the right one up, hence the mirrored droop.
    Rd = {a: Rs @ axis_angle_matrix(valve.R[:, 2], mirror[a] * variant.droop) for a in ARMS}

    def turn(pose: tuple[np.ndarray, np.ndarray], arm: str) -> tuple[np.ndarray, np.ndarray]:
        s = mirror[arm]
        tilt = (axis_angle_matrix(np.array([0.0, 1.0, 0.0]), s * grasp_pitch)
                @ axis_angle_matrix(np.array([1.0, 0.0, 0.0]), s * variant.approach_tilt))
        return valve.center + Rd[arm] @ (pose[0] - valve.center), Rd[arm] @ pose[1] @ tilt

    grasp = {a: turn(plan.arm(a).grasp, a) for a in ARMS}
    # Pre-grasp straight back along the (tilted) approach axis, so the approach is a pure z motion.
    pre = {a: (grasp[a][0] - pregrasp_offset * grasp[a][1][:, 2], grasp[a][1]) for a in ARMS}
    return GraspGeometry(pre, grasp, {a: plan.arm(a).rim_angle + shift + mirror[a] * variant.droop for a in ARMS})
