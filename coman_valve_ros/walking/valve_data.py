"""walking_node's side of ``coman_valve_msgs/ValveData``: which estimates it uses, and the one it republishes.

Pure (no rclpy, no message import): the functions read and fill the fields of a ValveData message given to them.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from coman_valve_ros import names
from coman_valve_ros.core.rotations import matrix_to_quaternion, quaternion_to_matrix
from coman_valve_ros.walking.approach import ValveObservation
from coman_valve_ros.walking.placement import ValveEstimate

#: ValveData stamped further ahead of this node's clock is refused [s] (a sim-time node sees /clock in steps of
#: 1/clock_rate; a real estimate is always older than the image it came from)
FUTURE_TOLERANCE = 0.25


def stamp_of(msg: Any) -> float:
    """The header stamp of ``msg`` [s]."""
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def valve_data_problem(msg: Any, now: float) -> str:
    """Why a confirmed ValveData cannot be used at ``now`` [s] ('' = it can): another frame than the torso, a
    non-finite or degenerate pose, non-finite fields that a dead-reckoned estimate would carry on, or a stamp
    ahead of this node's clock (another clock, a bag replayed ahead of the sim: it would count as fresh in every
    observation phase of an approach)."""
    if msg.header.frame_id != names.FRAME_TORSO:
        return f"ValveData frame '{msg.header.frame_id}' is not '{names.FRAME_TORSO}'"
    try:
        p, o = msg.center.position, msg.center.orientation
        center = np.array([p.x, p.y, p.z], dtype=float)
        quaternion_to_matrix(o.x, o.y, o.z, o.w)
        if not (np.all(np.isfinite(center)) and math.isfinite(msg.radius) and msg.radius > 0.0):
            raise ValueError('non-finite centre or radius <= 0')
        if not (math.isfinite(msg.confidence) and math.isfinite(msg.fit_residual)
                and all(math.isfinite(a) for a in msg.spoke_angles)):
            raise ValueError('non-finite confidence, fit_residual or spoke_angles')
    except ValueError as err:
        return f'bad ValveData: {err}'
    stamp = stamp_of(msg)
    if stamp > now + FUTURE_TOLERANCE:
        return (f'ValveData stamped {stamp - now:.3f} s ahead of this node\'s clock '
                '(another clock, or a bag replayed over a running sim?)')
    return ''


def valve_observation(msg: Any, T_base_torso: np.ndarray) -> ValveObservation:
    """A usable ValveData (see :func:`valve_data_problem`) as an observation, with the torso pose in base (4, 4)
    at reception (copied)."""
    p, o = msg.center.position, msg.center.orientation
    valve = ValveEstimate(np.array([p.x, p.y, p.z], dtype=float), quaternion_to_matrix(o.x, o.y, o.z, o.w),
                          float(msg.radius))
    return ValveObservation(stamp_of(msg), valve, T_base_torso.copy())


def fill_dead_reckoned(msg: Any, T_torso_valve: np.ndarray, source: Any, confidence_factor: float) -> Any:
    """Fill ValveData ``msg`` (its stamp is the caller's) with the valve pose ``T_torso_valve`` (4, 4), the rest
    from the ``source`` ValveData it was carried from: its confidence times ``confidence_factor`` [-],
    ``confirmed``, and ``detections`` = 0 (not a fresh detection). Returns ``msg``."""
    msg.header.frame_id = names.FRAME_TORSO
    msg.center.position.x, msg.center.position.y, msg.center.position.z = (float(v) for v in T_torso_valve[:3, 3])
    qx, qy, qz, qw = matrix_to_quaternion(T_torso_valve[:3, :3])
    msg.center.orientation.x, msg.center.orientation.y = qx, qy
    msg.center.orientation.z, msg.center.orientation.w = qz, qw
    msg.radius = source.radius
    msg.confidence = source.confidence * confidence_factor
    msg.confirmed = True
    msg.inlier_count = source.inlier_count
    msg.fit_residual = source.fit_residual
    msg.spoke_angles = source.spoke_angles      # about the carried frame's own z from its x: unchanged
    msg.detections = 0
    return msg
