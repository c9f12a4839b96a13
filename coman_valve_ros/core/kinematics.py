"""Dual-arm kinematics of the COMAN-like robot in the torso frame (paper's Sigma_t), with Pinocchio.

Pure module (no rclpy). Conventions (team-wide, see README.md, section Architecture):

* every pose/Jacobian returned here is expressed in the URDF link ``torso`` (x forward, y left, z up) [m];
* Jacobians are ``[6, 7]``: rows 0-2 the linear velocity of the hand-frame origin [m/s per rad/s], rows 3-5
  the angular velocity [rad/s per rad/s], both expressed in ``torso``; columns follow
  ``names.ARM_JOINTS[arm]`` (shoulder -> wrist);
* joints of the URDF that are not in ``names.ROBOT_JOINTS`` (fingers, sensors, ...) are locked at zero;
  waist, legs and neck are inputs (set them with :meth:`DualArmKinematics.update`), never controlled here.

Two evaluation paths share one model:

* :class:`DualArmKinematics` - stateful, single configuration, Pinocchio (fast per call, cached data). Its
  1 kHz queries (:meth:`DualArmKinematics.hands`, :meth:`DualArmKinematics.arm_inverse_inertias`) run on a
  second, arms-only Pinocchio model whose world frame is ``torso``: everything in torso and the arm blocks of
  the inertia depend on the 14 arm joints only, so the result is the same with half the joints and no frame
  change;
* :class:`ArmChain` - stateless, *batched* numpy forward kinematics + Jacobian of one arm for N
  configurations at once (used by vectorised CLIK and the benchmarks). Tests check both agree.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from coman_valve_ros import names
from coman_valve_ros.core.errors import ModelError, NonFiniteInput

ARMS = ('left', 'right')
HAND_FRAMES = {'left': names.FRAME_LEFT_HAND, 'right': names.FRAME_RIGHT_HAND}
FT_FRAMES = {'left': 'left_ft_sensor', 'right': 'right_ft_sensor'}

Pose = tuple[np.ndarray, np.ndarray]
_TRIU7 = np.triu(np.ones((7, 7), bool))  # crba fills the upper triangle only


def default_urdf_path() -> Path:
    """The robot URDF of the simulation package (``sim/coman.urdf``)."""
    try:
        from coman_valve_ros.model import coman_urdf_path
    except ImportError as exc:  # coman_valve_ros.model provides the path helper
        raise ModelError('coman_valve_ros.model.coman_urdf_path is not available; '
                         'pass the URDF path explicitly') from exc
    return Path(coman_urdf_path())


def _check_arm(arm: str) -> str:
    if arm not in ARMS:
        raise ValueError(f"arm must be 'left' or 'right', got {arm!r}")
    return arm


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices of ``v[..., 3]`` -> ``[..., 3, 3]``."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def axis_angle_matrix(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation matrices about unit ``axis[3]`` (or ``[..., 3]``) by ``angle[...]`` [rad]."""
    angle = np.asarray(angle, dtype=float)
    k = skew(np.broadcast_to(axis, angle.shape + (3,)))
    s, c = np.sin(angle)[..., None, None], np.cos(angle)[..., None, None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def _wrench_moved(Rs: np.ndarray, r: np.ndarray, w: np.ndarray) -> np.ndarray:
    """A wrench ``w`` [N, Nm] given in a frame of rotation ``Rs`` (in torso) at its origin, re-expressed in torso
    about a point ``r`` [m] from that origin: ``[Rs f ; Rs m + r x Rs f]``."""
    out = np.empty(6)
    out[:3] = f = Rs @ w[:3]
    out[3:] = Rs @ w[3:]
    # + r x f, written out: np.cross costs ~20x more on 3-vectors
    rx, ry, rz = r.tolist()
    fx, fy, fz = f.tolist()
    out[3] += ry * fz - rz * fy
    out[4] += rz * fx - rx * fz
    out[5] += rx * fy - ry * fx
    return out


@dataclass(frozen=True)
class ArmChain:
    """Serial chain torso -> 7 revolute arm joints -> hand frame, as constant transforms + joint axes.

    Extracted from the Pinocchio model at construction; evaluated with numpy for N configurations at once.

    Attributes:
        arm: 'left' | 'right'.
        joint_names: the 7 joint names (shoulder -> wrist).
        rot0, pos0: ``[7, 3, 3]``, ``[7, 3]`` placement of joint k's frame in joint k-1's frame at q_k-1 = 0
            (k = 0: in torso) [m].
        axes: ``[7, 3]`` unit joint axes in their own joint frames.
        hand_rot, hand_pos: hand frame in the last joint's frame [m].
        lower, upper: joint limits [rad].
        ft_joint, ft_rot, ft_pos: the forearm F/T sensor frame: index (0-6) of the joint whose moving frame it
            is fixed to, and its placement in that frame [m] (None when the URDF has no such frame).
    """

    arm: str
    joint_names: tuple[str, ...]
    rot0: np.ndarray
    pos0: np.ndarray
    axes: np.ndarray
    hand_rot: np.ndarray
    hand_pos: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    ft_joint: int | None = None
    ft_rot: np.ndarray | None = None
    ft_pos: np.ndarray | None = None

    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Batched forward kinematics.

        Args:
            q: ``[N, 7]`` (or ``[7]``) joint angles [rad].
        Returns:
            ``(p [N,3] [m], R [N,3,3], J [N,6,7])`` of the hand frame in torso (J as in the module doc).
        """
        q = np.asarray(q, dtype=float)
        single = q.ndim == 1
        q = np.atleast_2d(q)
        n = q.shape[0]
        R = np.broadcast_to(np.eye(3), (n, 3, 3))
        p = np.zeros((n, 3))
        z = np.empty((n, 7, 3))
        o = np.empty((n, 7, 3))
        for k in range(7):
            p = p + R @ self.pos0[k]
            R = R @ self.rot0[k]
            z[:, k] = R @ self.axes[k]
            o[:, k] = p
            R = R @ axis_angle_matrix(self.axes[k], q[:, k])
        p_h = p + R @ self.hand_pos
        R_h = R @ self.hand_rot
        J = np.empty((n, 6, 7))
        J[:, :3, :] = np.cross(z, p_h[:, None, :] - o).transpose(0, 2, 1)
        J[:, 3:, :] = z.transpose(0, 2, 1)
        if single:
            return p_h[0], R_h[0], J[0]
        return p_h, R_h, J


class DualArmKinematics:
    """Kinematics of both 7-DOF arms in the torso frame (Pinocchio model of the robot URDF).

    Stateful: :meth:`update` sets joint positions (any subset; the rest keep their values, initially 0 or
    the nearest limit); every query is evaluated lazily once per update (cached Pinocchio data).
    """

    def __init__(self, model: pin.Model, urdf_path: str | None = None) -> None:
        self.model = model
        self.data = model.createData()
        self.urdf_path = urdf_path
        self._idx_q: dict[str, int] = {}
        self._idx_v: dict[str, int] = {}
        for jid in range(1, model.njoints):
            j = model.joints[jid]
            if j.nq != 1:
                raise ModelError(f'joint {model.names[jid]!r} has nq={j.nq}; only 1-DOF joints supported')
            self._idx_q[model.names[jid]] = j.idx_q
            self._idx_v[model.names[jid]] = j.idx_v
        missing = [n for a in ARMS for n in names.ARM_JOINTS[a] if n not in self._idx_q]
        if missing:
            raise ModelError(f'URDF lacks arm joints {missing}')
        self.arm_v = {a: np.array([self._idx_v[n] for n in names.ARM_JOINTS[a]]) for a in ARMS}
        self.arm_qi = {a: np.array([self._idx_q[n] for n in names.ARM_JOINTS[a]]) for a in ARMS}
        self.both_v = np.concatenate([self.arm_v['left'], self.arm_v['right']])
        # Column selectors: slices when an arm's joints are contiguous in v (faster than fancy indexing).
        self._sel = {a: (slice(int(v[0]), int(v[0]) + 7) if np.all(np.diff(v) == 1) else v)
                     for a, v in self.arm_v.items()}
        self._name_maps: dict[tuple[str, ...], tuple[np.ndarray, np.ndarray]] = {}
        self._fid = {}
        for f in (names.FRAME_TORSO, names.FRAME_BASE, *HAND_FRAMES.values(), *FT_FRAMES.values(),
                  names.FRAME_CAMERA):
            if model.existFrame(f):
                self._fid[f] = model.getFrameId(f)
        for f in (names.FRAME_TORSO, *HAND_FRAMES.values()):
            if f not in self._fid:
                raise ModelError(f'URDF lacks frame {f!r}')
        self._fid_t = self._fid[names.FRAME_TORSO]
        self._fid_lh, self._fid_rh = self._fid[HAND_FRAMES['left']], self._fid[HAND_FRAMES['right']]
        lo, hi = model.lowerPositionLimit, model.upperPositionLimit
        self.q = np.clip(np.zeros(model.nq), np.where(np.isfinite(lo), lo, -np.inf),
                         np.where(np.isfinite(hi), hi, np.inf))
        self._kin_ok = False
        self._M_ok = False
        self._M: np.ndarray | None = None
        self._build_arms_model()
        self.chains = {a: self._extract_chain(a) for a in ARMS}

    # ----------------------------------------------------------------------------------------- build
    @classmethod
    def from_urdf(cls, path: str | Path | None = None) -> DualArmKinematics:
        """Load the robot URDF (default: the simulation's ``sim/coman.urdf``) as a fixed-base model rooted at
        ``base``, locking every joint that is not in ``names.ROBOT_JOINTS`` at 0 (or its nearest limit)."""
        path = Path(path) if path is not None else default_urdf_path()
        if not path.is_file():
            raise ModelError(f'URDF not found: {path}')
        try:
            full = pin.buildModelFromUrdf(str(path))
        except Exception as exc:  # Pinocchio raises plain RuntimeError/ValueError on parse errors
            raise ModelError(f'cannot parse URDF {path}: {exc}') from exc
        robot = set(names.ROBOT_JOINTS)
        lock = [jid for jid in range(1, full.njoints) if full.names[jid] not in robot]
        q_ref = np.clip(pin.neutral(full), full.lowerPositionLimit, full.upperPositionLimit)
        model = pin.buildReducedModel(full, lock, q_ref) if lock else full
        return cls(model, str(path))

    def _build_arms_model(self) -> None:
        """The arms-only model of the fast path: every non-arm joint locked (waist, legs, neck: none of them
        moves the arms relative to the torso), re-rooted so that its world frame is ``torso``.

        Valid for kinematics and the joint-space inertia (``crba``, M^-1) only: its gravity is not re-expressed.
        """
        m = self.model
        arm_names = [*names.ARM_JOINTS['left'], *names.ARM_JOINTS['right']]
        lock = [j for j in range(1, m.njoints) if m.names[j] not in set(arm_names)]
        ma = pin.buildReducedModel(m, lock, self.q) if lock else m.copy()
        if [ma.names[j] for j in range(1, ma.njoints)] != arm_names:
            raise ModelError(f'arms-only model has joints {list(ma.names)[1:]}, expected {arm_names}')
        if not ma.existFrame(names.FRAME_TORSO):
            raise ModelError(f'URDF lacks frame {names.FRAME_TORSO!r}')
        ft = ma.getFrameId(names.FRAME_TORSO)
        if ma.frames[ft].parentJoint != 0:
            raise ModelError('torso frame is not on the fixed base of the arms-only model')
        t_inv = ma.frames[ft].placement.inverse()
        for j in range(1, ma.njoints):
            if ma.parents[j] == 0:  # shoulder joints: placement in torso instead of base
                ma.jointPlacements[j] = t_inv * ma.jointPlacements[j]
        for i in range(ma.nframes):
            if ma.frames[i].parentJoint == 0:
                fr = ma.frames[i]
                fr.placement = t_inv * fr.placement
                ma.frames[i] = fr
        self._am, self._ad = ma, ma.createData()
        self._loads: tuple | None = None     # what sensor_loads needs, on first use
        self._gravity: tuple | None = None   # (waist joint angles, gravity in torso [m/s^2]) of sensor_loads
        self._am_fid = (ma.getFrameId(HAND_FRAMES['left']), ma.getFrameId(HAND_FRAMES['right']))
        # F/T sensor frames (on the forearms) for the 1 kHz wrench re-expression; None = full-model path
        self._am_ft_fid = ({a: ma.getFrameId(f) for a, f in FT_FRAMES.items()}
                           if all(ma.existFrame(f) for f in FT_FRAMES.values()) else None)
        self._am_qi = np.concatenate([self.arm_qi['left'], self.arm_qi['right']])
        self._am_q = self.q[self._am_qi]
        self._am_kin_ok = False
        self._am_minv_ok = False
        # [2, 7, 7] view of the diagonal blocks of data.Minv (Eigen storage, written in place by computeMinv;
        # the arms are independent branches so the off-diagonal blocks are zero).
        pin.computeMinverse(ma, self._ad, self._am_q)
        mi = self._ad.Minv
        if mi.shape != (14, 14) or mi.flags['OWNDATA'] or not np.shares_memory(mi, self._ad.Minv):
            raise ModelError('Pinocchio data.Minv is not exposed by reference; cannot view its arm blocks')
        st = mi.strides
        self._am_minv_blocks = np.lib.stride_tricks.as_strided(mi, (2, 7, 7), (7 * (st[0] + st[1]), *st),
                                                               writeable=False)

    def _extract_chain(self, arm: str) -> ArmChain:
        m, d = self.model, self.model.createData()
        q = self.q.copy()
        q[self.arm_qi[arm]] = 0.0
        pin.forwardKinematics(m, d, q)
        pin.updateFramePlacements(m, d)
        pin.computeJointJacobians(m, d, q)
        jids = [m.getJointId(n) for n in names.ARM_JOINTS[arm]]
        for k in range(1, 7):
            if m.parents[jids[k]] != jids[k - 1]:
                raise ModelError(f'{names.ARM_JOINTS[arm][k]} is not a child of {names.ARM_JOINTS[arm][k - 1]}')
        torso = d.oMf[self._fid[names.FRAME_TORSO]]
        hand = d.oMf[self._fid[HAND_FRAMES[arm]]]
        if m.frames[self._fid[HAND_FRAMES[arm]]].parentJoint != jids[-1]:
            raise ModelError(f'{HAND_FRAMES[arm]} is not attached after {names.ARM_JOINTS[arm][-1]}')
        rot0, pos0, axes = np.empty((7, 3, 3)), np.empty((7, 3)), np.empty((7, 3))
        prev = torso
        for k, jid in enumerate(jids):
            rel = prev.actInv(d.oMi[jid])
            rot0[k], pos0[k] = rel.rotation, rel.translation
            col = pin.getJointJacobian(m, d, jid, pin.LOCAL)[:, m.joints[jid].idx_v]
            if np.linalg.norm(col[:3]) > 1e-9 or abs(np.linalg.norm(col[3:]) - 1.0) > 1e-9:
                raise ModelError(f'{names.ARM_JOINTS[arm][k]} is not a revolute joint')
            axes[k] = col[3:]
            prev = d.oMi[jid]
        rel = prev.actInv(hand)
        lo, hi = self.joint_limits(arm)
        ft = (None, None, None)
        fid = self._fid.get(FT_FRAMES[arm])
        if fid is not None and m.frames[fid].parentJoint in jids:
            place = m.frames[fid].placement       # in the moving frame of its joint, as Pinocchio's oMi
            ft = (jids.index(m.frames[fid].parentJoint), place.rotation.copy(), place.translation.copy())
        return ArmChain(arm, names.ARM_JOINTS[arm], rot0, pos0, axes, rel.rotation.copy(),
                        rel.translation.copy(), lo, hi, *ft)

    # ---------------------------------------------------------------------------------------- state
    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names of all unlocked joints of the model (configuration order)."""
        return tuple(self.model.names[1:])

    def update(self, q: Mapping[str, float]) -> None:
        """Set joint positions [rad] by name (any subset; the others keep their values).

        Names not in the model (e.g. ``LSoftHandSynergy``) are ignored. Raises NonFiniteInput on NaN/inf.
        """
        for name, value in q.items():
            i = self._idx_q.get(name)
            if i is None:
                continue
            v = float(value)
            if not np.isfinite(v):
                raise NonFiniteInput(f'joint position {name}', value)
            self.q[i] = v
        self._invalidate()

    def update_positions(self, joint_names: Sequence[str], positions: np.ndarray) -> None:
        """Fast :meth:`update` from parallel arrays (e.g. a JointState's ``name`` and ``position``) [rad].

        The name -> index map is cached per distinct name list; unknown names are ignored.
        """
        key = tuple(joint_names)
        maps = self._name_maps.get(key)
        if maps is None:
            pairs = [(self._idx_q[n], i) for i, n in enumerate(key) if n in self._idx_q]
            maps = (np.array([a for a, _ in pairs], int), np.array([b for _, b in pairs], int))
            self._name_maps[key] = maps
        vals = np.asarray(positions, dtype=float)[maps[1]]
        # one dot product instead of isfinite + all (NaN/inf propagate; a huge finite value that overflows
        # is sorted out by the exact check below)
        if not math.isfinite(vals @ vals) and not np.all(np.isfinite(vals)):
            bad = [key[int(i)] for i, v in zip(maps[1], vals) if not np.isfinite(v)]
            raise NonFiniteInput(f'joint positions {bad}', vals)
        self.q[maps[0]] = vals
        self._kin_ok = self._M_ok = self._am_kin_ok = self._am_minv_ok = False

    def set_arm_q(self, arm: str, q: np.ndarray) -> None:
        """Set the 7 joint angles [rad] of one arm (order of ``names.ARM_JOINTS[arm]``)."""
        q = np.asarray(q, dtype=float)
        if q.shape != (7,):
            raise ValueError(f'arm q must have shape (7,), got {q.shape}')
        if not np.all(np.isfinite(q)):
            raise NonFiniteInput(f'{arm} arm q', q)
        self.q[self.arm_qi[_check_arm(arm)]] = q
        self._invalidate()

    def arm_q(self, arm: str) -> np.ndarray:
        """Current 7 joint angles [rad] of ``arm`` (copy)."""
        return self.q[self.arm_qi[_check_arm(arm)]].copy()

    def q_dict(self) -> dict[str, float]:
        """All unlocked joint positions [rad] by name."""
        return {n: float(self.q[i]) for n, i in self._idx_q.items()}

    def _invalidate(self) -> None:
        self._kin_ok = self._M_ok = self._am_kin_ok = self._am_minv_ok = False

    def _arms_q(self) -> np.ndarray:
        """The 14 arm joint angles of the arms-only model, taken from ``self.q`` when they may have changed."""
        if not (self._am_kin_ok or self._am_minv_ok):
            self._am_q = self.q[self._am_qi]
        return self._am_q

    def _kin(self) -> None:
        if not self._kin_ok:
            # computeJointJacobians also runs the forward kinematics (oMi).
            pin.computeJointJacobians(self.model, self.data, self.q)
            pin.updateFramePlacements(self.model, self.data)
            self._kin_ok = True

    def _frame_in_torso(self, frame: str) -> Pose:
        self._kin()
        fid = self._fid.get(frame)
        if fid is None:
            raise ModelError(f'URDF lacks frame {frame!r}')
        t = self.data.oMf[self._fid[names.FRAME_TORSO]]
        f = self.data.oMf[fid]
        Rt = t.rotation
        return Rt.T @ (f.translation - t.translation), Rt.T @ f.rotation

    # -------------------------------------------------------------------------------------- queries
    def hand_pose(self, arm: str) -> Pose:
        """Hand frame (``left_hand``/``right_hand``) in torso: ``(p [3] [m], R [3,3])``."""
        return self._frame_in_torso(HAND_FRAMES[_check_arm(arm)])

    def hand_jacobian(self, arm: str) -> np.ndarray:
        """``[6, 7]`` geometric Jacobian of the hand frame w.r.t. the arm joints, in torso (see module doc)."""
        self._kin()
        Rt = self.data.oMf[self._fid[names.FRAME_TORSO]].rotation
        J = pin.getFrameJacobian(self.model, self.data, self._fid[HAND_FRAMES[_check_arm(arm)]],
                                 pin.LOCAL_WORLD_ALIGNED)[:, self.arm_v[arm]]
        return np.vstack((Rt.T @ J[:3], Rt.T @ J[3:]))

    def hands(self, local: bool = False, J_out: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Both hands at once (fast path for the 1 kHz planner).

        Args:
            local: express each Jacobian in its own hand frame (``blockdiag(R^T, R^T) J``, the ``eJ`` of the
                paper's Eqs. (3)-(4), Pinocchio's LOCAL) instead of torso.
            J_out: C-contiguous ``[2, 6, 7]`` array to write the Jacobians into (a caller that keeps one buffer,
                e.g. for the compiled planner core), else a new array.
        Returns ``(p [2,3] [m], R [2,3,3], J [2,6,7])``, p and R in torso, index 0 = left, 1 = right.
        """
        m, d = self._am, self._ad
        fl, fr = self._am_fid
        if not self._am_kin_ok:
            H = np.array((*self._am_forward(),))
        else:
            oMf = d.oMf
            H = np.array((oMf[fl].homogeneous, oMf[fr].homogeneous))
        J = np.empty((2, 6, 7)) if J_out is None else J_out
        ref = pin.LOCAL if local else pin.LOCAL_WORLD_ALIGNED
        J[0] = pin.getFrameJacobian(m, d, fl, ref)[:, :7]
        J[1] = pin.getFrameJacobian(m, d, fr, ref)[:, 7:]
        return H[:, :3, 3], H[:, :3, :3], J

    def hand_rotations(self) -> np.ndarray:
        """``[2, 3, 3]`` hand orientations in torso (0 = left, 1 = right): :meth:`hands` without the Jacobians."""
        if not self._am_kin_ok:
            H = np.array(self._am_forward())
        else:
            oMf = self._ad.oMf
            H = np.array((oMf[self._am_fid[0]].homogeneous, oMf[self._am_fid[1]].homogeneous))
        return H[:, :3, :3]

    def _am_forward(self) -> tuple[np.ndarray, np.ndarray]:
        """Arms-only model: joint Jacobians and forward kinematics (oMi; world = torso) and both hand frames
        (oMf) for the current configuration; returns the hands' homogeneous transforms."""
        m, d = self._am, self._ad
        pin.computeJointJacobians(m, d, self._arms_q())
        self._am_kin_ok = True
        return (pin.updateFramePlacement(m, d, self._am_fid[0]).homogeneous,
                pin.updateFramePlacement(m, d, self._am_fid[1]).homogeneous)

    def camera_pose(self) -> Pose:
        """Link ``camera`` (optical frame: z forward, x right, y down) in torso: ``(p [m], R)``."""
        return self._frame_in_torso(names.FRAME_CAMERA)

    def ft_sensor_pose(self, arm: str) -> Pose:
        """Forearm F/T sensor link (``left_ft_sensor``/``right_ft_sensor``) in torso: ``(p [m], R)``."""
        return self._frame_in_torso(FT_FRAMES[_check_arm(arm)])

    def torso_pose_in_base(self) -> Pose:
        """Link ``torso`` in link ``base`` (depends on the waist joints): ``(p [m], R)``."""
        self._kin()
        b = self.data.oMf[self._fid[names.FRAME_BASE]] if names.FRAME_BASE in self._fid else pin.SE3.Identity()
        rel = b.actInv(self.data.oMf[self._fid[names.FRAME_TORSO]])
        return rel.translation.copy(), rel.rotation.copy()

    def sensor_loads(self) -> np.ndarray:
        """``[2, 6]`` per arm (0 = left) the load its own weight puts on the forearm F/T sensor: what hangs below
        the sensor (the sensor link, the wrist links, the hand with its fingers) under gravity, in torso at the
        hand origin [N, Nm], the convention of :meth:`sensor_wrench_to_hand` (force m g, moment (c - p_hand) x m g).

        A reading minus this is the contact load alone. Gravity is taken along -z of the link ``base`` (the
        simulator's fixed, upright base; a floating base would take the IMU's); the torso's tilt from the waist
        joints is included. Inertial loads of the moving hand are not (the motions are slow).
        """
        m, d = self._am, self._ad
        if self._loads is None:
            self._loads = self._load_model()
        wrist_ids, sensor_fids, sensor_mass = self._loads
        # (centerOfMass runs the forward kinematics of the same q: oMi stay what the Jacobians were made with)
        pin.centerOfMass(m, d, self._arms_q(), True)
        waist = tuple(self.q[self._idx_q[n]] for n in names.WAIST_JOINTS if n in self._idx_q)
        if self._gravity is None or self._gravity[0] != waist:   # the torso's tilt changes with the waist only
            self._gravity = (waist, self.torso_pose_in_base()[1].T @ np.array([0.0, 0.0, -9.81]))
        gx, gy, gz = self._gravity[1]
        out = np.empty((2, 6))
        for k in range(2):
            j = wrist_ids[k]
            p_s = pin.updateFramePlacement(m, d, sensor_fids[k]).translation
            mass = d.mass[j] + sensor_mass[k]
            c = (d.mass[j] * d.oMi[j].act(d.com[j]) + sensor_mass[k] * p_s) / mass
            rx, ry, rz = (c - pin.updateFramePlacement(m, d, self._am_fid[k]).translation).tolist()
            fx, fy, fz = mass * gx, mass * gy, mass * gz
            # (written out: np.cross costs ~20 us per call at this size)
            out[k] = (fx, fy, fz, ry * fz - rz * fy, rz * fx - rx * fz, rx * fy - ry * fx)
        return out

    def _load_model(self) -> tuple[tuple[int, int], tuple[int, int], tuple[float, float]]:
        """(first joint after each sensor, the sensor frames, the sensor links' masses [kg] from the URDF: the
        model merged them into the forearms)."""
        import xml.etree.ElementTree as ET

        m = self._am
        if self._am_ft_fid is None:
            raise ModelError('URDF lacks the F/T sensor frames')
        wrists = tuple(m.getJointId(names.ARM_JOINTS[a][5]) for a in ARMS)
        masses = []
        root = ET.parse(self.urdf_path).getroot() if self.urdf_path else None
        for a in ARMS:
            link = None if root is None else root.find(f"link[@name='{FT_FRAMES[a]}']/inertial/mass")
            masses.append(0.0 if link is None else float(link.get('value', 0.0)))
        return wrists, (self._am_ft_fid['left'], self._am_ft_fid['right']), (masses[0], masses[1])

    def sensor_wrench_to_hand(self, arm: str, wrench_sensor: np.ndarray) -> np.ndarray:
        """Re-express a wrench measured in the F/T sensor frame (at its origin) in torso at the hand origin.

        Args:
            wrench_sensor: ``[fx fy fz mx my mz]`` [N, Nm] in the sensor frame.
        Returns:
            ``[6]`` [N, Nm]: force rotated into torso, moment about the hand-frame origin, in torso.
        """
        w = np.asarray(wrench_sensor, dtype=float)
        # (one dot product instead of isfinite + all: NaN/inf propagate; overflow is sorted out exactly)
        if w.shape != (6,) or not math.isfinite(w @ w) and not np.all(np.isfinite(w)):
            raise NonFiniteInput(f'{arm} wrench', wrench_sensor)
        if self._am_ft_fid is None:
            ps, Rs = self.ft_sensor_pose(arm)
            ph, _ = self.hand_pose(arm)
            return _wrench_moved(Rs, ps - ph, w)
        # 1 kHz path (the planner): both frames from the arms-only model, whose world is the torso, instead of
        # full-model kinematics of every joint and frame (~30 us -> ~5 us).
        return self._wrench_at_hand_fast(ARMS.index(_check_arm(arm)), w)

    def _wrench_at_hand_fast(self, k: int, w: np.ndarray) -> np.ndarray:
        """Arms-only model path of :meth:`sensor_wrench_to_hand` for arm index ``k`` (``w`` checked)."""
        if not self._am_kin_ok:
            self._am_forward()
        s = pin.updateFramePlacement(self._am, self._ad, self._am_ft_fid[ARMS[k]])
        return _wrench_moved(s.rotation, s.translation - self._ad.oMf[self._am_fid[k]].translation, w)

    def sensor_wrenches_to_hands(self, wrench_left: np.ndarray, wrench_right: np.ndarray) -> dict[str, np.ndarray]:
        """:meth:`sensor_wrench_to_hand` of both arms in one call (the planner's 1 kHz path): per arm the
        sensor-frame wrench [N, Nm] re-expressed in torso at the hand origin. Raises NonFiniteInput."""
        if self._am_ft_fid is None:
            return {'left': self.sensor_wrench_to_hand('left', wrench_left),
                    'right': self.sensor_wrench_to_hand('right', wrench_right)}
        W = np.empty((2, 6))
        W[0], W[1] = wrench_left, wrench_right      # (a shape error raises here)
        if not math.isfinite(np.vdot(W, W)) and not np.isfinite(W).all():
            arm = 'left' if not np.isfinite(W[0]).all() else 'right'
            raise NonFiniteInput(f'{arm} wrench', W[ARMS.index(arm)])
        return {'left': self._wrench_at_hand_fast(0, W[0]), 'right': self._wrench_at_hand_fast(1, W[1])}

    def joint_limits(self, arm: str) -> tuple[np.ndarray, np.ndarray]:
        """``(lower [7], upper [7])`` position limits [rad] from the URDF."""
        i = self.arm_qi[_check_arm(arm)]
        return self.model.lowerPositionLimit[i].copy(), self.model.upperPositionLimit[i].copy()

    def velocity_limits(self, arm: str) -> np.ndarray:
        """``[7]`` joint velocity limits [rad/s] from the URDF."""
        return self.model.velocityLimit[self.arm_v[_check_arm(arm)]].copy()

    def effort_limits(self, arm: str) -> np.ndarray:
        """``[7]`` joint effort limits [Nm] from the URDF."""
        return self.model.effortLimit[self.arm_v[_check_arm(arm)]].copy()

    def mass_matrix(self) -> np.ndarray:
        """Full joint-space inertia matrix [kg m^2] of the fixed-base model (symmetric, cached)."""
        if not self._M_ok:
            pin.crba(self.model, self.data, self.q)
            self._M_ok = True
            self._M = None
        if self._M is None:
            M = self.data.M
            self._M = np.triu(M) + np.triu(M, 1).T
        return self._M

    def arm_mass_matrix(self, arm: str) -> np.ndarray:
        """``[7, 7]`` joint-space inertia [kg m^2] of ``arm`` (sub-block of the full mass matrix)."""
        v = self.arm_v[_check_arm(arm)]
        return self.mass_matrix()[np.ix_(v, v)]

    def arm_inverse_inertias(self, copy: bool = True) -> np.ndarray:
        """``[2, 7, 7]`` inverses of the arm inertias [1/(kg m^2)], 0 = left, 1 = right (Pinocchio's
        ``computeMinverse``, the O(n^2) ABA-like recursion, on the arms-only model; cached per update).

        ``copy=False`` returns a read-only view of Pinocchio's data, valid until the next state update (for a
        caller that uses it at once, like the 1 kHz planner).
        """
        if not self._am_minv_ok:
            pin.computeMinverse(self._am, self._ad, self._arms_q())
            self._am_minv_ok = True
        return self._am_minv_blocks.copy() if copy else self._am_minv_blocks

    def arm_mass_matrices(self) -> np.ndarray:
        """``[2, 7, 7]`` arm inertias [kg m^2], 0 = left, 1 = right."""
        if not self._M_ok:
            pin.crba(self.model, self.data, self.q)
            self._M_ok = True
            self._M = None
        M = self.data.M  # upper triangle filled by crba
        B = np.empty((2, 7, 7))
        sl, sr = self._sel['left'], self._sel['right']
        if isinstance(sl, slice) and isinstance(sr, slice):
            B[0], B[1] = M[sl, sl], M[sr, sr]
        else:
            B[0], B[1] = M[np.ix_(self.arm_v['left'], self.arm_v['left'])], M[np.ix_(sr, sr)]
        return np.where(_TRIU7, B, np.swapaxes(B, -1, -2))
