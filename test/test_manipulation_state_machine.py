"""Unit tests of the valveTurnModule transition table (pure, no ROS)."""
from __future__ import annotations

import math

import pytest

from coman_valve_ros.manipulation.state_machine import (
    COMPLETIONS, CONTACT_STATES, TRANSITIONS, Command, State, StateMachineError, ValveTurnStateMachine,
    allowed_commands)


def started(valve: bool = True) -> ValveTurnStateMachine:
    sm = ValveTurnStateMachine()
    assert sm.switch('start').accepted
    if valve:
        assert sm.set_valve_data(True).accepted
    return sm


def run(sm: ValveTurnStateMachine, cmd: str, angle: float = 0.0) -> None:
    d = sm.command(cmd, angle)
    assert d.accepted, d.reason
    assert d.motion is not None and sm.in_motion
    sm.motion_done(d.motion)


def test_starts_disabled_and_rejects_commands_until_start() -> None:
    sm = ValveTurnStateMachine()
    assert sm.state == State.DISABLED and not sm.enabled
    d = sm.command('reach')
    assert not d.accepted and 'start' in d.reason
    assert sm.switch('start').accepted
    assert sm.state == State.IDLE and sm.enabled
    d = sm.switch('start')
    assert not d.accepted and 'already' in d.reason


def test_full_cycle_and_repeat_turns_further() -> None:
    sm = started()
    seq = [('reach', State.REACHED), ('grasp', State.GRASPED), ('rotate', State.ROTATED),
           ('release', State.RELEASED), ('disengage', State.DISENGAGED)]
    for cmd, done in seq:
        d = sm.command(cmd)
        assert d.accepted, d.reason
        assert d.motion == sm.state and sm.state.value == cmd.rstrip('e') + 'ing' or sm.state.value.endswith('ing')
        sm.motion_done(sm.state)
        assert sm.state == done
    assert sm.cycles == 1
    assert sm.angle_turned == pytest.approx(math.pi / 2)
    # Fig. 6: the cycle repeats from disengaged; two rotates in one grasp add up.
    run(sm, 'reach')
    run(sm, 'grasp')
    run(sm, 'rotate', 0.3)
    run(sm, 'rotate')
    assert sm.state == State.ROTATED
    assert sm.angle_turned == pytest.approx(math.pi / 2 + 0.6)
    run(sm, 'release')
    run(sm, 'disengage')
    assert sm.cycles == 2


def test_every_table_entry_and_every_rejection_has_a_reason() -> None:
    for state in State:
        for cmd in Command:
            sm = started()
            sm.state = state  # white-box: probe each cell of the table
            sm.enabled = state not in (State.DISABLED, State.FAULT)
            d = sm.command(cmd.value)
            if (state, cmd) in TRANSITIONS:
                assert d.accepted and d.motion == TRANSITIONS[(state, cmd)]
            else:
                assert not d.accepted
                assert d.reason, (state, cmd)
                assert sm.state == state


def test_wrong_state_reason_names_allowed_commands() -> None:
    sm = started()
    d = sm.command('rotate')
    assert not d.accepted
    assert "not allowed in state 'idle'" in d.reason and 'grasp the valve first' in d.reason
    assert 'reach' in d.reason
    assert allowed_commands(State.GRASPED) == (Command.ROTATE, Command.RELEASE)


def test_busy_while_motion_runs() -> None:
    sm = started()
    assert sm.command('reach').accepted
    d = sm.command('grasp')
    assert not d.accepted and 'busy' in d.reason and sm.state == State.REACHING


def test_unknown_command_and_switch_word_and_bad_angle() -> None:
    sm = started()
    assert 'unknown command' in sm.command('dance').reason
    assert 'unknown switch word' in sm.switch('go').reason
    run(sm, 'reach')
    run(sm, 'grasp')
    assert 'finite' in sm.command('rotate', math.nan).reason
    assert 'exceeds' in sm.command('rotate', 10.0).reason
    assert sm.state == State.GRASPED


