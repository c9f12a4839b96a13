"""The web console without a browser: every request field checked, commands only from the console's own origin
with its token (a foreign origin, no origin, a wrong token, a CORS pre-flight: refused, nothing published), the
page, its files and its event stream; and the 3D scene data (URDF shapes, link poses, the depth cloud)."""
from __future__ import annotations

import http.client
import json
import math
import socket
import time
from pathlib import Path

import numpy as np
import pytest
from coman_valve_msgs.msg import ManipulationCommand
from rclpy.parameter import Parameter
from std_msgs.msg import String

from coman_valve_ros import names
from coman_valve_ros.console import scene
from coman_valve_ros.console.access import ConsoleAccess
from coman_valve_ros.console.commands import ConsoleAction, ConsoleRequestError, parse_request
from coman_valve_ros.console.server import ConsoleBindError, ConsoleServer
from coman_valve_ros.model import coman_urdf_path
from coman_valve_ros.nodes.console_node import ConsoleNode
from coman_valve_ros.nodes.qos import COMMANDS
from coman_valve_ros.robot_state.urdf_tree import RobotTree, link_poses, parse_visuals
from coman_valve_ros.testing.ros_harness import poll_until


# --- pure ------------------------------------------------------------------------------------------------------
def test_requests_are_checked_field_by_field() -> None:
    assert parse_request({'kind': 'command', 'word': 'rotate', 'angle_deg': 60}) == \
        ConsoleAction('command', word='rotate', angle=math.radians(60))
    assert parse_request({'kind': 'switch', 'word': 'stop'}).word == 'stop'
    walk = parse_request({'kind': 'walk', 'forward': 0.3, 'lateral': -0.1, 'rotate_deg': 15})
    assert (walk.forward, walk.lateral, walk.turn) == (0.3, -0.1, pytest.approx(math.radians(15)))
    assert parse_request({'kind': 'approach', 'rotation_deg': 90}).angle == pytest.approx(math.pi / 2)
    bad = [([], ''), ({'kind': 'fly'}, 'kind'), ({'kind': 'switch', 'word': 'go'}, 'word'),
           ({'kind': 'command', 'word': 'dance'}, 'word'),
           ({'kind': 'command', 'word': 'reach', 'angle_deg': 5}, 'angle_deg'),
           ({'kind': 'command', 'word': 'rotate', 'angle_deg': float('nan')}, 'angle_deg'),
           ({'kind': 'command', 'word': 'rotate', 'angle_deg': '60'}, 'angle_deg'),
           ({'kind': 'command', 'word': 'rotate', 'angle_deg': True}, 'angle_deg'),
           ({'kind': 'command', 'word': 'rotate', 'angle_deg': 1e4}, 'angle_deg'),
           ({'kind': 'walk', 'forward': 5.0}, 'forward'), ({'kind': 'walk', 'speed': 1.0}, 'speed'),
           ({'kind': 'approach', 'rotation_deg': float('inf')}, 'rotation_deg'),
           ({'kind': []}, 'kind'), ({'kind': 'switch', 'word': ['start']}, 'word'),
           ({'kind': 'walk', 'forward': 10 ** 400}, 'forward')]
    for payload, field in bad:
        with pytest.raises(ConsoleRequestError) as err:
            parse_request(payload)
        assert err.value.field == field, (payload, err.value)


def test_only_the_console_origin_with_its_token_passes() -> None:
    access = ConsoleAccess('127.0.0.1', 8080, ('http://robot-pc:8080/',))
    assert access.origins == {'http://127.0.0.1:8080', 'http://localhost:8080', 'http://robot-pc:8080'}
    assert access.refusal('http://localhost:8080', access.token) == ''
    assert access.refusal('http://robot-pc:8080', access.token) == ''
    assert 'origin' in access.refusal('http://127.0.0.1:9999', access.token)       # another local page
    assert 'origin' in access.refusal('http://evil.example', access.token)
    assert 'no Origin' in access.refusal(None, access.token)
    assert 'token' in access.refusal('http://127.0.0.1:8080', 'guess')
    assert 'token' in access.refusal('http://127.0.0.1:8080', '')
    assert ConsoleAccess('127.0.0.1', 8080).token != access.token                   # new at every start
    assert access.host_refusal('127.0.0.1:8080') == '' and access.host_refusal('robot-pc:8080') == ''
    assert 'not this console' in access.host_refusal('evil.example:8080')           # DNS rebinding
    assert 'not this console' in access.host_refusal(None)
    wildcard = ConsoleAccess('0.0.0.0', 8080)          # every interface: its own page on the loopback still works
    assert 'http://127.0.0.1:8080' in wildcard.origins and not wildcard.loopback_only


