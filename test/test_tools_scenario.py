"""Scenario runner pieces that need no running robot: the world it asks for, and the Monte Carlo ranges."""
from __future__ import annotations

import math
import os

import numpy as np
import pytest

from coman_valve_ros.perception.geometry import quaternion_to_rotation
from coman_valve_ros.tools.scenario import ScenarioConfig, montecarlo_configs, node_class


def test_world_request_places_the_valve_facing_the_start():
    config = ScenarioConfig(valve_distance=1.5, valve_bearing=20.0, valve_height=0.8, start_x=0.3, start_y=-0.2,
                            start_yaw=30.0, friction=3.0)
    req = config.world_request()
    p = np.array([req.valve_pose.position.x, req.valve_pose.position.y, req.valve_pose.position.z])
    start = np.array([0.3, -0.2])
    offset = p[:2] - start
    assert math.isclose(np.linalg.norm(offset), 1.5, abs_tol=1e-9)
    assert math.isclose(math.degrees(math.atan2(offset[1], offset[0])), 50.0, abs_tol=1e-9)
    assert p[2] == 0.8 and req.stand_height == 0.8 and req.friction_torque == 3.0
    o = req.valve_pose.orientation
    R = quaternion_to_rotation(np.array([o.x, o.y, o.z, o.w]))
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    # z (out of the face) points back at the start, horizontally.
    np.testing.assert_allclose(R[:, 2], np.append(-offset / np.linalg.norm(offset), 0.0), atol=1e-9)
    assert math.isclose(req.robot_start.theta, math.radians(30.0))


def test_montecarlo_ranges_follow_the_issue():
    configs = montecarlo_configs(50, seed=3, target_angle=60.0)
    assert len(configs) == 50 and len({c.seed for c in configs}) == 50
    for c in configs:
        assert 1.0 <= c.valve_distance <= 2.0 and -30.0 <= c.valve_bearing <= 30.0
        assert 0.6 <= c.valve_height <= 1.0 and 0.1 <= c.valve_radius <= 0.2 and 0.5 <= c.friction <= 3.0


def test_every_robot_node_module_has_exactly_one_node_class():
    from coman_valve_ros.tools.scenario import RECORDER_NODE, ROBOT_NODES
    for module in (*ROBOT_NODES.values(), RECORDER_NODE[1]):
        assert node_class(module).__module__ == module


def test_mission_domain_isolates_missions_unless_told(monkeypatch):
    """Two missions on one machine must not share a DDS domain by accident (one's walking_node would take the
    other's /clock and step status); an explicit choice or $ROS_DOMAIN_ID is respected."""
    import subprocess
    import sys

    from coman_valve_ros.tools import scenario

    monkeypatch.setattr(scenario, '_CLAIMED_DOMAIN', None)
    monkeypatch.setenv('ROS_DOMAIN_ID', '42')
    assert scenario.mission_domain(-1) == 42
    assert scenario.mission_domain(7) == 7 and scenario.os.environ['ROS_DOMAIN_ID'] == '7'
    # Without $ROS_DOMAIN_ID: each process claims a free domain (held while it runs), so two at once differ.
    code = ('import os, sys; os.environ.pop("ROS_DOMAIN_ID", None); '
            'from coman_valve_ros.tools import scenario; print(scenario.mission_domain(-1), flush=True); '
            'sys.stdin.read()')
    procs = [subprocess.Popen([sys.executable, '-c', code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              stderr=subprocess.DEVNULL, text=True) for _ in range(2)]
    try:
        ids = [int(p.stdout.readline()) for p in procs]
    finally:
        for p in procs:
            p.communicate('', timeout=30)
    assert ids[0] != ids[1] and all(1 <= i <= 100 for i in ids)


def test_nodes_off_the_control_loop_start_niced_and_the_loop_does_not():
    import subprocess
    import sys

    from coman_valve_ros.tools.scenario import BACKGROUND_NICENESS, ROBOT_NODES, _prepare_child

    loop = {'sim_node', 'impedance_planner_node', 'manipulation_node'}
    assert loop <= set(ROBOT_NODES) and not loop & set(BACKGROUND_NICENESS)
    assert all(n > 0 for n in BACKGROUND_NICENESS.values())
    own = os.getpriority(os.PRIO_PROCESS, 0)
    child = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(30)'],
                             preexec_fn=lambda: _prepare_child(BACKGROUND_NICENESS['recorder_node']))
    try:
        assert os.getpriority(os.PRIO_PROCESS, child.pid) == min(19, own + BACKGROUND_NICENESS['recorder_node'])
    finally:
        child.kill()
        child.wait(timeout=10)


