"""nodes.common.LatestMessage: the newest message of a topic, taken on demand, without an executor."""
from __future__ import annotations

import time

from std_msgs.msg import Float64

from coman_valve_ros.nodes.common import LatestMessage
from coman_valve_ros.nodes.qos import LATEST


def test_take_gives_the_newest_message_once(ros) -> None:
    user = ros.make_node('latest_user')
    pub = ros.make_node('latest_pub').create_publisher(Float64, '/test/latest', LATEST)
    reader = LatestMessage(user, Float64, '/test/latest', LATEST)
    try:
        assert reader.take() is None                       # nothing published yet
        deadline = time.monotonic() + 10.0
        while reader._sub.get_publisher_count() == 0 and time.monotonic() < deadline:
            ros.spin_for(0.05)
        got = None
        for value in (1.0, 2.0, 3.0):
            pub.publish(Float64(data=value))
        while got is None and time.monotonic() < deadline:
            ros.spin_for(0.05)
            got = reader.take()
        assert got is not None and got.data == 3.0          # depth 1: the newest of the three
        assert reader.take() is None                       # taken: nothing new since
    finally:
        reader.destroy()


def test_raw_take_gives_bytes(ros) -> None:
    user = ros.make_node('latest_raw_user')
    pub = ros.make_node('latest_raw_pub').create_publisher(Float64, '/test/latest_raw', LATEST)
    reader = LatestMessage(user, Float64, '/test/latest_raw', LATEST, raw=True)
    try:
        deadline = time.monotonic() + 10.0
        got = None
        while got is None and time.monotonic() < deadline:
            pub.publish(Float64(data=7.0))
            ros.spin_for(0.05)
            got = reader.take()
        assert isinstance(got, bytes) and len(got) == 12    # CDR header (4) + padding to 8 + float64 (8)
    finally:
        reader.destroy()
