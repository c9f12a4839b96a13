"""Temporal filter of valve detections: confirmation, restart on inconsistency, dropping after misses."""
from __future__ import annotations

import numpy as np

from coman_valve_ros.perception import TrackerParams, ValveEstimate, ValveTracker


def est(x: float = 1.0, radius: float = 0.15, axis=(-1.0, 0.0, 0.0), quality: float = 0.9) -> ValveEstimate:
    return ValveEstimate(center=np.array([x, 0.0, 0.2]), axis=np.array(axis) / np.linalg.norm(axis),
                         radius=radius, rms=0.002, inlier_count=500, point_count=600, angular_coverage=1.0,
                         range=1.0, quality=quality)


def test_confirms_after_n_consistent_detections():
    tr = ValveTracker(TrackerParams(confirm_detections=3, alpha=0.5))
    states = [tr.update(est(1.0 + 0.002 * i)) for i in range(4)]
    assert [s.confirmed for s in states] == [False, False, True, True]
    assert [s.detections for s in states] == [1, 2, 3, 4]
    assert all(s.confidence <= 0.5 for s in states[:2]) and states[2].confidence > 0.5
    # Smoothed: between the first and the last detection.
    assert 1.0 < states[-1].estimate.center[0] < 1.006


def test_inconsistent_detection_restarts_track():
    tr = ValveTracker(TrackerParams(confirm_detections=2))
    tr.update(est(1.0))
    assert tr.update(est(1.0)).confirmed
    for other in (est(1.2), est(1.0, radius=0.20), est(1.0, axis=(-1.0, 0.3, 0.0))):
        tr.reset()
        tr.update(est(1.0))
        tr.update(est(1.0))
        s = tr.update(other)
        assert not s.confirmed and s.detections == 1
        assert np.allclose(s.estimate.center, other.center)


def test_misses_decay_then_drop():
    tr = ValveTracker(TrackerParams(confirm_detections=2, max_missed=2))
    tr.update(est())
    full = tr.update(est()).confidence
    s1 = tr.update(None)
    s2 = tr.update(None)
    assert not s1.confirmed and s1.missed == 1 and 0.0 < s2.confidence < s1.confidence <= 0.5 < full
    s3 = tr.update(None)
    assert s3.estimate is None and s3.confidence == 0.0 and not s3.confirmed


def test_detection_after_a_miss_continues_the_track():
    tr = ValveTracker(TrackerParams(confirm_detections=2, max_missed=2))
    tr.update(est())
    tr.update(est())
    assert not tr.update(None).confirmed
    s = tr.update(est())
    assert s.confirmed and s.detections == 3 and s.missed == 0


def test_no_detection_ever_is_no_track():
    s = ValveTracker().update(None)
    assert s.estimate is None and s.confidence == 0.0 and s.detections == 0