def test_the_pilot_thread_is_niced_alone_and_restored():
    import threading

    from coman_valve_ros.tools.scenario import _nice_this_thread

    seen: dict[str, int | None] = {}

    def body() -> None:
        tid = threading.get_native_id()
        start = os.getpriority(os.PRIO_PROCESS, tid)
        seen['before'] = _nice_this_thread(5)
        seen['niced'] = os.getpriority(os.PRIO_PROCESS, tid)
        seen['main'] = os.getpriority(os.PRIO_PROCESS, main_tid)
        _nice_this_thread(start, absolute=True)
        seen['after'], seen['start'] = os.getpriority(os.PRIO_PROCESS, tid), start

    main_tid = threading.get_native_id()
    main_before = os.getpriority(os.PRIO_PROCESS, main_tid)
    worker = threading.Thread(target=body)
    worker.start()
    worker.join(10.0)
    assert seen['before'] == seen['start'] and seen['niced'] == min(19, seen['start'] + 5)
    assert seen['main'] == main_before              # only the calling thread
    if os.geteuid() == 0:                           # raising priority back needs CAP_SYS_NICE
        assert seen['after'] == seen['start']


def test_montecarlo_trials_get_domains_of_their_own(monkeypatch):
    from coman_valve_ros.testing import ros_harness
    from coman_valve_ros.tools.scenario import trial_domain

    # This test process keeps its own domain and lock afterwards (claiming replaces the held lock).
    monkeypatch.setattr(ros_harness, '_DOMAIN_LOCK', ros_harness._DOMAIN_LOCK)
    monkeypatch.delenv('ROS_DOMAIN_ID', raising=False)
    monkeypatch.delenv('ROS_AUTOMATIC_DISCOVERY_RANGE', raising=False)
    first, second = trial_domain(0), trial_domain(1)
    assert 1 <= first <= 100 and 1 <= second <= 100 and first != second
    assert os.environ['ROS_DOMAIN_ID'] == str(second)
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'


class _StateMachinePilot:
    """A pilot whose manipulation module is the real transition table, with motions that complete at once."""

    def __init__(self, sm) -> None:
        from types import SimpleNamespace
        self.sm, self.sent = sm, []
        self.node = SimpleNamespace(manipulation_state=None)
        self._sync()

    def _sync(self) -> None:
        from types import SimpleNamespace
        self.node.manipulation_state = SimpleNamespace(state=self.sm.state.value)

    def command(self, word, angle=0.0, timeout_sec=5.0):
        from coman_valve_ros.tools.pilot import CommandOutcome
        self.sent.append(word)
        d = self.sm.command(word, angle)
        if d.accepted:
            self.sm.motion_done(d.motion)
        self._sync()
        return CommandOutcome(word, d.accepted, d.reason, self.sm.state.value)

    def wait_for_state(self, states, timeout_sec, progress=None):
        if progress is not None:
            progress()
        return self.node.manipulation_state


@pytest.mark.parametrize('grasp_ended', ['failed', 'stopped', 'never started'])
def test_backing_off_after_failed_grasps_releases_first_when_the_module_asks_for_it(grasp_ended):
    """The re-approach's first step: after a Grasp that moved and failed (or was stopped), the module refuses
    disengage until the hands opened; the runner releases first and ends disengaged. After a Grasp refused at
    planning nothing is to be opened: release is refused and disengage goes at once."""
    from coman_valve_ros.manipulation.state_machine import State, ValveTurnStateMachine
    from coman_valve_ros.tools.scenario import back_off_arms_after_failed_grasps
    sm = ValveTurnStateMachine()
    sm.switch('start')
    sm.set_valve_data(True)
    sm.motion_done(sm.command('reach').motion)
    assert sm.command('grasp').accepted
    if grasp_ended == 'stopped':
        sm.switch('stop')
        sm.switch('start')
    else:
        sm.motion_failed(State.GRASPING, 'grasp not holding', moved=grasp_ended == 'failed')
    pilot = _StateMachinePilot(sm)
    waited = []
    state = back_off_arms_after_failed_grasps(pilot, 1.0, waited.append, 'cycle 1: ')
    assert state.state == 'disengaged'
    assert pilot.sent == ['release', 'disengage']
    assert waited == (['release', 'disengage'] if grasp_ended != 'never started' else ['disengage'])
