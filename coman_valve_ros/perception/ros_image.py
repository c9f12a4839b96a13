"""sensor_msgs/Image <-> numpy, over the message's fields only (pure numpy: no rclpy, no cv_bridge).

``cv_bridge`` is not on this project's PyPI stack; these cover the encodings the camera publishes. Any object
with the Image fields (``height``, ``width``, ``encoding``, ``is_bigendian``, ``step``, ``data``) works, e.g.
a message of ``sensor_msgs.msg.Image`` or a test double.
"""
from __future__ import annotations

from typing import Any

import numpy as np

#: colour encodings :func:`image_to_rgb` reads
COLOUR_ENCODINGS = ('rgb8', 'bgr8')
#: depth encodings :func:`image_to_depth` reads: metres as float32, millimetres as uint16
DEPTH_ENCODINGS = ('32FC1', '16UC1')


def _rows(msg: Any, itemsize: int, channels: int, what: str) -> np.ndarray:
    """The image's bytes as HxW*channels*itemsize rows (row padding cut off); ValueError if too short."""
    buf = np.frombuffer(msg.data, np.uint8)
    row = itemsize * channels * msg.width
    if msg.step < row or buf.size < msg.step * msg.height:
        raise ValueError(f'{what} image {msg.width}x{msg.height} step {msg.step} with {buf.size} bytes')
    return buf[:msg.step * msg.height].reshape(msg.height, msg.step)[:, :row]


def image_to_rgb(msg: Any) -> np.ndarray:
    """Image rgb8 or bgr8 -> HxWx3 uint8 RGB (raises ValueError otherwise). rgb8 is a view of ``msg.data``
    (no copy: the detector only reads it)."""
    if msg.encoding not in COLOUR_ENCODINGS:
        raise ValueError(f'colour encoding {msg.encoding!r} (need rgb8 or bgr8)')
    img = _rows(msg, 1, 3, 'colour').reshape(msg.height, msg.width, 3)
    return img[:, :, ::-1].copy() if msg.encoding == 'bgr8' else img


def image_to_depth(msg: Any) -> np.ndarray:
    """Image 32FC1 [m] or 16UC1 [mm] -> HxW float32 [m], NaN = no return. A little-endian 32FC1 image without
    row padding is a view of ``msg.data`` (no copy)."""
    if msg.encoding == '32FC1':
        dtype, scale = np.dtype('>f4' if msg.is_bigendian else '<f4'), 1.0
    elif msg.encoding == '16UC1':
        dtype, scale = np.dtype('>u2' if msg.is_bigendian else '<u2'), 1e-3
    else:
        raise ValueError(f'depth encoding {msg.encoding!r} (need 32FC1 or 16UC1)')
    rows = _rows(msg, dtype.itemsize, 1, 'depth')
    depth = np.ascontiguousarray(rows).view(dtype).reshape(msg.height, msg.width).astype(np.float32, copy=False)
    if msg.encoding == '16UC1':
        depth = np.where(depth > 0, depth * scale, np.nan).astype(np.float32)
    return depth


def rgb_image_fields(rgb: np.ndarray) -> dict[str, Any]:
    """The Image fields (height, width, encoding, step, data) of an HxWx3 uint8 RGB array, as rgb8."""
    height, width = rgb.shape[:2]
    return {'height': height, 'width': width, 'encoding': 'rgb8', 'step': 3 * width,
            'data': np.ascontiguousarray(rgb, np.uint8).tobytes()}


def stamp_ns(msg: Any) -> int:
    """A message's header stamp [ns]."""
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
