"""Benchmark: the web console's latency from a click to the command on its topic, and the page's frame rate while
the robot turns the valve. Prints one JSON object.

In one process (lockstep): sim_node + impedance_planner_node + manipulation_node (the test rig of
test_manipulation_integration, valve data from the ground truth) + console_node, and a headless Chromium on the
console page (``make browser``).

* ``click_to_topic_ms``: ``--clicks`` clicks on Stop / Start (alternating, the robot idle): from the click
  handler's ``Date.now()`` in the page to the switch word's arrival at a subscriber of
  /coman/manipulation/switch in this process (same machine clock) [ms]: median, p95, max.
* ``page_fps_rotate``: frames the page's 3D view drew per wall second during a 60 deg Rotate commanded from the
  page (it redraws on each state update, ``update_rate``, and on interaction); ``states_per_s`` the state
  events it received; ``state_build_ms``: console_node's time to build one state update (median, p95).

  .venv/bin/python test/benchmarks/bench_console.py [--clicks 20]
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import time

from rclpy.parameter import Parameter
from std_msgs.msg import String

from coman_valve_ros import names
from coman_valve_ros.nodes.console_node import ConsoleNode
from coman_valve_ros.nodes.qos import COMMANDS
from coman_valve_ros.testing.browser import headless_chromium
from coman_valve_ros.testing.manipulation_rig import SIM_TIME_BUDGET, Rig
from coman_valve_ros.testing.ros_harness import RosHarness, isolate_dds, poll_until


def _stats(xs: list[float]) -> dict[str, float]:
    xs = sorted(xs)
    return {'median': round(statistics.median(xs), 2), 'p95': round(xs[min(len(xs) - 1, int(0.95 * len(xs)))], 2),
            'max': round(xs[-1], 2), 'n': len(xs)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--clicks', type=int, default=20)
    options = parser.parse_args()
    isolate_dds()
    ros = RosHarness.create()
    driver = headless_chromium()
    try:
        rig = Rig(ros)
        console = ros.add(ConsoleNode(context=ros.context, parameter_overrides=[Parameter('port', value=0)]))
        arrivals: list[float] = []
        ros.make_node('bench_switch_listener').create_subscription(
            String, names.MANIPULATION_SWITCH, lambda _m: arrivals.append(time.time() * 1000.0), COMMANDS)
        valve = rig.valve_from_ground_truth()
        with ros.spinning():
            driver.get(console.server.url)
            poll_until(lambda: driver.execute_script('return window.consoleStats.states') > 3, 20.0, 'live state')
            latencies = []
            for k in range(options.clicks):
                n = len(arrivals)
                driver.find_element('id', 'btn-stop' if k % 2 == 0 else 'btn-start').click()
                poll_until(lambda n=n: len(arrivals) > n, 10.0, 'the switch word')
                clicked = driver.execute_script('return window.consoleStats.clicks.at(-1).t')
                latencies.append(arrivals[-1] - clicked)
                time.sleep(0.1)
            if rig.state.state != 'idle':
                driver.find_element('id', 'btn-start').click()
                poll_until(lambda: rig.state.state == 'idle', 10.0, 'idle')
            rig.publish_valve_from_ground_truth(valve)
            poll_until(lambda: rig.state.valve_data_valid, 10.0, 'valve data')
            a0 = rig.angle()
            for button, state in (('reach', 'reached'), ('grasp', 'grasped')):
                driver.find_element('id', f'btn-{button}').click()
                poll_until(lambda s=state: rig.state.state in (s, 'fault'), SIM_TIME_BUDGET, state)
            field = driver.find_element('id', 'rotate-deg')
            field.clear()
            field.send_keys('60')
            frames0, states0, t0 = (*driver.execute_script(
                'return [window.consoleStats.frames, window.consoleStats.states]'), time.monotonic())
            driver.find_element('id', 'btn-rotate').click()
            poll_until(lambda: rig.state.state in ('rotated', 'fault'), SIM_TIME_BUDGET, 'rotated')
            frames1, states1 = driver.execute_script('return [window.consoleStats.frames, window.consoleStats.states]')
            wall = time.monotonic() - t0
            turned = math.degrees(rig.angle() - a0)
        print(json.dumps({
            'click_to_topic_ms': _stats(latencies),
            'page_fps_rotate': round((frames1 - frames0) / wall, 1),
            'states_per_s': round((states1 - states0) / wall, 1),
            'rotate_wall_s': round(wall, 1),
            'state_build_ms': _stats(list(console.build_ms)) if console.build_ms else None,
            'valve_turned_deg': round(turned, 1),
            'update_rate_hz': console.values['update_rate'],
        }, indent=2))
    finally:
        driver.quit()
        ros.shutdown()


if __name__ == '__main__':
    main()
