"""Colour segmentation of the valve (saturated red rim and spokes) and its connected components (OpenCV).

Red wraps around hue 0 in HSV, so two hue ranges are kept: [0, hue_low_max] and [hue_high_min, 179]
(OpenCV's 8-bit hue is degrees / 2).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class SegmentationParams:
    """HSV thresholds (OpenCV 8-bit: hue 0..179, saturation/value 0..255) and component filters.

    hue_low_max / hue_high_min: the two red hue ranges [0, hue_low_max] U [hue_high_min, 179];
    sat_min, val_min: minimum saturation and value [0..255]; open_px: morphological opening kernel [px]
    (0 = none); min_area_px: smallest candidate component [px]; max_candidates: largest components tried [-];
    border_margin_px: a component closer than this to the image border is a partial view [px].
    """

    hue_low_max: int = 10
    hue_high_min: int = 170
    sat_min: int = 120
    val_min: int = 60
    open_px: int = 3
    min_area_px: int = 120
    max_candidates: int = 3
    border_margin_px: int = 2


@dataclass
class Candidate:
    """One red connected component: pixel coordinates, bounding box (x, y, w, h) [px], area [px]."""

    u: np.ndarray
    v: np.ndarray
    bbox: tuple[int, int, int, int]
    area: int
    touches_border: bool


def red_mask(rgb: np.ndarray, params: SegmentationParams) -> np.ndarray:
    """HxW uint8 mask (255 = red) of an rgb8 image."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    lo = cv2.inRange(hsv, (0, params.sat_min, params.val_min), (params.hue_low_max, 255, 255))
    hi = cv2.inRange(hsv, (params.hue_high_min, params.sat_min, params.val_min), (179, 255, 255))
    mask = cv2.bitwise_or(lo, hi)
    if params.open_px > 1:
        kernel = np.ones((params.open_px, params.open_px), np.uint8)
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, kernel)
    return mask


def find_candidates(mask: np.ndarray, params: SegmentationParams) -> list[Candidate]:
    """The ``max_candidates`` largest 8-connected components of ``mask`` with area >= ``min_area_px``."""
    h, w = mask.shape
    # Label only the bounding box of all red pixels: the valve is usually a small part of the image.
    x0, y0, bw0, bh0 = cv2.boundingRect(mask)
    if bw0 == 0 or bh0 == 0:
        return []
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask[y0:y0 + bh0, x0:x0 + bw0], connectivity=8)
    stats = stats.copy()
    stats[:, cv2.CC_STAT_LEFT] += x0
    stats[:, cv2.CC_STAT_TOP] += y0
    m = params.border_margin_px
    order = sorted(range(1, count), key=lambda i: -stats[i, cv2.CC_STAT_AREA])
    out: list[Candidate] = []
    for i in order[:params.max_candidates]:
        x, y, bw, bh, area = (int(s) for s in stats[i])
        if area < params.min_area_px:
            break
        v, u = np.nonzero(labels[y - y0:y - y0 + bh, x - x0:x - x0 + bw] == i)
        touches = x <= m or y <= m or x + bw >= w - m or y + bh >= h - m
        out.append(Candidate(u=u + x, v=v + y, bbox=(x, y, bw, bh), area=area, touches_border=touches))
    return out
