"""control_container: manipulation_node and impedance_planner_node composed in one process (its console script,
as `ros2 run coman_valve_ros control_container` starts it)."""
from __future__ import annotations

import os
import subprocess
import sys

from rcl_interfaces.srv import GetParameters
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from coman_valve_msgs.msg import ManipulationState
from coman_valve_ros import names
from coman_valve_ros.testing.proc_tree import interrupt_then_kill

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def test_container_runs_both_nodes_with_their_parameters_and_stops_cleanly(ros) -> None:
    exe = os.path.join(os.path.dirname(sys.executable), 'control_container')
    assert os.path.isfile(exe), 'control_container console script not installed (make setup)'
    proc = subprocess.Popen([exe, '--ros-args', '--log-level', 'warn', '-p', 'manipulation_node:control_rate:=321.0',
                             '-p', 'impedance_planner_node:wrist_force_limit:=25.0'],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        node = ros.make_node('container_probe')
        ros.wait_until(lambda: {'manipulation_node', 'impedance_planner_node'} <= set(node.get_node_names()),
                       60.0, 'both nodes of the container in the graph')
        # Each node got its own parameter (node-name prefixed -p), through its own parameter service.
        for target, param, value in (('manipulation_node', 'control_rate', 321.0),
                                     ('impedance_planner_node', 'wrist_force_limit', 25.0)):
            client = node.create_client(GetParameters, f'/{target}/get_parameters')
            ros.wait_until(client.service_is_ready, 20.0, f'{target} parameter service')
            res = ros.call_service(client, GetParameters.Request(names=[param]), 10.0)
            assert res.values[0].double_value == value
        # The nodes work: manipulation answers the switch on its latched state topic, the planner latched its
        # (empty) fault.
        states = ros.collect(ManipulationState, names.MANIPULATION_STATE, LATCHED)
        faults = ros.collect(String, names.IMPEDANCE_FAULT, LATCHED)
        switch = node.create_publisher(String, names.MANIPULATION_SWITCH, 10)
        ros.wait_until(lambda: switch.get_subscription_count() > 0, 20.0, 'switch subscriber')
        switch.publish(String(data='start'))
        ros.wait_until(lambda: any(s.enabled for s in states), 20.0, 'manipulation enabled')
        ros.wait_until(lambda: len(faults) > 0, 20.0, 'planner fault latch')
        assert faults[-1].data == ''
        assert proc.poll() is None
    finally:
        out = interrupt_then_kill(proc, timeout=20.0)
    assert proc.returncode == 0, out
    assert 'Traceback' not in out, out
