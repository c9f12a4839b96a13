"""Shared pytest fixtures: DDS isolation for the whole test process and a private rclpy harness.

Markers (set here, by what a test needs, so no test file has to remember them):

* ``ros``: the test needs a ROS graph (the ``ros`` fixture, rclpy, a node or tool module, or a subprocess).
  ``pytest -m "not ros"`` is the fast inner loop over the pure layers.
* ``mission``: a whole lockstep mission (minutes); ``-m "not mission"`` skips it.
"""
from __future__ import annotations

import sys
from collections.abc import Iterator

import pytest

from coman_valve_ros.testing.ros_harness import RosHarness, isolate_dds

# Before any test imports rclpy: this process (and its children) get a DDS domain of their own.
DOMAIN_ID = isolate_dds()

#: a test module that uses any of these needs a ROS graph or a process of its own
_ROS_MODULES = ('rclpy', 'coman_valve_ros.nodes', 'coman_valve_ros.tools', 'coman_valve_ros.testing',
                'coman_valve_msgs', 'subprocess', 'test.support')


def _uses_ros(module: object) -> bool:
    for value in vars(module).values():
        name = getattr(value, '__name__', '') if isinstance(value, type(sys)) else getattr(value, '__module__', '')
        if isinstance(name, str) and name.startswith(_ROS_MODULES):
            return True
    return False


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line('markers', 'ros: needs a ROS graph, rclpy or a subprocess (deselect: -m "not ros")')
    config.addinivalue_line('markers', 'mission: runs a whole lockstep mission (minutes)')


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    verdict: dict[object, bool] = {}
    for item in items:
        module = getattr(item, 'module', None)
        if module not in verdict:
            verdict[module] = module is not None and _uses_ros(module)
        if verdict[module] or 'ros' in getattr(item, 'fixturenames', ()):
            item.add_marker(pytest.mark.ros)


@pytest.fixture
def ros() -> Iterator[RosHarness]:
    """A private rclpy Context + SingleThreadedExecutor; everything added is destroyed afterwards."""
    harness = RosHarness.create()
    try:
        yield harness
    finally:
        harness.shutdown()
