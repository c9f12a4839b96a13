"""Overlay of the fitted valve model on the colour image (the paper's Fig. 3), with OpenCV."""
from __future__ import annotations

import cv2
import numpy as np

from coman_valve_ros.perception.geometry import PinholeCamera, orthonormal_basis

GREEN = (40, 220, 60)
YELLOW = (250, 220, 40)
CYAN = (40, 220, 230)
WHITE = (255, 255, 255)


def draw_overlay(rgb: np.ndarray, camera: PinholeCamera, center: np.ndarray | None, axis: np.ndarray | None,
                 radius: float, lines: list[str], confirmed: bool = False) -> np.ndarray:
    """A copy of ``rgb`` with the rim circle, its centre and axis (camera frame [m]) and text ``lines``.

    The rim is green when confirmed, yellow otherwise; the axis arrow (cyan) has the rim's length.
    """
    out = np.ascontiguousarray(rgb).copy()
    if center is not None and axis is not None and center[2] > 0.05:
        e1, e2 = orthonormal_basis(axis)
        t = np.linspace(0.0, 2.0 * np.pi, 73)
        rim = center + radius * (np.cos(t)[:, None] * e1 + np.sin(t)[:, None] * e2)
        rim = rim[rim[:, 2] > 0.05]
        colour = GREEN if confirmed else YELLOW
        if len(rim) > 1:
            cv2.polylines(out, [np.round(camera.project(rim)).astype(np.int32)], False, colour, 2, cv2.LINE_AA)
        tip = center + radius * axis
        if tip[2] > 0.05:
            a, b = np.round(camera.project(np.vstack((center, tip)))).astype(int)
            cv2.arrowedLine(out, tuple(int(x) for x in a), tuple(int(x) for x in b), CYAN, 2, cv2.LINE_AA,
                            tipLength=0.2)
            cv2.circle(out, tuple(int(x) for x in a), 3, colour, -1, cv2.LINE_AA)
    for i, text in enumerate(lines):
        # Dark outline first: readable on any background.
        cv2.putText(out, text, (8, 20 + 18 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(out, text, (8, 20 + 18 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.5, WHITE, 1, cv2.LINE_AA)
    return out
