"""The web console in a real browser (headless Chromium): the page loads and draws the robot, and clicking through
start, reach, grasp, rotate 60 deg, release, disengage turns the simulated valve by 60 +- 5 deg (lockstep, in one
process: sim_node + impedance_planner_node + manipulation_node + console_node; the valve data comes from the
test, as in test_manipulation_integration). A page of another origin, in the same browser, cannot command.

Skipped, saying how to install them, only where no Chromium / chromedriver can be found (``make browser``).
"""
from __future__ import annotations

import math
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest
from rclpy.parameter import Parameter

from coman_valve_ros.nodes.console_node import ConsoleNode
from coman_valve_ros.testing.browser import BrowserUnavailable, headless_chromium
from coman_valve_ros.testing.manipulation_rig import SIM_TIME_BUDGET, Rig
from coman_valve_ros.testing.ros_harness import poll_until

#: share of the 3D view's pixels that differ from its background once the robot is drawn (the robot, the grid)
MIN_DRAWN_SHARE = 0.03
#: counts the 3D view's pixels that are not its background colour (#101317)
DRAWN_SHARE_JS = """
const c = document.getElementById('view3d'), d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
let n = 0;
for (let i = 0; i < d.length; i += 4)
  if (Math.abs(d[i] - 16) + Math.abs(d[i + 1] - 19) + Math.abs(d[i + 2] - 23) > 30) n++;
return n / (d.length / 4);"""


@pytest.fixture
def browser():
    try:
        driver = headless_chromium()
    except BrowserUnavailable as exc:
        pytest.skip(f'no headless Chromium: {exc}')
    yield driver
    driver.quit()


def _foreign_page(console_port: int, token: str) -> ThreadingHTTPServer:
    """Another local web page: its script posts a rotate to the console twice, as a malicious page would: as a
    'simple' request the browser sends without asking (no token), and with the console's token (as if it had
    leaked), which makes the browser ask first (a CORS pre-flight)."""
    body = "JSON.stringify({kind: 'command', word: 'rotate', angle_deg: 90})"
    url = f'http://127.0.0.1:{console_port}/command'
    script = (f"const a = fetch('{url}', {{method: 'POST', headers: {{'Content-Type': 'text/plain'}}, body: {body}}})"
              ".then(r => 'status ' + r.status).catch(e => 'blocked');"
              f"const b = fetch('{url}', {{method: 'POST', headers: {{'Content-Type': 'application/json', "
              f"'X-Console-Token': '{token}'}}, body: {body}}}).then(r => 'status ' + r.status)"
              ".catch(e => 'blocked');"
              "Promise.all([a, b]).then(v => document.title = 'done ' + v.join(' / '));")
    page = f'<html><body><script>{script}</script></body></html>'.encode()

    class Page(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            self.send_response(200)
            self.send_header('Content-Type', 'text/html')
            self.send_header('Content-Length', str(len(page)))
            self.end_headers()
            self.wfile.write(page)

        def log_message(self, *args) -> None:
            pass

    server = ThreadingHTTPServer(('127.0.0.1', 0), Page)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


def test_clicking_through_a_cycle_turns_the_valve_60_deg(ros, browser, tmp_path) -> None:
    rig = Rig(ros)
    console = ros.add(ConsoleNode(context=ros.context, parameter_overrides=[Parameter('port', value=0)]))
    valve = rig.valve_from_ground_truth()       # read from the sim now: inside spinning() another thread steps it
    with ros.spinning():
        browser.get(console.server.url)
        poll_until(lambda: browser.execute_script('return window.consoleStats.states') > 3, 20.0, 'live state')
        poll_until(lambda: browser.execute_script(DRAWN_SHARE_JS) > MIN_DRAWN_SHARE, 10.0, 'the robot drawn')
        browser.save_screenshot(str(tmp_path / 'console_start.png'))
        assert browser.find_element('id', 'link').text == 'connected'

        def click(button: str, until_state: str, timeout: float = SIM_TIME_BUDGET) -> None:
            browser.find_element('id', f'btn-{button}').click()
            poll_until(lambda: rig.state.state in (until_state, 'fault'), timeout, f'{button} -> {until_state}')
            assert rig.state.state == until_state, rig.state.reason

        click('start', 'idle', 10.0)
        rig.publish_valve_from_ground_truth(valve)
        poll_until(lambda: rig.state.valve_data_valid, 10.0, 'valve data accepted')
        a0 = rig.angle()
        click('reach', 'reached')
        click('grasp', 'grasped')
        field = browser.find_element('id', 'rotate-deg')
        field.clear()
        field.send_keys('60')
        click('rotate', 'rotated')
        browser.save_screenshot(str(tmp_path / 'console_rotated.png'))
        click('release', 'released')
        click('disengage', 'disengaged')
        turned = math.degrees(rig.angle() - a0)
        print(f'valve turned {turned:.1f} deg by clicks (commanded 60)')
        assert abs(turned - 60.0) <= 5.0, turned
        answers = browser.execute_script('return window.consoleStats.answers')
        assert len(answers) == 6 and all(a['ok'] for a in answers), answers

        # A page of another origin in the same browser posts a rotate: refused, nothing moves.
        refused, n = console.server.commands_refused, rig.state.commands_received
        foreign = _foreign_page(console.server.port, console.server.access.token)
        try:
            browser.get(f'http://127.0.0.1:{foreign.server_address[1]}/')
            poll_until(lambda: browser.title.startswith('done'), 10.0, 'the foreign fetches settled')
            print(f'foreign page: {browser.title}')
        finally:
            foreign.shutdown()
        poll_until(lambda: console.server.commands_refused > refused, 5.0, 'the foreign command refused')
        assert rig.state.commands_received == n and rig.state.state == 'disengaged'