def test_reach_needs_valve_data() -> None:
    sm = started(valve=False)
    d = sm.command('reach')
    assert not d.accepted and 'valve data' in d.reason
    assert not sm.set_valve_data(False).accepted
    assert sm.set_valve_data(True).accepted
    assert sm.command('reach').accepted


def test_rotate_angle_redefined_and_kept() -> None:
    sm = started()
    run(sm, 'reach', -0.5)
    assert sm.rotate_angle == -0.5
    run(sm, 'grasp')
    run(sm, 'rotate')
    assert sm.angle_turned == pytest.approx(-0.5)
    run(sm, 'rotate', 1.0)
    assert sm.angle_turned == pytest.approx(0.5) and sm.rotate_angle == 1.0


def test_a_lowered_max_rotate_angle_bounds_the_angle_defined_before() -> None:
    sm = started()
    run(sm, 'reach', 1.5)
    run(sm, 'grasp')
    sm.max_rotate_angle = 1.0                     # lowered at run time, below the angle defined before
    d = sm.command('rotate')                      # angle 0 = that angle
    assert not d.accepted and 'exceeds the limit' in d.reason and sm.state == State.GRASPED
    run(sm, 'rotate', 0.8)                        # an explicit angle within the bound is fine
    assert sm.rotate_angle == 0.8


@pytest.mark.parametrize('interrupt', ['stop', 'fault', 'failure'])
def test_valve_data_ignored_after_an_interrupted_grasp_until_the_next_motion(interrupt: str) -> None:
    """A Grasp stopped, faulted or failed resumes in 'reached' (not a contact state) although the fingers may
    be closed on the rim: valve data stays ignored until the next motion completes."""
    sm = started()
    run(sm, 'reach')
    assert sm.command('grasp').accepted
    if interrupt == 'stop':
        sm.switch('stop')
        sm.switch('start')
    elif interrupt == 'fault':
        sm.fault('wrist force')
        sm.switch('start')
    else:
        sm.motion_failed(State.GRASPING, 'unreachable')
    assert sm.state == State.REACHED
    d = sm.set_valve_data(True)
    assert not d.accepted and 'interrupted' in d.reason
    run(sm, 'release')                            # the hands open in place
    assert sm.state == State.RELEASED
    assert sm.set_valve_data(True).accepted


@pytest.mark.parametrize('origin', ['reached', 'released'])
def test_after_an_interrupted_grasp_the_arms_move_away_only_once_the_hands_opened(origin: str) -> None:
    """Reach or Disengage with the fingers perhaps closed on the rim would drag the valve: refused, with what to
    do instead; release (open in place) is allowed from the resumed state, and afterwards disengage is."""
    sm = started()
    run(sm, 'reach')
    if origin == 'released':
        run(sm, 'grasp')
        run(sm, 'release')
    assert sm.command('grasp').accepted
    sm.switch('stop')
    sm.switch('start')
    assert sm.state == State(origin)
    for cmd in ('reach', 'disengage'):
        d = sm.command(cmd)
        assert not d.accepted and 'closed on the rim' in d.reason and "'release'" in d.reason, cmd
        assert sm.state == State(origin) and not sm.in_motion
    d = sm.command('rotate')                      # the reason lists what is allowed now, the rule applied
    assert not d.accepted and d.reason.endswith('(allowed here: grasp, release)'), d.reason
    assert sm.allowed_now() == (Command.GRASP, Command.RELEASE)
    d = sm.command('release')
    assert d.accepted and d.motion == State.RELEASING
    sm.motion_done(State.RELEASING)
    assert sm.state == State.RELEASED
    run(sm, 'disengage')
    assert sm.state == State.DISENGAGED


def test_a_grasp_refused_at_planning_leaves_no_interrupted_grasp_behind() -> None:
    """Nothing moved (motion_failed with moved=False): reach, disengage and valve data stay allowed."""
    sm = started()
    run(sm, 'reach')
    assert sm.command('grasp').accepted
    sm.motion_failed(State.GRASPING, 'grasp could not be planned', moved=False)
    assert sm.state == State.REACHED and sm.allowed_now() == allowed_commands(State.REACHED)
    assert sm.set_valve_data(True).accepted
    run(sm, 'disengage')


