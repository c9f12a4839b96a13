"""Spoke directions from the wheel's points (perception/spokes.py): exact phase on a clean wheel, within
a degree or two under depth-like noise, nothing when there is no n-fold pattern."""
from __future__ import annotations

import math

import numpy as np
import pytest

from coman_valve_ros.perception.spokes import SpokeParams, spoke_angles

R_VALVE = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])   # facing the robot (-x torso)
CENTER = np.array([0.9, 0.05, 0.2])


def wheel_points(phase: float, radius: float = 0.15, spokes: int = 3, noise: float = 0.0,
                 seed: int = 0) -> np.ndarray:
    """Rim, spoke and hub points of a wheel in the torso frame [m]."""
    rng = np.random.default_rng(seed)
    th = rng.uniform(-math.pi, math.pi, 600)
    rim = np.column_stack((radius * np.cos(th), radius * np.sin(th), np.zeros_like(th)))
    arms = []
    for k in range(spokes):
        a = phase + 2.0 * math.pi * k / spokes
        t = rng.uniform(0.03, radius, 80)
        w = rng.normal(0.0, 0.004, 80)       # the spoke's 8 mm width
        arms.append(np.column_stack((t * math.cos(a) - w * math.sin(a), t * math.sin(a) + w * math.cos(a),
                                     np.zeros_like(t))))
    hub = rng.normal(0.0, 0.015, (100, 3)) * np.array([1.0, 1.0, 0.0])
    local = np.vstack([rim, *arms, hub]) + rng.normal(0.0, noise, (600 + 80 * spokes + 100, 3))
    return CENTER + local @ R_VALVE.T


def angular_errors(found: tuple[float, ...], phase: float, n: int) -> list[float]:
    truth = [phase + 2.0 * math.pi * k / n for k in range(n)]
    return [min(abs((a - t + math.pi) % (2.0 * math.pi) - math.pi) for a in found) for t in truth]


@pytest.mark.parametrize('phase_deg', [0.0, 37.0, 90.0, -100.0, 119.0])
def test_clean_wheel_gives_its_spokes(phase_deg: float) -> None:
    phase = math.radians(phase_deg)
    found, conc = spoke_angles(wheel_points(phase), CENTER, R_VALVE, 0.15)
    assert len(found) == 3 and conc > 0.9
    assert max(angular_errors(found, phase, 3)) < math.radians(0.5)


def test_noisy_wheel_within_two_degrees_and_other_spoke_counts() -> None:
    for seed in range(10):
        phase = np.random.default_rng(100 + seed).uniform(-math.pi, math.pi)
        found, _ = spoke_angles(wheel_points(phase, noise=0.003, seed=seed), CENTER, R_VALVE, 0.15)
        assert max(angular_errors(found, phase, 3)) < math.radians(2.0), seed
    found, _ = spoke_angles(wheel_points(0.3, spokes=4), CENTER, R_VALVE, 0.15, SpokeParams(count=4))
    assert len(found) == 4 and max(angular_errors(found, 0.3, 4)) < math.radians(0.5)


def test_no_pattern_or_too_few_points_gives_nothing() -> None:
    rng = np.random.default_rng(3)
    disc = rng.uniform(-0.15, 0.15, (2000, 3)) * np.array([1.0, 1.0, 0.0])   # a filled disc: no spokes
    disc = disc[np.hypot(disc[:, 0], disc[:, 1]) <= 0.15]
    found, conc = spoke_angles(CENTER + disc @ R_VALVE.T, CENTER, R_VALVE, 0.15)
    assert found == () and conc < 0.5
    rim_only = wheel_points(0.0, spokes=0)
    assert spoke_angles(rim_only, CENTER, R_VALVE, 0.15)[0] == ()
    assert spoke_angles(wheel_points(0.0), CENTER, R_VALVE, 0.15, SpokeParams(count=0))[0] == ()
