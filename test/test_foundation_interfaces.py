"""Every coman_valve_msgs interface survives a round trip over DDS between two processes."""
from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

import coman_valve_msgs.action as actions
import coman_valve_msgs.msg as msgs
import coman_valve_msgs.srv as srvs
from rclpy.action import ActionClient
from rclpy.qos import QoSProfile, ReliabilityPolicy, DurabilityPolicy

from support.interface_echo import QOS_DEPTH, message_types

ECHO = Path(__file__).parent / 'support' / 'interface_echo.py'


def _value_for(field_type: str, seed: int):
    """A deterministic, type-appropriate, non-default value for a rosidl field type string."""
    base = field_type.split('[')[0].split('<')[0]
    if base in ('double', 'float'):
        return seed * 0.25 + 0.125 if base == 'double' else float(seed) + 0.5
    if base == 'boolean':
        return seed % 2 == 1
    if base.startswith('int') or base.startswith('uint') or base in ('octet', 'byte', 'char'):
        return seed % 120 + 1
    if base == 'string':
        return f'value-{seed}-é'
    raise KeyError(base)


def fill(msg, seed: int = 1):
    """Fill every field of ``msg`` (recursively) with distinct deterministic values; returns it."""
    for index, (name, field_type) in enumerate(msg.get_fields_and_field_types().items()):
        s = seed * 31 + index
        current = getattr(msg, name)
        is_sequence = field_type.startswith('sequence<') or field_type.endswith(']')
        if hasattr(current, 'get_fields_and_field_types'):
            fill(current, s)
            continue
        if is_sequence:
            inner = field_type[len('sequence<'):-1] if field_type.startswith('sequence<') else field_type.split('[')[0]
            length = len(current) if field_type.endswith(']') and '[<=' not in field_type else 3
            if field_type.endswith(']') and '[<=' not in field_type and length == 0:
                length = int(field_type.split('[')[1].rstrip(']'))
            try:
                values = [_value_for(inner, s + k) for k in range(length)]
            except KeyError:  # sequence of messages
                element_type = type(current[0]) if len(current) else None
                if element_type is None:
                    continue
                values = [fill(element_type(), s + k) for k in range(length)]
            setattr(msg, name, values)
            continue
        if name == 'orientation' or field_type == 'geometry_msgs/Quaternion':
            continue
        setattr(msg, name, _value_for(field_type, s))
    return msg


@pytest.fixture
def echo_process():
    proc = subprocess.Popen([sys.executable, str(ECHO)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=dict(os.environ), text=True)
    try:
        line = proc.stdout.readline()
        assert line.strip() == 'READY', f'echo process failed to start: {proc.stderr.read()}'
        yield proc
    finally:
        proc.stdin.close()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def test_fill_sets_non_default_values():
    msg = fill(msgs.ValveData())
    assert msg != msgs.ValveData()
    assert msg.header.frame_id.startswith('value-')
    assert msg.radius != 0.0 and msg.inlier_count != 0
    imp = fill(msgs.ImpedanceState())
    assert len(imp.left.desired_stiffness) == 36 and imp.left.desired_stiffness[5] != 0.0
    assert len(imp.right.joint_names) == 3


def test_every_message_round_trips_between_processes(ros, echo_process):
    node = ros.make_node('roundtrip_sender')
    qos = QoSProfile(depth=QOS_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    types = message_types()
    assert len(types) >= 13, [t.__name__ for t in types]
    sent, received, publishers = {}, {}, {}
    for k, msg_type in enumerate(types):
        name = msg_type.__name__
        sent[name] = fill(msg_type(), seed=k + 2)
        received[name] = []
        node.create_subscription(msg_type, f'/roundtrip/{name}/out', received[name].append, qos)
        publishers[name] = node.create_publisher(msg_type, f'/roundtrip/{name}/in', qos)
    ros.wait_until(lambda: all(p.get_subscription_count() > 0 for p in publishers.values()), 20.0,
                   'echo subscriptions')

    def resend_missing():
        for name, pub in publishers.items():
            if not received[name]:
                pub.publish(sent[name])
        return all(received.values())

    ros.wait_until(resend_missing, 30.0, 'echoed messages of every type')
    for name in sent:
        assert received[name][0] == sent[name], name
    # Spot checks that the comparison is about real content.
    assert math.isclose(received['ValveData'][0].radius, sent['ValveData'].radius)
    assert received['ManipulationCommand'][0].REACH == 'reach'
    assert received['BaseStepStatus'][0].DONE == 2


def test_services_round_trip_between_processes(ros, echo_process):
    node = ros.make_node('roundtrip_client')
    reset = node.create_client(srvs.ResetWorld, '/roundtrip/reset')
    request = fill(srvs.ResetWorld.Request(), seed=5)
    response = ros.call_service(reset, request, 20.0)
    assert response.success is True
    assert response.message == repr(request)
    dyn = node.create_client(srvs.SetValveDynamics, '/roundtrip/set_valve_dynamics')
    response = ros.call_service(dyn, srvs.SetValveDynamics.Request(friction_torque=-1.0), 20.0)
    assert response.success is False


def test_action_round_trips_between_processes(ros, echo_process):
    node = ros.make_node('roundtrip_action_client')
    client = ActionClient(node, actions.ApproachValve, '/roundtrip/approach')
    ros.wait_until(client.server_is_ready, 20.0, 'action server')
    feedback = []
    goal = actions.ApproachValve.Goal(rotation_angle=1.25, timeout=42.5)
    goal_future = client.send_goal_async(goal, feedback_callback=feedback.append)
    ros.wait_until(goal_future.done, 20.0, 'goal acceptance')
    handle = goal_future.result()
    assert handle.accepted
    result_future = handle.get_result_async()
    ros.wait_until(result_future.done, 20.0, 'action result')
    result = result_future.result().result
    assert result.success and result.iterations == 7
    assert result.stance_error_heading == 1.25
    assert result.message == repr(goal)
    client.destroy()
