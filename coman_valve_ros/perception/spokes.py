"""Spoke directions of a detected valve wheel, from the red points inside its rim. Pure numpy.

A handwheel with ``n`` equal spokes is n-fold symmetric, so the in-plane angles theta_k of its spoke points
carry the spokes' phase in the first circular moment of ``n theta``: ``S = mean(exp(i n theta_k))``,
``phi = arg(S) / n``, spokes at ``phi + 2 pi j / n``. ``|S|`` in [0, 1] is how concentrated the points are on
such a pattern (1: all on thin spokes; ~0: no n-fold structure, e.g. the hub or noise only) and gates the
result. Why the hands need it: the grasp points must keep clear of the spokes (manipulation's spoke memory);
without perception they are found by touch, a blocked approach at a time.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SpokeParams:
    """count: spokes of the wheel [-] (0 = do not estimate); inner / outer: the annulus used, as shares of the
    rim radius (clear of the hub and of the rim tube) [-]; min_points: points needed in it [-];
    min_concentration: smallest |S| accepted [0..1]."""

    count: int = 3
    inner: float = 0.35
    outer: float = 0.75
    min_points: int = 25
    min_concentration: float = 0.5


def spoke_angles(points: np.ndarray, center: np.ndarray, rotation: np.ndarray, radius: float,
                 params: SpokeParams = SpokeParams()) -> tuple[tuple[float, ...], float]:
    """Spoke directions [rad] about the valve z axis, from the valve x axis (``rotation``'s columns: the valve
    frame in the points' frame), of the wheel whose rim has ``center`` [m] and ``radius`` [m]; ``points`` [N, 3]
    [m] are the wheel's red points (rim, spokes, hub) in the same frame. Returns (angles, concentration |S|);
    angles are empty when the annulus holds too few points or no n-fold pattern."""
    n = int(params.count)
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    if n <= 0 or radius <= 0.0 or len(pts) == 0:
        return (), 0.0
    local = (pts - np.asarray(center, float)) @ np.asarray(rotation, float)   # valve-frame coordinates
    rho = np.hypot(local[:, 0], local[:, 1])
    ring = (rho >= params.inner * radius) & (rho <= params.outer * radius)
    if int(ring.sum()) < params.min_points:
        return (), 0.0
    theta = np.arctan2(local[ring, 1], local[ring, 0])
    moment = np.mean(np.exp(1j * n * theta))
    concentration = float(abs(moment))
    if concentration < params.min_concentration:
        return (), concentration
    phase = math.atan2(moment.imag, moment.real) / n
    return tuple(float((phase + 2.0 * math.pi * k / n + math.pi) % (2.0 * math.pi) - math.pi)
                 for k in range(n)), concentration
