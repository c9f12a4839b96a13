"""Typed exceptions of the control core. Each carries the data needed to debug the failure.

Pure module (no rclpy). Nodes catch :class:`CoreError`, log ``str(exc)`` and go to a safe state.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np


class CoreError(Exception):
    """Base class of every control-core error."""


class ModelError(CoreError):
    """The robot model (URDF) lacks something the core needs (a joint, a frame) or cannot be loaded."""


class NonFiniteInput(CoreError, ValueError):
    """An input contains NaN or inf.

    Attributes: ``what`` (name of the input), ``value`` (the offending value).
    """

    def __init__(self, what: str, value: Any) -> None:
        self.what = what
        self.value = value
        super().__init__(f'non-finite input {what!r}: {value!r}')


class UnreachableTarget(CoreError):
    """CLIK did not reach a target pose.

    Attributes: ``arm`` ('left' | 'right'), ``target_pose`` ((p [m], R) in torso), ``residual``
    ((position error [m], rotation error [rad]) at the best iterate).
    """

    def __init__(self, arm: str, target_pose: Any, residual: Any) -> None:
        self.arm = arm
        self.target_pose = target_pose
        self.residual = residual
        p = np.asarray(target_pose[0]).round(4).tolist() if target_pose is not None else None
        super().__init__(f'{arm} arm cannot reach target p={p} [m] in torso; residual (pos [m], rot [rad]) = '
                         f'{residual!r}')


class SingularConfiguration(CoreError):
    """A Jacobian (or a matrix built from it) is singular beyond what damping can recover.

    Attributes: ``arm``, ``sigma_min`` (smallest singular value of the offending matrix).
    """

    def __init__(self, arm: str, sigma_min: float, detail: str = '') -> None:
        self.arm = arm
        self.sigma_min = float(sigma_min)
        super().__init__(f'{arm} arm singular configuration (sigma_min={self.sigma_min:.3g})'
                         + (f': {detail}' if detail else ''))


class InfeasibleStiffness(CoreError):
    """A stiffness request cannot be met: bad bounds, non-SPD desired stiffness, solver failure.

    Attributes: ``arm`` (or None), ``reason`` (text), ``data`` (dict with the offending values).
    """

    def __init__(self, reason: str, arm: str | None = None, **data: Any) -> None:
        self.arm = arm
        self.reason = reason
        self.data = data
        super().__init__(f'infeasible stiffness{" (" + arm + " arm)" if arm else ""}: {reason}'
                         + (f' {data!r}' if data else ''))


def all_finite(arr: np.ndarray) -> bool:
    """True when every entry of the float array ``arr`` (any shape) is finite.

    One dot product (NaN and inf propagate into it) instead of ``np.all(np.isfinite(arr))``: ~1 instead of
    ~4 us on the 1 kHz paths. Only when the sum is not finite, which also happens for huge finite values whose
    squares overflow, does the exact test decide.
    """
    return math.isfinite(np.vdot(arr, arr)) or bool(np.isfinite(arr).all())


def check_finite(what: str, value: Any) -> np.ndarray:
    """Return ``value`` as a float array, raising :class:`NonFiniteInput` if any entry is NaN/inf."""
    arr = np.asarray(value, dtype=float)
    if not all_finite(arr):
        raise NonFiniteInput(what, value)
    return arr
