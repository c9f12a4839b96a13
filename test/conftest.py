"""Shared pytest fixtures: DDS isolation for the whole test process and a private rclpy harness."""
from __future__ import annotations

from collections.abc import Iterator

import pytest

from coman_valve_ros.testing.ros_harness import RosHarness, isolate_dds

# Before any test imports rclpy: this process (and its children) get a DDS domain of their own.
DOMAIN_ID = isolate_dds()


@pytest.fixture
def ros() -> Iterator[RosHarness]:
    """A private rclpy Context + SingleThreadedExecutor; everything added is destroyed afterwards."""
    harness = RosHarness.create()
    try:
        yield harness
    finally:
        harness.shutdown()
