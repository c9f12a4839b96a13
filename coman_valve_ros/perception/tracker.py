"""Temporal filter of valve detections: N consistent detections confirm a valve; the estimate is smoothed.

Pure numpy. A detection is *consistent* with the track when its centre, axis and radius are within the
configured tolerances of the filtered estimate. An inconsistent detection restarts the track from it (the
count goes back to 1), so a valve that jumps (another valve, a reset) is confirmed again only after N frames.
Frames without a detection are misses: the held estimate is reported unconfirmed with decaying confidence,
and after ``max_missed`` consecutive misses the track is dropped; a detection consistent with a live track
continues its count (confirmed again at once).
Positions are in ``torso``: when the robot walks, the valve moves in this frame, which the smoothing follows
with a lag of about (1 - alpha) / alpha frames.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from coman_valve_ros.perception.detector import ValveEstimate


@dataclass(frozen=True)
class TrackerParams:
    """confirm_detections: consistent detections before 'confirmed' [-]; position_tolerance [m],
    axis_tolerance_deg [deg], radius_tolerance [m]: consistency gates; alpha: smoothing weight of a new
    detection [0..1] (1 = no smoothing); max_missed: misses before the track is dropped [-]."""

    confirm_detections: int = 3
    position_tolerance: float = 0.03
    axis_tolerance_deg: float = 8.0
    radius_tolerance: float = 0.015
    alpha: float = 0.5
    max_missed: int = 3


@dataclass
class TrackState:
    """The tracker's output after one frame (``estimate`` None when there is no track)."""

    estimate: ValveEstimate | None
    detections: int        # consecutive consistent detections behind the estimate [-]
    confirmed: bool
    missed: int            # consecutive frames without a consistent detection [-]
    confidence: float      # [0..1], 0 when there is no track


class ValveTracker:
    """Confirmation and smoothing of per-frame valve estimates (see module docstring)."""

    def __init__(self, params: TrackerParams | None = None) -> None:
        self.params = params or TrackerParams()
        self.reset()

    def reset(self) -> None:
        """Forget the track."""
        self._est: ValveEstimate | None = None
        self._count = 0
        self._missed = 0
        self._quality = 0.0

    def consistent(self, a: ValveEstimate, b: ValveEstimate) -> bool:
        """Whether two estimates describe the same valve within the tolerances."""
        p = self.params
        cos = float(np.clip(a.axis @ b.axis, -1.0, 1.0))
        return (float(np.linalg.norm(a.center - b.center)) <= p.position_tolerance
                and np.arccos(cos) <= math.radians(p.axis_tolerance_deg)
                and abs(a.radius - b.radius) <= p.radius_tolerance)

    def update(self, est: ValveEstimate | None) -> TrackState:
        """Feed one frame's estimate (None = nothing detected)."""
        p = self.params
        if est is None:
            if self._est is not None:
                self._missed += 1
                if self._missed > p.max_missed:
                    self.reset()
        elif self._est is None or not self.consistent(self._est, est):
            self._est, self._count, self._missed, self._quality = est, 1, 0, est.quality
        else:
            a = p.alpha
            axis = (1.0 - a) * self._est.axis + a * est.axis
            self._est = ValveEstimate(
                center=(1.0 - a) * self._est.center + a * est.center, axis=axis / np.linalg.norm(axis),
                radius=(1.0 - a) * self._est.radius + a * est.radius, rms=est.rms,
                inlier_count=est.inlier_count, point_count=est.point_count,
                angular_coverage=est.angular_coverage, range=est.range, center_camera=est.center_camera,
                axis_camera=est.axis_camera, quality=est.quality, partial_view=est.partial_view,
                rim_support=est.rim_support,
                # The latest detection's spokes (not averaged: angles wrap); kept when this frame saw none.
                spoke_angles=est.spoke_angles or self._est.spoke_angles)
            self._count += 1
            self._missed = 0
            self._quality = (1.0 - a) * self._quality + a * est.quality
        return self.state()

    def state(self) -> TrackState:
        """Current output: confidence = fit quality x confirmation progress x (1 - missed fraction)."""
        p = self.params
        if self._est is None:
            return TrackState(None, 0, False, 0, 0.0)
        progress = min(1.0, self._count / p.confirm_detections)
        fresh = 1.0 - self._missed / (p.max_missed + 1)
        # Confirmed only when seen in this frame too: a valve that vanished is never reported as confirmed;
        # the track itself survives a few misses, so one bad frame does not restart the count.
        confirmed = self._count >= p.confirm_detections and self._missed == 0
        # Unconfirmed tracks never report more than 0.5, so "high confidence" always implies confirmation.
        conf = self._quality * fresh * (progress if confirmed else 0.5 * progress)
        return TrackState(self._est, self._count, confirmed, self._missed, float(np.clip(conf, 0.0, 1.0)))

