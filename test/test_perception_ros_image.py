"""sensor_msgs/Image <-> numpy (perception/ros_image.py) over the message fields, without ROS."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from coman_valve_ros.perception.ros_image import image_to_depth, image_to_rgb, rgb_image_fields, stamp_ns


def image(encoding: str, array: np.ndarray, pad: int = 0, bigendian: bool = False) -> SimpleNamespace:
    h, w = array.shape[:2]
    rows = array.reshape(h, -1).view(np.uint8)
    rows = np.hstack([rows, np.zeros((h, pad), np.uint8)]) if pad else rows
    return SimpleNamespace(height=h, width=w, encoding=encoding, is_bigendian=bigendian, step=rows.shape[1],
                           data=rows.tobytes())


def test_colour_rgb_and_bgr_with_row_padding():
    rgb = np.random.default_rng(0).integers(0, 255, (4, 5, 3), dtype=np.uint8)
    assert np.array_equal(image_to_rgb(image('rgb8', rgb)), rgb)
    assert np.array_equal(image_to_rgb(image('rgb8', rgb, pad=3)), rgb)
    out = image_to_rgb(image('bgr8', rgb[:, :, ::-1].copy(), pad=1))
    assert np.array_equal(out, rgb) and out.flags.c_contiguous


def test_depth_metres_millimetres_and_big_endian():
    depth = np.array([[0.5, np.nan], [1.25, 4.0]], np.float32)
    out = image_to_depth(image('32FC1', depth))
    assert out.dtype == np.float32 and np.array_equal(out, depth, equal_nan=True)
    assert np.array_equal(image_to_depth(image('32FC1', depth.astype('>f4'), pad=2, bigendian=True)), depth,
                          equal_nan=True)
    mm = np.array([[500, 0], [1250, 4000]], '<u2')
    assert np.array_equal(image_to_depth(image('16UC1', mm)), depth, equal_nan=True)   # 0 mm = no return


@pytest.mark.parametrize('encoding, convert', [('mono8', image_to_rgb), ('32FC3', image_to_depth)])
def test_unknown_encoding_refused(encoding, convert):
    with pytest.raises(ValueError, match='encoding'):
        convert(image(encoding, np.zeros((2, 2, 3), np.uint8)))


def test_short_buffer_refused():
    msg = image('rgb8', np.zeros((4, 4, 3), np.uint8))
    msg.data = msg.data[:-1]
    with pytest.raises(ValueError, match='colour image 4x4 step 12 with 47 bytes'):
        image_to_rgb(msg)
    msg = image('32FC1', np.zeros((4, 4), np.float32))
    msg.step = 8                                            # less than 4 bytes per pixel
    with pytest.raises(ValueError, match='depth image'):
        image_to_depth(msg)


def test_rgb_fields_round_trip_and_stamp():
    rgb = np.random.default_rng(1).integers(0, 255, (3, 4, 3), dtype=np.uint8)
    fields = rgb_image_fields(rgb[:, :, ::-1])             # not contiguous: still packed rows
    assert (fields['height'], fields['width'], fields['encoding'], fields['step']) == (3, 4, 'rgb8', 12)
    assert np.array_equal(image_to_rgb(SimpleNamespace(is_bigendian=False, **fields)), rgb[:, :, ::-1])
    header = SimpleNamespace(stamp=SimpleNamespace(sec=3, nanosec=25))
    assert stamp_ns(SimpleNamespace(header=header)) == 3_000_000_025
