"""Marker shapes (pure): the torus lies on the rim, faces outward; the stiffness ellipsoid's axes and diameters
are K's eigenvectors and eigenvalues (scaled, clipped); force arrows; bad input refused by name."""
from __future__ import annotations

import math

import numpy as np
import pytest

from coman_valve_ros.core.rotations import quaternion_to_matrix
from coman_valve_ros.visualization.geometry import (MarkerGeometryError, force_arrow, spoke_segments,
                                                    stiffness_ellipsoid, torus_triangles, translational_block)


def test_torus_points_lie_on_the_tube_and_triangles_face_outward() -> None:
    r, tube = 0.15, 0.012
    P = torus_triangles(r, tube, n_major=24, n_minor=6)
    assert P.shape == (24 * 6 * 2 * 3, 3)
    ring = np.hypot(P[:, 0], P[:, 1])
    assert np.allclose(np.hypot(ring - r, P[:, 2]), tube)           # every vertex on the tube surface
    tris = P.reshape(-1, 3, 3)
    normal = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    centre = tris.mean(axis=1)
    axis_pt = centre.copy()                                          # nearest point of the tube centre line
    axis_pt[:, 2] = 0.0
    axis_pt[:, :2] *= (r / np.hypot(centre[:, 0], centre[:, 1]))[:, None]
    assert np.all(np.einsum('ij,ij->i', normal, centre - axis_pt) > 0.0)    # outward (counter-clockwise)
    with pytest.raises(MarkerGeometryError, match='torus'):
        torus_triangles(0.01, 0.02)
    with pytest.raises(MarkerGeometryError):
        torus_triangles(float('nan'), 0.01)


def test_spokes_run_from_the_hub_to_the_rim() -> None:
    seg = spoke_segments(0.2, [0.0, math.pi / 2])
    assert np.allclose(seg, [[0, 0, 0], [0.2, 0, 0], [0, 0, 0], [0, 0.2, 0]], atol=1e-12)
    with pytest.raises(MarkerGeometryError, match='spokes'):
        spoke_segments(0.2, [float('inf')])


def test_stiffness_ellipsoid_axes_are_the_eigenvectors_and_diameters_the_scaled_eigenvalues() -> None:
    c, s = math.cos(0.4), math.sin(0.4)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    K = R @ np.diag([100.0, 200.0, 400.0]) @ R.T
    e = stiffness_ellipsoid(K, 0.001, 1.0)
    assert np.allclose(sorted(e.scale), [0.1, 0.2, 0.4])
    V = quaternion_to_matrix(*e.quaternion)
    for k in range(3):   # each marker axis is an eigenvector, with the diameter of its eigenvalue
        assert np.allclose(K @ V[:, k], e.eigenvalues[k] * V[:, k], atol=1e-9)
        assert e.scale[k] == pytest.approx(0.001 * e.eigenvalues[k])
    assert np.linalg.det(V) == pytest.approx(1.0)
    big = stiffness_ellipsoid(np.diag([1e5, 1.0, 100.0]), 0.001, 0.3)     # clipped both ways
    assert sorted(big.scale) == pytest.approx([0.005, 0.1, 0.3])
    with pytest.raises(MarkerGeometryError, match='stiffness'):
        stiffness_ellipsoid(np.full((3, 3), np.nan), 0.001, 1.0)
    saddle = stiffness_ellipsoid(np.diag([200.0, -50.0, 100.0]), 0.001, 1.0)   # indefinite: no ellipsoid
    assert saddle.indefinite and sorted(saddle.scale) == pytest.approx([0.005, 0.1, 0.2])
    assert not e.indefinite
    with pytest.raises(MarkerGeometryError):
        translational_block(list(range(35)))
    assert translational_block(np.arange(36.0)).tolist() == [[0, 1, 2], [6, 7, 8], [12, 13, 14]]


def test_force_arrow_length_and_limits() -> None:
    ends = force_arrow(np.array([3.0, 4.0, 0.0]), 0.01, 1.0)
    assert np.allclose(ends, [[0, 0, 0], [0.03, 0.04, 0.0]])
    assert np.linalg.norm(force_arrow(np.array([0.0, 0.0, 500.0]), 0.01, 0.5)[1]) == pytest.approx(0.5)
    assert force_arrow(np.zeros(3), 0.01, 1.0) is None
    assert force_arrow(np.array([np.nan, 0.0, 0.0]), 0.01, 1.0) is None
