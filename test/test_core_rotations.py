"""core.rotations: the one quaternion <-> matrix conversion every layer uses."""
from __future__ import annotations

import math

import numpy as np
import pytest

from coman_valve_ros.core.kinematics import axis_angle_matrix
from coman_valve_ros.core.rotations import matrix_to_quaternion, quaternion_to_matrix


def test_round_trip_over_random_rotations_including_near_half_turns() -> None:
    rng = np.random.default_rng(3)
    angles = np.concatenate([rng.uniform(0, math.pi, 200), math.pi - rng.uniform(0, 1e-6, 20)])
    for angle in angles:
        axis = rng.normal(size=3)
        R = axis_angle_matrix(axis / np.linalg.norm(axis), float(angle))
        q = matrix_to_quaternion(R)
        assert math.isclose(math.fsum(c * c for c in q), 1.0, abs_tol=1e-12) and q[3] >= 0.0
        np.testing.assert_allclose(quaternion_to_matrix(*q), R, atol=1e-9)
        # The ROS convention (x, y, z, w): the vector part is sin(angle/2) * axis.
        np.testing.assert_allclose(np.array(q[:3]), math.sin(angle / 2) * axis / np.linalg.norm(axis) *
                                   (1 if q[3] >= 0 else -1), atol=1e-6)


def test_unnormalised_input_is_normalised_and_bad_input_refused() -> None:
    np.testing.assert_allclose(quaternion_to_matrix(0.0, 0.0, 0.0, 5.0), np.eye(3))
    for bad in ((0.0, 0.0, 0.0, 0.0), (float('nan'), 0.0, 0.0, 1.0), (0.0, float('inf'), 0.0, 1.0)):
        with pytest.raises(ValueError):
            quaternion_to_matrix(*bad)
