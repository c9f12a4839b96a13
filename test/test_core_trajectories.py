"""Control core: quintic profiles, Cartesian quintic, valve arcs (paper Fig. 4)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from coman_valve_ros.core.errors import NonFiniteInput
from coman_valve_ros.core.kinematics import axis_angle_matrix
from coman_valve_ros.core.trajectories import (CartesianQuintic, ValveArc, dual_quintic, quintic_profile,
                                               rotation_exp, rotation_log)


def test_quintic_boundary_conditions_and_derivatives():
    T = 2.5
    s, sd, sdd = quintic_profile(np.array([0.0, T]), T)
    np.testing.assert_allclose(s, [0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(sd, 0.0, atol=1e-15)
    np.testing.assert_allclose(sdd, 0.0, atol=1e-15)
    t = np.linspace(0.0, T, 2001)
    s, sd, sdd = quintic_profile(t, T)
    assert np.all(np.diff(s) >= 0.0)
    np.testing.assert_allclose(np.gradient(s, t)[5:-5], sd[5:-5], atol=1e-4)
    np.testing.assert_allclose(np.gradient(sd, t)[5:-5], sdd[5:-5], atol=1e-3)
    assert quintic_profile(-1.0, T)[0] == 0.0 and quintic_profile(T + 1.0, T)[0] == 1.0
    with pytest.raises(ValueError):
        quintic_profile(0.0, 0.0)
    # the scalar (float) path of the 1 kHz samplers gives the array path's values, clamping included
    for ti in (-0.3, 0.0, 0.7, 1.3, T, T + 2.0):
        np.testing.assert_allclose(quintic_profile(ti, T), [x[0] for x in quintic_profile(np.array([ti]), T)],
                                   rtol=1e-14, atol=1e-15)
    assert all(math.isnan(x) for x in quintic_profile(float('nan'), T))


def test_rotation_log_exp_roundtrip_including_near_pi():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(300, 3))
    v *= (rng.uniform(0.0, np.pi, 300) / np.linalg.norm(v, axis=1))[:, None]
    v[0] = [0.0, 0.0, np.pi - 1e-7]
    np.testing.assert_allclose(rotation_log(rotation_exp(v)), v, atol=1e-6)


def test_cartesian_quintic_endpoints_and_twist():
    R0 = np.eye(3)
    R1 = axis_angle_matrix(np.array([0.0, 0.6, 0.8]), 1.2)
    tr = CartesianQuintic(np.zeros(3), R0, np.array([0.1, -0.2, 0.3]), R1, 2.0)
    p, R, v, w = tr.sample(0.0)
    np.testing.assert_allclose(p, 0.0)
    np.testing.assert_allclose(v, 0.0)
    np.testing.assert_allclose(w, 0.0)
    p, R, v, w = tr.sample(2.0)
    np.testing.assert_allclose(p, [0.1, -0.2, 0.3], atol=1e-12)
    np.testing.assert_allclose(R, R1, atol=1e-12)
    np.testing.assert_allclose(np.r_[v, w], 0.0, atol=1e-12)
    dt = 1e-6
    p_a, R_a, v_a, w_a = tr.sample(0.7)
    p_b, R_b, _, _ = tr.sample(0.7 + dt)
    np.testing.assert_allclose((p_b - p_a) / dt, v_a, atol=1e-5)
    np.testing.assert_allclose(rotation_log(R_b @ R_a.T) / dt, w_a, atol=1e-5)
    with pytest.raises(NonFiniteInput):
        CartesianQuintic(np.full(3, np.nan), R0, np.zeros(3), R1, 1.0)
    both = dual_quintic({'left': (np.zeros(3), R0), 'right': (np.ones(3), R0)},
                        {'left': (np.ones(3), R1), 'right': (np.zeros(3), R1)}, 1.0)
    assert set(both.sample(0.5)) == {'left', 'right'} and both.duration == 1.0


@pytest.mark.parametrize('rotation', [np.pi / 2, -np.pi / 2])
def test_valve_arc_on_rim_and_tangent(rotation):
    R_v = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), -np.pi / 2 + 0.2)  # tilted valve, z toward robot
    c = np.array([0.4, 0.05, 0.15])
    arc = ValveArc(c, R_v, 0.15, {'left': 0.3, 'right': 0.3 + np.pi}, rotation, 4.0)
    z = R_v[:, 2]
    for t in np.linspace(0.0, 4.0, 41):
        for p, R, v, w in arc.sample(t).values():
            r = p - c
            assert abs(np.linalg.norm(r) - 0.15) < 1e-3                     # on the rim, 1 mm
            assert abs(r @ z) < 1e-3                                         # in the valve plane
            tangent = np.cross(z, r / np.linalg.norm(r)) * np.sign(rotation)
            assert np.degrees(np.arccos(np.clip(R[:, 0] @ tangent, -1, 1))) < 1.0  # x tangent, 1 deg
            np.testing.assert_allclose(R[:, 2], -z, atol=1e-9)               # z into the face
            np.testing.assert_allclose(np.cross(w, r), v, atol=1e-12)
    th, thd, _ = arc.angle(4.0)
    assert th == pytest.approx(rotation) and thd == pytest.approx(0.0)
    p0 = arc.sample_arm('left', 0.0)[0]
    p1 = arc.sample_arm('left', 4.0)[0]
    ang = np.arctan2(np.cross(p0 - c, p1 - c) @ z, (p0 - c) @ (p1 - c))
    assert ang == pytest.approx(rotation, abs=1e-9)
