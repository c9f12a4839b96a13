"""Mission runner pieces that need no running robot: the world it asks for, the Monte Carlo ranges, the nodes'
parameters and domains, and the mission's decisions on fake answers."""
from __future__ import annotations

import math
import os

import numpy as np
import pytest

from coman_valve_ros.perception.geometry import quaternion_to_rotation
from coman_valve_ros.tools.mission.config import ScenarioConfig
from coman_valve_ros.tools.mission.launcher import node_class
from coman_valve_ros.tools.mission.montecarlo import montecarlo_configs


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


def test_every_robot_node_is_started_by_its_executable_and_named_after_it(monkeypatch):
    """The launcher starts each node by its executable name and writes the run's parameters under that name:
    the module's one Node class must be the one its console script runs, and name its node so."""
    import re
    from pathlib import Path

    from rclpy.node import Node

    from coman_valve_ros.tools.mission.launcher import CONSOLE_NODE, RECORDER_NODE, ROBOT_NODES

    class Named(Exception):
        pass

    def capture_name(self, node_name, *args, **kwargs):
        raise Named(node_name)

    setup = (Path(__file__).resolve().parents[1] / 'setup.py').read_text()
    monkeypatch.setattr(Node, '__init__', capture_name)
    for executable, module in (*ROBOT_NODES.items(), RECORDER_NODE, CONSOLE_NODE):
        assert re.search(rf"'{executable}': '{re.escape(module)}:main'", setup), executable
        with pytest.raises(Named) as named:
            node_class(module)()
        assert named.value.args[0] == executable


def test_run_parameters_go_in_a_yaml_file_after_the_config_and_the_mission_profile(tmp_path):
    """--processes: a node's command line is its config/<node>.yaml, config/mission.yaml when it has a section
    for the node, then the run's values in a generated file; the values keep their types (a string that reads
    as a number or a bool, a list of strings with colons)."""
    from pathlib import Path

    import yaml

    from coman_valve_ros.tools.mission.launcher import NodeProcesses, config_file, config_path, node_parameters

    runner = NodeProcesses(tmp_path / 'logs')
    config = ScenarioConfig(seed=12, clock_mode='paced', real_time_factor=0.5)
    cmd = runner.command('walking_node', {'use_sim_time': True, 'odd': ['a:1', 'true'], 'name': '007'})
    files = [cmd[k + 1] for k, arg in enumerate(cmd) if arg == '--params-file']
    assert cmd[1] == '--ros-args' and '-p' not in cmd
    assert files[:2] == [str(config_file('walking_node')), str(config_path('mission.yaml'))]
    assert yaml.safe_load(Path(files[2]).read_text()) == {'walking_node': {'ros__parameters': {
        'use_sim_time': True, 'odd': ['a:1', 'true'], 'name': '007'}}}
    profile = yaml.safe_load(Path(files[1]).read_text())
    assert profile['walking_node']['ros__parameters']['placement.distance_max'] == 0.28
    # every robot node finds its own file (the planner's is config/impedance.yaml, not named after the node)
    for node, name in (('sim_node', 'sim.yaml'), ('perception_node', 'perception.yaml'),
                       ('walking_node', 'walking.yaml'), ('manipulation_node', 'manipulation.yaml'),
                       ('impedance_planner_node', 'impedance.yaml'), ('recorder_node', 'recorder.yaml')):
        assert config_file(node) is not None and config_file(node).name == name, node
    sim_files = [a for a in runner.command('sim_node', node_parameters('sim_node', config, tmp_path / 'run'))
                 if a.endswith('.yaml')]
    assert sim_files[1] == str(config_path('mission.yaml'))           # lockstep missions: /clock every tick
    assert profile['sim_node']['ros__parameters']['clock_rate'] == 0.0
    perception_files = [a for a in runner.command('perception_node', {}) if a.endswith('.yaml')]
    assert len(perception_files) == 2 and 'mission' not in ''.join(perception_files)   # no section: not passed
    assert yaml.safe_load(Path(sim_files[2]).read_text())['sim_node']['ros__parameters'] == {
        'use_sim_time': True, 'gui': False, 'seed': 12, 'clock_mode': 'paced', 'real_time_factor': 0.5}