def test_grasp_may_be_redone_after_an_interrupted_grasp() -> None:
    sm = started()
    run(sm, 'reach')
    assert sm.command('grasp').accepted
    sm.motion_failed(State.GRASPING, 'not holding')
    run(sm, 'grasp')
    assert sm.state == State.GRASPED
    d = sm.command('reach')                       # the rule ends with the completed motion; the table decides
    assert not d.accepted and 'not allowed' in d.reason


def test_valve_data_ignored_in_contact() -> None:
    sm = started()
    run(sm, 'reach')
    assert sm.set_valve_data(True).accepted
    assert sm.command('grasp').accepted
    for _ in range(2):
        d = sm.set_valve_data(True)
        assert not d.accepted and 'contact' in d.reason
        sm.motion_done(sm.state)
        if sm.state == State.GRASPED:
            assert sm.command('rotate').accepted
    assert sm.state == State.ROTATED
    assert not sm.set_valve_data(True).accepted
    # a stop in contact keeps rejecting valve data
    sm.switch('stop')
    assert not sm.set_valve_data(True).accepted
    assert {State.GRASPING, State.ROTATING} <= CONTACT_STATES


def test_stop_during_rotate_halts_and_resume_keeps_progress() -> None:
    sm = started()
    run(sm, 'reach')
    run(sm, 'grasp')
    assert sm.command('rotate', 1.0).accepted
    sm.set_rotate_progress(0.4)
    d = sm.switch('stop')
    assert d.accepted and d.halt and sm.state == State.DISABLED and not sm.enabled
    assert sm.angle_turned == pytest.approx(0.4)
    assert not sm.command('release').accepted
    assert sm.switch('start').accepted
    assert sm.state == State.ROTATED  # still grasping, partly turned
    run(sm, 'release')
    assert sm.state == State.RELEASED


def test_stop_during_reach_resumes_in_origin() -> None:
    sm = started()
    assert sm.command('reach').accepted
    sm.switch('stop')
    sm.switch('start')
    assert sm.state == State.IDLE
    run(sm, 'reach')
    run(sm, 'grasp')
    run(sm, 'release')
    assert sm.command('disengage').accepted
    sm.switch('stop')
    sm.switch('start')
    assert sm.state == State.RELEASED


def test_fault_halts_keeps_first_reason_and_start_acknowledges() -> None:
    sm = started()
    run(sm, 'reach')
    run(sm, 'grasp')
    assert sm.command('rotate').accepted
    d = sm.fault('wrist force 41 N > 30 N along left hand y')
    assert d.accepted and d.halt and sm.state == State.FAULT
    d2 = sm.fault('effort')
    assert not d2.accepted and sm.fault_reason.startswith('wrist force')
    d3 = sm.command('release')
    assert not d3.accepted and 'fault' in d3.reason and 'wrist force' in d3.reason
    assert sm.switch('stop').accepted and sm.state == State.DISABLED
    assert sm.switch('start').accepted
    assert sm.state == State.GRASPED and sm.fault_reason == ''


def test_completion_of_a_motion_not_running_is_an_error() -> None:
    sm = started()
    with pytest.raises(StateMachineError):
        sm.motion_done(State.REACHING)
    assert set(COMPLETIONS) == {State.REACHING, State.GRASPING, State.ROTATING, State.RELEASING,
                                State.DISENGAGING}


def test_bad_constructor_arguments() -> None:
    with pytest.raises(ValueError):
        ValveTurnStateMachine(default_rotate_angle=0.0)
    with pytest.raises(ValueError):
        ValveTurnStateMachine(default_rotate_angle=2.0, max_rotate_angle=1.0)


def test_motion_failure_returns_to_origin_with_reason() -> None:
    sm = started()
    run(sm, 'reach')
    assert sm.command('grasp').accepted
    d = sm.motion_failed(State.GRASPING, 'grasp pose unreachable')
    assert not d.accepted and d.halt and d.reason == 'grasp pose unreachable'
    assert sm.state == State.REACHED and sm.enabled
    with pytest.raises(StateMachineError):
        sm.motion_failed(State.GRASPING, 'x')