def test_scene_data_from_the_urdf_and_the_depth_image() -> None:
    urdf = Path(coman_urdf_path()).read_text()
    visuals = parse_visuals(urdf)
    assert {v.shape for v in visuals} == {'box', 'cylinder', 'sphere'} and len(visuals) > 40
    model = scene.model(visuals)
    assert json.loads(json.dumps(model)) == model and len(model[0]['origin']) == 12
    tree = RobotTree(urdf)
    poses = link_poses(tree, {'LElbj': -1.0})
    assert np.allclose(poses['base'], np.eye(4)) and {names.FRAME_TORSO, names.FRAME_LEFT_HAND} <= set(poses)
    assert not np.allclose(poses[names.FRAME_LEFT_HAND], link_poses(tree, {})[names.FRAME_LEFT_HAND])
    # A flat wall 2 m in front of an optical camera at the origin looking along base x.
    depth = np.full((24, 32), 2.0, np.float32)
    depth[0, 0], depth[1, 0] = np.nan, 9.0
    T = np.eye(4)
    T[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]          # optical z = base x, optical x = -base y
    pts, rgb = scene.depth_cloud(depth, 20.0, 20.0, 16.0, 12.0, T, 1, 3.0)
    assert len(pts) == 24 * 32 - 2 and np.allclose(pts[:, 0], 2.0) and rgb.shape == (len(pts), 3)
    centre = pts[np.argmin(np.abs(pts[:, 1]) + np.abs(pts[:, 2]))]
    assert abs(centre[1]) < 0.11 and abs(centre[2]) < 0.11
    cloud = scene.cloud_json(pts[:2], rgb[:2])
    assert len(cloud['mm']) == 6 and cloud['mm'][0] == 2000 and len(cloud['rgb']) == 6


def test_a_port_in_use_is_a_clear_error() -> None:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        s.listen()
        with pytest.raises(ConsoleBindError, match='cannot listen'):
            ConsoleServer('127.0.0.1', s.getsockname()[1], lambda a: {})


# --- over HTTP and ROS -----------------------------------------------------------------------------------------
def _post(port: int, body: bytes, headers: dict) -> tuple[int, dict]:
    conn = http.client.HTTPConnection('127.0.0.1', port, timeout=10)
    conn.request('POST', '/command', body=body, headers={'Content-Type': 'application/json', **headers})
    r = conn.getresponse()
    out = r.status, json.loads(r.read() or b'{}')
    conn.close()
    return out


def _get(port: int, path: str, host: str | None = None) -> tuple[int, bytes]:
    conn = http.client.HTTPConnection('127.0.0.1', port, timeout=10)
    conn.request('GET', path, headers={} if host is None else {'Host': host})
    r = conn.getresponse()
    status = r.status
    body = r.read(2000) if r.getheader('Content-Type', '').startswith('text/event-stream') else r.read()
    conn.close()
    return status, body


def _rebinding_and_smuggling_are_refused(port: int, token: str, own: str, rotate: bytes) -> None:
    """Two ways around the Origin check, both refused: a rebinding page, and a request hidden in a refused one's
    body."""
    # DNS rebinding: a page of another name resolving to 127.0.0.1 gets neither the page (token) nor the state,
    # and cannot command even with the token and a faked own Origin.
    status, page = _get(port, '/', host=f'evil.example:{port}')
    assert status == 403 and token.encode() not in page
    assert _get(port, f'/events?token={token}', host=f'evil.example:{port}')[0] == 403
    conn = http.client.HTTPConnection('127.0.0.1', port, timeout=10)
    conn.putrequest('POST', '/command', skip_host=True)
    for k, v in (('Host', f'evil.example:{port}'), ('Origin', own), ('X-Console-Token', token),
                 ('Content-Type', 'application/json'), ('Content-Length', str(len(rotate)))):
        conn.putheader(k, v)
    conn.endheaders(rotate)
    assert conn.getresponse().status == 403
    conn.close()
    # A refused request's body is never read as a second request (one request per connection).
    inner = (f'POST /command HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nOrigin: {own}\r\n'
             f'X-Console-Token: {token}\r\nContent-Type: application/json\r\n'
             f'Content-Length: {len(rotate)}\r\n\r\n').encode() + rotate
    outer = (f'POST /command HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nOrigin: http://evil.example\r\n'
             f'Content-Length: {len(inner)}\r\n\r\n').encode() + inner
    with socket.create_connection(('127.0.0.1', port), timeout=10) as s:
        s.sendall(outer)
        reply = b''
        while chunk := s.recv(65536):
            reply += chunk
    assert reply.startswith(b'HTTP/1.0 403') and reply.count(b'HTTP/1.') == 1, reply[:300]


