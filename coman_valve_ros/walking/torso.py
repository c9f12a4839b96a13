"""The torso pose in the base frame, from the waist joints of joint_states (the valve estimates are in torso).

Pure (no rclpy). joint_states come at 200-1000 Hz while the pose is needed only when a valve estimate arrives or
is republished: :meth:`TorsoInBase.update` only keeps the waist positions, :meth:`TorsoInBase.matrix` runs the
kinematics when they changed.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from coman_valve_ros import names
from coman_valve_ros.core.kinematics import DualArmKinematics


class TorsoInBase:
    """Link ``torso`` in link ``base`` (4, 4) from the latest finite waist joint positions [rad]."""

    def __init__(self, kin: DualArmKinematics, waist_joints: Sequence[str] = names.WAIST_JOINTS) -> None:
        self._kin = kin
        self._waist_joints = frozenset(waist_joints)
        self.waist: dict[str, float] = {}
        self._names: Sequence[str] | None = None
        self._index: tuple[tuple[str, int], ...] = ()     # (waist joint, its index in the names)
        self._T = self._compute()
        self._stale = False

    def update(self, joint_names: Sequence[str], position: Sequence[float]) -> list[str]:
        """Keep the waist positions of one joint_states message; returns the waist joints whose position is not
        finite (each keeps its last good value)."""
        if joint_names is not self._names:      # the names of one sender are decoded once (transport/cdr.py)
            self._names = joint_names
            self._index = tuple((n, i) for i, n in enumerate(joint_names)
                                if n in self._waist_joints and i < len(position))
        bad = []
        for name, i in self._index:
            pos = float(position[i])
            if not math.isfinite(pos):
                bad.append(name)
            elif self.waist.get(name) != pos:
                self.waist[name] = pos
                self._stale = True
        return bad

    def matrix(self) -> np.ndarray:
        """The torso pose in base (4, 4) [m] for the waist positions kept so far."""
        if self._stale:
            self._T = self._compute()
            self._stale = False
        return self._T

    def _compute(self) -> np.ndarray:
        self._kin.update(self.waist)
        p, R = self._kin.torso_pose_in_base()
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, p
        return T
