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
    mask_source: str = 'colour'          # 'colour' (red pixels) | 'depth' (thin near structures) | 'both'
    thin_width: float = 0.05             # [m] widest structure taken as thin (a rim tube, a spoke), at thin_range
    thin_range: float = 0.5              # [m] the range the structuring element is sized for
    thin_rise: float = 0.04              # [m] how far a thin structure stands in front of what surrounds it
    thin_max_candidates: int = 8         # largest thin components tried (clutter makes many: pipes, a lever)
    thin_max_residual: float = 0.008     # [m] rms cap of a fit on thin structures (wheels fit within 5.3 mm at
                                         # 0.6-2 m; circles forced through box edges or a pipe and lever, 10-12)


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


MASK_SOURCES = ('colour', 'depth', 'both')


def thin_near_mask(depth: np.ndarray, focal_px: float, params: SegmentationParams,
                   max_range: float = 4.0) -> np.ndarray:
    """HxW uint8 mask (255) of thin structures standing in front of what surrounds them, from depth alone: a
    morphological closing of the depth image with a square of side ``thin_width`` at ``thin_range`` fills every nearer
    valley narrower than it (a rim tube, a spoke, a pipe, a lever) with the depth around it; pixels it raised by
    more than ``thin_rise`` are kept. Small holes (no return: dropout, dark paint) take their nearest neighbour's
    depth first (a far value there would spread through the closing); large ones count as far (``max_range``).
    Wide surfaces (a wall, a box face, a gauge's dial) are not thin and stay out. Which of the thin things is a
    wheel is the rim fit's question."""
    z = np.where(np.isfinite(depth), depth, np.inf).astype(np.float32)
    small = np.ones((3, 3), np.uint8)
    for _ in range(3):
        z = np.where(np.isinf(z), cv2.erode(z, small), z)
    z[np.isinf(z)] = max_range
    k = int(np.clip(round(params.thin_width * focal_px / params.thin_range), 3, 151)) | 1
    # a square element: separable, ~30x faster than a disc at 640x480 (2 ms instead of 67)
    closed = cv2.morphologyEx(z, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_RECT, (k, k)))
    mask = (closed - z) > params.thin_rise
    # Within half the element of the border the closing sees only one side: a surface sloping toward the border
    # would look raised there. Those pixels are left out.
    h = k // 2
    mask[:h], mask[-h:], mask[:, :h], mask[:, -h:] = False, False, False, False
    return mask.astype(np.uint8) * 255


def valve_mask(rgb: np.ndarray, depth: np.ndarray, focal_px: float, params: SegmentationParams,
               max_range: float = 4.0) -> np.ndarray:
    """The candidate pixels of ``params.mask_source``: red, thin near structures, or either."""
    if params.mask_source == 'colour':
        return red_mask(rgb, params)
    thin = thin_near_mask(depth, focal_px, params, max_range)
    return thin if params.mask_source == 'depth' else cv2.bitwise_or(thin, red_mask(rgb, params))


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
    limit = params.max_candidates if params.mask_source == 'colour' else params.thin_max_candidates
    for i in order[:limit]:
        x, y, bw, bh, area = (int(s) for s in stats[i])
        if area < params.min_area_px:
            break
        v, u = np.nonzero(labels[y - y0:y - y0 + bh, x - x0:x - x0 + bw] == i)
        touches = x <= m or y <= m or x + bw >= w - m or y + bh >= h - m
        out.append(Candidate(u=u + x, v=v + y, bbox=(x, y, bw, bh), area=area, touches_border=touches))
    return out