def test_mission_domain_isolates_missions_unless_told(monkeypatch):
    """Two missions on one machine must not share a DDS domain by accident (one's walking_node would take the
    other's /clock and step status); an explicit choice or $ROS_DOMAIN_ID is respected."""
    import subprocess
    import sys

    from coman_valve_ros.tools.mission import launcher

    monkeypatch.setattr(launcher, '_claimed_domain', None)
    monkeypatch.setenv('ROS_DOMAIN_ID', '42')
    assert launcher.mission_domain(-1) == 42
    assert launcher.mission_domain(7) == 7 and os.environ['ROS_DOMAIN_ID'] == '7'
    # Without $ROS_DOMAIN_ID: each process claims a free domain (held while it runs), so two at once differ.
    code = ('import os, sys; os.environ.pop("ROS_DOMAIN_ID", None); '
            'from coman_valve_ros.tools.mission import launcher; print(launcher.mission_domain(-1), flush=True); '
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

    from coman_valve_ros.tools.mission.launcher import BACKGROUND_NICENESS, ROBOT_NODES, _prepare_child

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

    from coman_valve_ros.tools.mission.launcher import nice_this_thread

    seen: dict[str, int | None] = {}

    def body() -> None:
        tid = threading.get_native_id()
        start = os.getpriority(os.PRIO_PROCESS, tid)
        seen['before'] = nice_this_thread(5)
        seen['niced'] = os.getpriority(os.PRIO_PROCESS, tid)
        seen['main'] = os.getpriority(os.PRIO_PROCESS, main_tid)
        nice_this_thread(start, absolute=True)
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
    from coman_valve_ros import dds
    from coman_valve_ros.tools.mission.launcher import trial_domain

    # This test process keeps its own domain claimed meanwhile (a claim releases the one held before).
    monkeypatch.setattr(dds, '_claim', None)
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
    from coman_valve_ros.tools.mission.mission import back_off_arms_after_failed_grasps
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


class _ApproachPilot:
    """A pilot whose ApproachValve answers come from a list (walking_node's outcomes, faked)."""

    def __init__(self, answers) -> None:
        from types import SimpleNamespace
        self.answers, self.asked = list(answers), []
        self.node = SimpleNamespace(manipulation_state=None)

    def approach_valve(self, rotation_angle, timeout_sec, feedback=None):
        self.asked.append(round(math.degrees(rotation_angle), 6))
        return self.answers.pop(0)


def _approach_answer(success: bool, outcome, message: str = ''):
    from coman_valve_msgs.action import ApproachValve
    return ApproachValve.Result(success=success, outcome=int(outcome), message=message)


def _mission(pilot, **config):
    from types import SimpleNamespace

    from coman_valve_ros.tools.mission.config import MissionResult
    from coman_valve_ros.tools.mission.mission import Mission
    observer = SimpleNamespace(valve_angle=None, sim_time=0.0, k_x_d=[])
    return Mission(ScenarioConfig(progress=False, **config), pilot, observer, MissionResult(), lambda: None)


def test_an_infeasible_approach_asks_for_half_the_turn_and_other_failures_end_the_mission():
    """The runner halves the turn per cycle when walking_node says no stance allows it (outcome INFEASIBLE, not
    the words of its message) down to min_rotate_step; any other failed approach fails the mission."""
    from coman_valve_ros.interfaces import ApproachOutcome
    from coman_valve_ros.tools.mission.config import MissionFailed

    pilot = _ApproachPilot([_approach_answer(False, ApproachOutcome.INFEASIBLE, 'placement failed'),
                            _approach_answer(True, ApproachOutcome.SUCCEEDED, 'within tolerance')])
    mission = _mission(pilot, rotate_step=60.0, min_rotate_step=20.0)
    assert mission.approach(60.0) == 30.0 and pilot.asked == [60.0, 30.0]
    assert [a['success'] for a in mission.result.approach['attempts']] == [False, True]
    assert mission.result.approach['rotate_step_deg'] == 30.0
    # Words do not decide: a walk failure whose message says 'feasible' is no reason to ask for less.
    pilot = _ApproachPilot([_approach_answer(False, ApproachOutcome.WALK_FAILED, 'no feasible step')])
    with pytest.raises(MissionFailed, match='approach_valve failed: no feasible step'):
        _mission(pilot).approach(60.0)
    # Infeasible down to the smallest step: fails with walking_node's reason.
    pilot = _ApproachPilot([_approach_answer(False, ApproachOutcome.INFEASIBLE, 'no stance')] * 3)
    with pytest.raises(MissionFailed, match='no stance'):
        _mission(pilot, min_rotate_step=20.0).approach(60.0)
    assert pilot.asked == [60.0, 30.0]


def test_pilot_results_of_walks_and_manipulation_states():
    from types import SimpleNamespace

    from coman_valve_ros.tools.pilot import TaskResult, manipulation_result, walk_result

    def walking(state):
        return SimpleNamespace(state=state)

    assert walk_result(None) is None
    assert walk_result(walking('done')) is TaskResult.SUCCEEDED
    assert walk_result(walking('rejected')) is TaskResult.REJECTED
    assert walk_result(walking('stopped')) is TaskResult.STOPPED
    assert walk_result(walking('walking')) is None and walk_result(walking('idle')) is None
    assert walk_result(walking('idle'), stop_command=True) is TaskResult.SUCCEEDED
    awaited = {'reached', 'idle'}
    assert manipulation_result(None, awaited) is None
    assert manipulation_result(SimpleNamespace(state='reached'), awaited) is TaskResult.SUCCEEDED
    assert manipulation_result(SimpleNamespace(state='reaching'), awaited) is None
    assert manipulation_result(SimpleNamespace(state='fault'), awaited) is TaskResult.FAULT
    assert manipulation_result(SimpleNamespace(state='disabled'), awaited) is TaskResult.STOPPED


def test_the_pilot_watch_ends_every_wait_unless_unwatched():
    """The mission's liveness check is the pilot's watch: called at every check of a wait, what it raises ends
    the wait; an unwatched wait (after a node died) runs to its own end."""
    from types import SimpleNamespace

    from coman_valve_ros.tools.pilot import Pilot

    class Died(Exception):
        pass

    calls = []

    def watch():
        calls.append(1)
        if len(calls) >= 3:
            raise Died

    pilot = Pilot(SimpleNamespace(), None, watch=watch)
    with pytest.raises(Died):
        pilot.spin_until(lambda: False, 5.0)
    assert len(calls) == 3
    assert pilot.spin_until(lambda: False, 0.05, watched=False) is False and len(calls) == 3
    assert Pilot(SimpleNamespace(), None).spin_until(lambda: True, 1.0) is True


def test_domain_claims_differ_and_are_released_by_the_next(monkeypatch):
    from coman_valve_ros import dds

    monkeypatch.setattr(dds, '_claim', None)      # this test process keeps its own claim meanwhile
    first = dds.claim_domain(3)
    held = dds._claim
    second = dds.claim_domain(3)          # tries the same ids first: the first is held, so the next one
    assert 1 <= first <= 100 and second != first and dds._claim is not held
    third = dds.claim_domain(3)           # the first was released by the second claim
    assert third == first


def test_composed_nodes_get_their_config_then_the_mission_profile_then_the_run_values(ros):
    """Composed (no --processes): the same order as the processes' files: walking_node gets config/walking.yaml,
    the mission's placement.distance_max over it, and the run's values over both."""
    import yaml

    from coman_valve_ros.tools.mission.launcher import ROBOT_NODES, ComposedNodes, config_file

    composed = ComposedNodes(ros.context)
    try:
        composed.start('walking_node', ROBOT_NODES['walking_node'], {'use_sim_time': True, 'control_rate': 10.0})
        node = composed.nodes['walking_node']
        own = yaml.safe_load(config_file('walking_node').read_text())['walking_node']['ros__parameters']
        assert node.get_parameter('placement.distance_max').value == 0.28 != own['placement.distance_max']
        assert node.get_parameter('step.max_forward').value == own['step.max_forward']
        assert node.get_parameter('control_rate').value == 10.0 != own['control_rate']
    finally:
        composed.shutdown()


class _TurningPilot(_StateMachinePilot):
    """The state-machine pilot with the module's turn counts: a Rotate adds its angle to ``angle_turned``, the
    Release after it to ``angle_turned_measured`` (the hands measured it), as manipulation_node reports them.
    ``grasp_fails``: that many Grasps end back in 'reached' (blocked), with a reason."""

    def __init__(self, sm, grasp_fails: int = 0, lag: float = 0.0) -> None:
        self.turned = self.measured = self.pending = 0.0
        self.grasp_fails = grasp_fails
        self.lag = lag            # [rad] each Rotate turns this much less than commanded (compliant hands)
        super().__init__(sm)

    def _sync(self) -> None:
        from types import SimpleNamespace
        self.node.manipulation_state = SimpleNamespace(
            state=self.sm.state.value, reason='blocked by a spoke' if self.grasp_fails else '',
            angle_turned=self.turned, angle_turned_measured=self.measured)

    def command(self, word, angle=0.0, timeout_sec=5.0):
        from coman_valve_ros.manipulation.state_machine import State
        from coman_valve_ros.tools.pilot import CommandOutcome
        self.sent.append((word, round(math.degrees(angle), 6)))
        d = self.sm.command(word, angle)
        if d.accepted and word == 'grasp' and self.grasp_fails:
            self.grasp_fails -= 1
            self.sm.motion_failed(State.GRASPING, 'blocked by a spoke', moved=False)
        elif d.accepted:
            self.sm.motion_done(d.motion)
            if word == 'rotate':
                self.turned += angle
                self.pending = angle - self.lag
            if word == 'release':
                self.measured, self.pending = self.measured + self.pending, 0.0
        self._sync()
        return CommandOutcome(word, d.accepted, d.reason, self.sm.state.value)


def test_the_cycle_sends_fig6_primitives_until_the_module_measured_the_target():
    """Mission.cycle over the real transition table: 150 deg in 60 deg steps is two full cycles and a 30 deg one
    (the last turns what is left); a grasp blocked once is retried and counted."""
    from coman_valve_ros.manipulation.state_machine import ValveTurnStateMachine

    sm = ValveTurnStateMachine()
    sm.switch('start')
    sm.set_valve_data(True)
    pilot = _TurningPilot(sm, grasp_fails=1)
    mission = _mission(pilot, target_angle=150.0, rotate_step=60.0)
    mission.cycle()
    words = [w for w, _ in pilot.sent]
    assert words == ['reach', 'grasp', 'grasp', 'rotate', 'release', 'disengage'] + [
        'reach', 'grasp', 'rotate', 'release', 'disengage'] * 2
    assert [a for w, a in pilot.sent if w in ('reach', 'rotate')] == [60.0, 60.0, 60.0, 60.0, 30.0, 30.0]
    result = mission.result
    assert result.cycles == 3 and result.grasp_retries == 1 and not result.faults
    assert result.angle_measured_deg == pytest.approx(150.0) and result.angle_commanded_deg == pytest.approx(150.0)


def test_the_last_cycle_adds_what_the_rotates_fell_short_by():
    """Compliant hands end each Rotate behind the arc: with 3 deg short per Rotate, 120 deg is two 60 deg cycles
    (114 measured) and a last one of the 6 deg left + 3 deg, not a 6 deg one and another top-up."""
    from coman_valve_ros.manipulation.state_machine import ValveTurnStateMachine

    sm = ValveTurnStateMachine()
    sm.switch('start')
    sm.set_valve_data(True)
    pilot = _TurningPilot(sm, lag=math.radians(3.0))
    mission = _mission(pilot, target_angle=120.0, rotate_step=60.0)
    mission.cycle()
    assert [a for w, a in pilot.sent if w == 'rotate'] == pytest.approx([60.0, 60.0, 9.0])
    assert mission.result.cycles == 3
    assert mission.result.angle_measured_deg == pytest.approx(120.0)
