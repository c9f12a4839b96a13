"""Pose of the camera's optical frame in ``torso``, from the robot model (never from the simulator's state).

The camera link is rigid on the torso in our URDF, so the pose does not depend on the joints; the
joint positions are still passed through (``update``) so a model with the camera behind joints (e.g. a
neck) keeps working. Backed by the control core's :class:`DualArmKinematics` (Pinocchio).
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np


class CameraPoseSource:
    """T_torso_camera (4x4 [m]) from the URDF; ``urdf_path`` None = the simulation's ``sim/coman.urdf``."""

    def __init__(self, urdf_path: str | None = None) -> None:
        from coman_valve_ros.core.kinematics import DualArmKinematics

        self._kin = DualArmKinematics.from_urdf(urdf_path or None)

    def update(self, q: Mapping[str, float]) -> None:
        """Joint positions [rad] by name (unknown names are ignored; NaN raises core.errors.NonFiniteInput)."""
        self._kin.update(q)

    def pose(self) -> np.ndarray:
        """4x4 transform of the optical frame (z forward, x right, y down) in ``torso`` [m]."""
        p, rot = self._kin.camera_pose()
        t = np.eye(4)
        t[:3, :3], t[:3, 3] = rot, p
        return t
