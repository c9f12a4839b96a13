"""prefer_sim_time: nodes run on /clock by default, and a user's explicit choice wins."""
from __future__ import annotations

from rclpy.node import Node
from rclpy.parameter import Parameter

from coman_valve_ros.nodes.common import prefer_sim_time


def make(ros, name, **kwargs):
    node = ros.add(Node(name, context=ros.context, **kwargs))
    prefer_sim_time(node)
    return node.get_parameter('use_sim_time').value


def test_default_is_sim_time(ros):
    assert make(ros, 'a') is True


def test_parameter_override_false_wins(ros):
    assert make(ros, 'b', parameter_overrides=[Parameter('use_sim_time', value=False)]) is False


def test_command_line_false_wins(ros):
    assert make(ros, 'c', cli_args=['--ros-args', '-p', 'use_sim_time:=false']) is False