def test_commands_only_from_the_console_page(ros) -> None:
    node = ros.add(ConsoleNode(context=ros.context, parameter_overrides=[
        Parameter('use_sim_time', value=False), Parameter('port', value=0)]))
    commands = ros.collect(ManipulationCommand, names.MANIPULATION_COMMAND, COMMANDS)
    switches = ros.collect(String, names.MANIPULATION_SWITCH, COMMANDS)
    port, token = node.server.port, node.server.access.token
    own = f'http://127.0.0.1:{port}'
    rotate = json.dumps({'kind': 'command', 'word': 'rotate', 'angle_deg': 60}).encode()
    with ros.spinning():
        poll_until(lambda: node._command.get_subscription_count() > 0, 10.0, 'collector matched')
        status, page = _get(port, '/')
        assert status == 200 and token.encode() in page and b'view3d' in page
        assert _get(port, '/static/console.js')[0] == 200
        assert _get(port, '/static/../server.py')[0] == 404 and _get(port, '/nowhere')[0] == 404
        assert _get(port, '/events?token=wrong')[0] == 403
        # Refused: a foreign page (as a browser sends it: its own Origin), no Origin, a wrong token, a pre-flight.
        for headers in ({'Origin': 'http://127.0.0.1:9999', 'X-Console-Token': token},
                        {'Origin': 'http://evil.example'}, {'X-Console-Token': token},
                        {'Origin': own, 'X-Console-Token': 'guess'}):
            status, answer = _post(port, rotate, headers)
            assert status == 403 and not answer['ok'], (headers, answer)
        conn = http.client.HTTPConnection('127.0.0.1', port, timeout=10)
        conn.request('OPTIONS', '/command', headers={'Origin': 'http://evil.example',
                                                     'Access-Control-Request-Method': 'POST'})
        r = conn.getresponse()
        assert r.status == 403 and 'Access-Control-Allow-Origin' not in r.headers
        r.read()
        conn.close()
        _rebinding_and_smuggling_are_refused(port, token, own, rotate)
        assert node.server.commands_refused == 6
        # Bad fields from the console's own page: 400, by field; nothing published.
        ok = {'Origin': own, 'X-Console-Token': token}
        status, answer = _post(port, b'{"kind": "command", "word": "rotate", "angle_deg": NaN}', ok)
        assert status == 400 and answer['field'] == 'angle_deg'
        assert _post(port, b'not json', ok)[0] == 400
        assert _post(port, b'{"kind": "command", "word": "fly"}', ok)[1]['field'] == 'word'
        assert _post(port, b'[' * 5000, ok)[0] == 400                       # nested past the parser's limit
        assert _post(port, b'{"kind": []}', ok)[1]['field'] == 'kind'
        assert _post(port, rotate, {**ok, 'Content-Length': 'abc'})[0] == 400
        assert _post(port, rotate, {'Origin': own})[0] == 403               # own origin, no token header
        time.sleep(0.3)
        assert commands == [] and switches == []
        # Accepted: on the topic, with its command id.
        status, answer = _post(port, rotate, ok)
        assert status == 200 and answer['ok'], answer
        poll_until(lambda: commands, 5.0, 'the rotate command on its topic')
        assert commands[-1].command == 'rotate' and commands[-1].angle == pytest.approx(math.radians(60))
        assert commands[-1].command_id == answer['command_id']
        assert _post(port, b'{"kind": "switch", "word": "start"}', ok)[0] == 200
        poll_until(lambda: switches, 5.0, 'the switch word')
        assert switches[-1].data == 'start'
        status, events = _get(port, f'/events?token={token}')
        assert status == 200 and b'event: model' in events
    # A command the executor did not take in time is withdrawn: the page was told "not sent", so it never goes.
    node.set_parameters([Parameter('command_timeout', value=0.2)])
    n = len(commands)
    answer = node._on_command(parse_request({'kind': 'command', 'word': 'reach'}))   # nothing spins: times out
    assert not answer['ok'] and 'not sent' in answer['message']
    ros.spin_for(0.5)                                                                 # the executor runs now
    assert len(commands) == n


def test_the_executable_serves_and_takes_commands(tmp_path) -> None:
    """``console_node`` as users start it (its own process, run_node's executor): it logs its URL, serves the page,
    and a command from the page's origin with the page's token is published (the answer comes once its executor
    sent it), one from elsewhere refused."""
    import re
    import subprocess
    import sys

    exe = Path(sys.executable).with_name('console_node')
    log = tmp_path / 'console_node.log'
    with log.open('w') as out:                  # a file, not a pipe: a chatty node never blocks on a full pipe
        proc = subprocess.Popen([str(exe), '--ros-args', '-p', 'port:=0', '-p', 'use_sim_time:=false'],
                                stdout=out, stderr=subprocess.STDOUT, text=True)
    try:
        url = None
        deadline = time.monotonic() + 30.0
        while url is None and time.monotonic() < deadline:
            if m := re.search(r'open (http://127\.0\.0\.1:(\d+)/)', log.read_text()):
                url, port = m.group(1), int(m.group(2))
            time.sleep(0.1)
        assert url, 'no URL logged'
        status, page = _get(port, '/')
        token = re.search(rb"CONSOLE_TOKEN = '([^']+)'", page).group(1).decode()
        status, answer = _post(port, b'{"kind": "switch", "word": "start"}',
                               {'Origin': f'http://127.0.0.1:{port}', 'X-Console-Token': token})
        assert status == 200 and answer['ok'], answer
        assert _post(port, b'{"kind": "switch", "word": "start"}', {'Origin': 'http://evil.example'})[0] == 403
    finally:
        proc.terminate()
        proc.wait(timeout=20)
