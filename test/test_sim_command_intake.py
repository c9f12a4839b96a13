"""The sim's pure policies without ROS: command intake and lockstep gate (simulation/command_intake.py), the
ResetWorld validation (world.reset_options) and the parameter spec building the world (simulation/parameters.py)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from coman_valve_ros.simulation.camera import CameraParams
from coman_valve_ros.simulation.command_intake import CommandIntake, Gate, PublisherPoll
from coman_valve_ros.simulation.parameters import PARAMETERS, default_valve, watchdog_config, world_config
from coman_valve_ros.simulation.softhand import HandParams
from coman_valve_ros.simulation.valve import ValveConfigError, ValveParams
from coman_valve_ros.simulation.walker import WalkerLimits
from coman_valve_ros.simulation.watchdog import CommandWatchdog, WatchdogConfig
from coman_valve_ros.simulation.world import (DEFAULT_K, TORQUE_JOINTS, WORLD_HALF_SIZE, ResetRequest, WorldConfig,
                                              reset_options)

MS = 1_000_000      # [ns]


def _intake(timeout: float = 0.25) -> CommandIntake:
    return CommandIntake(CommandWatchdog(WatchdogConfig(command_timeout=timeout)))


def _trip(intake: CommandIntake, t: float, joints=('LShSag', 'RShSag')) -> None:
    intake.watchdog.command_accepted(0.0)
    assert intake.watchdog.check(t, publishers=1)
    intake.tripped(list(joints))


def test_a_command_answers_the_last_tick_unless_stamped_ahead_of_it():
    intake = _intake()
    assert intake.answer(5 * MS) == '' and intake.last_cmd_ns == -1      # no tick yet: nothing to answer
    intake.tick(10 * MS)
    assert intake.answer(10 * MS) == '' and intake.last_cmd_ns == 10 * MS
    assert intake.answer(8 * MS) == '' and intake.last_cmd_ns == 10 * MS    # an older answer keeps the newest
    warning = intake.answer(12 * MS)
    assert 'ahead of sim time' in warning and intake.last_cmd_ns == 10 * MS


def test_commands_planned_before_a_reset_are_refused():
    intake = _intake()
    intake.tick(100 * MS)
    intake.world_reset(100 * MS)
    refusal = intake.refusal(100 * MS, ['LShSag'], lambda: 1)
    assert refusal is not None and refusal.kind == 'reset' and 'world reset at 0.100 s' in refusal.text
    assert intake.refusal(101 * MS, ['LShSag'], lambda: 1) is None


def test_while_holding_only_a_fresh_command_naming_every_held_joint_resumes():
    intake = _intake()
    intake.tick(500 * MS)
    _trip(intake, 0.3)
    queried = []

    def publishers() -> int:
        queried.append(1)
        return 1
    stale = intake.refusal(300 * MS, ['LShSag', 'RShSag'], publishers)       # stamped at the trip
    assert stale is not None and stale.kind == 'stale' and 'not after the trip' in stale.text and queried
    gone = intake.refusal(400 * MS, ['LShSag', 'RShSag'], lambda: 0)
    assert gone is not None and 'publisher is gone' in gone.text
    ahead = intake.refusal(600 * MS, ['LShSag', 'RShSag'], lambda: 1)
    assert ahead is not None and 'ahead of sim time' in ahead.text
    partial = intake.refusal(400 * MS, ['LShSag'], lambda: 1)
    assert partial is not None and "held joints ['RShSag']" in partial.text
    assert intake.refusal(400 * MS, ['LShSag', 'RShSag', 'WaistYaw'], lambda: 1) is None


def test_no_publisher_query_while_not_holding():
    intake = _intake()
    intake.tick(10 * MS)

    def publishers() -> int:
        raise AssertionError('a graph query while not tripped')
    assert intake.refusal(10 * MS, [], publishers) is None


def test_soft_start_for_the_first_command_and_for_the_one_ending_a_hold():
    intake = _intake()
    assert intake.needs_held_pose                       # from the start: a restarted sim ramps too
    first = intake.accepted(0.1)
    assert first.after_reset and not first.resumed and first.ramp
    assert not intake.needs_held_pose
    assert not intake.accepted(0.2).ramp
    assert intake.watchdog.check(0.5, publishers=1)
    assert intake.needs_held_pose
    resumed = intake.accepted(0.6)
    assert resumed.resumed and not resumed.after_reset and resumed.ramp
    intake.world_reset(700 * MS)
    assert intake.needs_held_pose and intake.accepted(0.8).after_reset


def test_lockstep_gate():
    intake = _intake()
    ready = {'value': False}
    args = dict(controller_ready=lambda: ready['value'], command_publishers=lambda: 1)
    assert intake.lockstep_gate(0.0, 2.0, False, **args) is Gate.ADVANCE        # free start
    assert intake.lockstep_gate(0.0, 2.0, True, **args) is Gate.WAIT            # waits for its controller
    ready['value'] = True
    assert intake.lockstep_gate(0.0, 2.0, True, **args) is Gate.ADVANCE
    intake.tick(5 * MS)
    assert intake.lockstep_gate(0.1, 2.0, False, **args) is Gate.WAIT           # unanswered, controller there
    assert intake.lockstep_gate(2.5, 2.0, False, **args) is Gate.TIMED_OUT
    assert intake.lockstep_gate(0.1, 2.0, False, controller_ready=lambda: True,
                                command_publishers=lambda: 0) is Gate.ADVANCE    # alone: free-runs
    intake.answer(5 * MS)
    assert intake.lockstep_gate(0.1, 2.0, False, **args) is Gate.ADVANCE        # answered
    intake.tick(10 * MS)
    _trip(intake, 0.3)
    assert intake.lockstep_gate(0.1, 2.0, False, **args) is Gate.ADVANCE        # holding: free-runs


def test_publisher_poll_queries_at_most_every_period_but_always_while_zero():
    answers = iter([0, 0, 2, 5, 7])
    calls = []

    def query() -> int:
        calls.append(1)
        return next(answers)
    poll = PublisherPoll(query, period=0.05)
    assert [poll.count(0.0), poll.count(0.001), poll.count(0.002)] == [0, 0, 2]
    assert poll.count(0.03) == 2 and len(calls) == 3        # cached within the period
    assert poll.count(0.06) == 5 and len(calls) == 4


# ------------------------------------------------------------------------------------------ ResetWorld
DEFAULT_VALVE = ValveParams(radius=0.15, friction_torque=2.0)
DEFAULT_POSITION = (1.0, 0.0, 0.85)


def _reset(**fields) -> object:
    return reset_options(ResetRequest(**fields), DEFAULT_VALVE, DEFAULT_POSITION, 0.001)


def test_reset_defaults_and_overrides():
    opts = _reset()
    assert opts.valve is not None and opts.valve.position == DEFAULT_POSITION and opts.valve.radius == 0.15
    assert opts.valve.friction_torque == 0.0          # 0 is a value; < 0 keeps the default
    opts = _reset(valve_radius=0.2, friction_torque=-1.0, spring_stiffness=3.0, stand_height=0.9, seed=4)
    assert opts.valve.radius == 0.2 and opts.valve.friction_torque == 2.0 and opts.valve.spring_stiffness == 3.0
    assert opts.valve.position[2] == 0.9 and opts.seed == 4
    assert DEFAULT_VALVE.radius == 0.15 and DEFAULT_VALVE.position == (1.0, 0.0, 0.85)   # defaults untouched
    removed = _reset(remove_valve=True, robot_start=(1.0, 2.0, 0.5))
    assert removed.valve is None and removed.robot_start == (1.0, 2.0, 0.5)


@pytest.mark.parametrize('fields, words', [
    ({'robot_start': (math.nan, 0.0, 0.0)}, 'robot_start is not finite'),
    ({'robot_start': (WORLD_HALF_SIZE + 1, 0.0, 0.0)}, 'outside the +-50 m world: robot_start.x 51 m'),
    ({'valve_position': (0.0, -60.0, 0.9)}, 'valve_pose.position.y -60 m'),
    ({'valve_radius': math.nan, 'valve_orientation': (0.0, 0.0, math.inf, 1.0)},
     'not finite: valve_radius, valve_pose.orientation'),
    ({'valve_radius': -0.1, 'stand_height': -1.0}, 'negative: valve_radius -0.1, stand_height -1 m'),
])
def test_reset_refusals_name_the_fields(fields, words):
    with pytest.raises(ValueError) as info:
        _reset(**fields)
    assert words in str(info.value)


def test_reset_refuses_a_valve_that_cannot_be_simulated():
    with pytest.raises(ValveConfigError):
        _reset(valve_radius=0.5)
    assert _reset(remove_valve=True, valve_radius=math.nan).valve is None   # no valve: its fields do not matter


# ------------------------------------------------------------------------------------------ parameters
def test_the_spec_defaults_build_the_default_world():
    values = {s.name: s.default for s in PARAMETERS}
    valve, reset_default, position = default_valve(values)
    config = world_config(values, valve)
    default = WorldConfig()
    assert config.camera == CameraParams() and config.hand == HandParams() and config.walker == WalkerLimits()
    assert (config.k_max, config.d_max, config.k_default, config.d_default) == (
        default.k_max, default.d_max, default.k_default, default.d_default)
    assert config.posture == {j: default.posture.get(j, 0.0) for j in TORQUE_JOINTS}   # the world reads it so
    assert (config.physics_hz, config.gui, config.seed, config.robot_start) == (1000.0, False, 0, (0.0, 0.0, 0.0))
    np.testing.assert_allclose(valve.position, default.valve.position)
    np.testing.assert_allclose(valve.rotation, default.valve.rotation, atol=1e-12)
    assert reset_default is valve and position == (1.0, 0.0, 0.85)
    assert watchdog_config(values) == WatchdogConfig()


def test_values_reach_the_world_config():
    values = {s.name: s.default for s in PARAMETERS}
    values.update({'camera_width': 64, 'hand.time_constant': 0.3, 'walk.max_step_rotate': 0.5,
                   'impedance.k_default.ShSag': 210.0, 'valve.present': False, 'valve.radius': 0.2,
                   'valve.tube_radius': 0.02, 'watchdog.hold_damping': 6.0})
    valve, reset_default, _ = default_valve(values)
    config = world_config(values, valve)
    assert config.camera.width == 64 and config.hand.time_constant == 0.3 and config.walker.max_step_rotate == 0.5
    assert config.k_default['ShSag'] == 210.0 and DEFAULT_K['ShSag'] == 200.0
    assert valve is None and config.valve is None
    # without an initial valve the ResetWorld default takes the radius, not the tube radius (as before the spec)
    assert reset_default.radius == 0.2 and reset_default.tube_radius == ValveParams().tube_radius
    assert watchdog_config(values).hold_damping == 6.0
