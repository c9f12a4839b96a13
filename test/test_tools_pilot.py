"""The pilot CLI against a real manipulation_node: answers, rejections with reasons, and the printed text."""
from __future__ import annotations

import argparse

from coman_valve_ros.nodes.manipulation_node import ManipulationNode
from coman_valve_ros.tools.cli import EXIT_FAILED, EXIT_OK, build_parser, run_pilot_action
from coman_valve_ros.tools.pilot import Pilot, PilotNode


def pilot_args(*argv: str, timeout: float) -> argparse.Namespace:
    """``coman-valve pilot --timeout T <argv>`` as the command line parses it."""
    return build_parser().parse_args(['pilot', '--timeout', str(timeout), *argv])


def make_pilot(ros) -> Pilot:
    ros.add(ManipulationNode(context=ros.context))
    node = ros.add(PilotNode('test_pilot', context=ros.context))
    return Pilot(node, ros.executor)


def test_commands_get_answers_and_rejections_say_why(ros):
    pilot = make_pilot(ros)
    outcome = pilot.command('grasp', timeout_sec=10.0)
    assert outcome.accepted is False and outcome.state == 'disabled'
    assert outcome.reason and 'REJECTED' in outcome.describe()
    outcome = pilot.switch('start', timeout_sec=10.0)
    assert outcome.accepted is True and outcome.state == 'idle'
    outcome = pilot.command('rotate', 0.5, timeout_sec=10.0)
    assert outcome.accepted is False and outcome.reason   # idle: nothing grasped


def test_cli_actions_print_and_return_status(ros):
    pilot = make_pilot(ros)
    lines: list[str] = []
    status = run_pilot_action(pilot, pilot_args('command', 'release', '--angle-deg', '0', timeout=10.0),
                              out=lines.append)
    assert status == EXIT_FAILED and 'REJECTED' in lines[-1]
    status = run_pilot_action(pilot, pilot_args('status', timeout=5.0), out=lines.append)
    assert status == EXIT_OK
    assert any(line.startswith('manipulation: state=disabled') for line in lines)
    assert any(line.startswith('valve: no estimate received') for line in lines)


def test_status_with_nobody_answering_fails_and_bad_numbers_are_usage_errors(ros):
    from coman_valve_ros.tools.cli import EXIT_USAGE
    node = ros.add(PilotNode('lonely_pilot', context=ros.context))
    pilot = Pilot(node, ros.executor)
    lines: list[str] = []
    assert run_pilot_action(pilot, pilot_args('status', timeout=0.3), out=lines.append) == EXIT_FAILED
    assert any('manipulation' in line for line in lines)
    for args in (pilot_args('status', timeout=float('nan')),
                 pilot_args('approach', '--angle-deg', 'nan', timeout=1.0)):
        lines.clear()
        assert run_pilot_action(pilot, args, out=lines.append) == EXIT_USAGE
        assert 'must be finite' in lines[-1]


def test_bad_input_is_refused_before_sending(ros):
    pilot = make_pilot(ros)
    for bad in (lambda: pilot.node.send_command('spin'), lambda: pilot.node.send_switch('go'),
                lambda: pilot.node.send_walk(float('nan'), 0.0, 0.0)):
        try:
            bad()
        except ValueError as exc:
            assert str(exc)
        else:
            raise AssertionError('bad input was sent')


def test_walk_waits_for_walking_node_and_a_late_latched_idle_is_no_answer(ros):
    """No walking_node: no answer (None), not the 'idle' a late latched state would look like. With one whose
    state arrives only after the command was sent, the command is sent once it listens and answered 'done'."""
    from coman_valve_msgs.msg import FlatWalkCommand, WalkingState
    from coman_valve_ros import names
    from coman_valve_ros.nodes.qos import LATCHED

    pilot = Pilot(ros.add(PilotNode('walk_pilot', context=ros.context)), ros.executor)
    assert pilot.walk(0.1, 0.0, 0.0, timeout_sec=1.0) is None
    fake = ros.make_node('walking_node')      # the name the pilot waits for
    state_pub = fake.create_publisher(WalkingState, names.WALK_STATE, LATCHED)
    state_pub.publish(WalkingState(state='idle'))          # latched: the pilot gets it when it matches

    def on_command(msg: FlatWalkCommand) -> None:
        state_pub.publish(WalkingState(state='walking'))
        state_pub.publish(WalkingState(state='done'))

    fake.create_subscription(FlatWalkCommand, names.WALK_COMMAND, on_command, 10)
    answer = pilot.walk(0.1, 0.0, 0.0, timeout_sec=10.0)
    assert answer is not None and answer.state == 'done'


def _fake_manipulation_node(ros, name: str = 'manipulation_node'):
    """A node of that name with an old latched state ('reach' rejected) that, on a command, first republishes
    that old state (as a valve update or a progress tick would) and then answers, echoing the command_id."""
    from std_msgs.msg import String

    from coman_valve_msgs.msg import ManipulationCommand, ManipulationState
    from coman_valve_ros import names
    from coman_valve_ros.nodes.qos import LATCHED

    fake = ros.make_node(name)
    pub = fake.create_publisher(ManipulationState, names.MANIPULATION_STATE, LATCHED)
    old = ManipulationState(state='idle', last_command='reach', last_command_accepted=False,
                            reason='|rotation angle| 57295779513.1 deg exceeds the limit', commands_received=1)
    pub.publish(old)
    received = []

    def on_command(msg: ManipulationCommand) -> None:
        received.append(msg)
        pub.publish(old)
        pub.publish(ManipulationState(state='reaching', last_command=msg.command, last_command_accepted=True,
                                      last_command_id=msg.command_id, commands_received=1 + len(received)))

    fake.create_subscription(ManipulationCommand, names.MANIPULATION_COMMAND, on_command, 10)
    fake.create_subscription(String, names.MANIPULATION_SWITCH, lambda _m: None, 10)
    return received


def test_the_answer_is_the_one_to_the_command_sent_not_an_earlier_latched_one(ros):
    received = _fake_manipulation_node(ros)
    pilot = Pilot(ros.add(PilotNode('answer_pilot', context=ros.context)), ros.executor)
    outcome = pilot.command('reach', 1.0, timeout_sec=10.0)
    assert received and outcome.accepted is True and outcome.state == 'reaching', outcome
    outcome = pilot.command('reach', 1.0, timeout_sec=10.0)       # the ids differ: again its own answer
    assert len(received) == 2 and received[0].command_id != received[1].command_id != 0
    assert outcome.accepted is True, outcome


def test_a_recorder_listening_is_not_manipulation_node_being_there(ros):
    """Another subscriber of the command topic (a recorder, ros2 topic echo) does not count: the command is not
    sent into the void, and the answer says which node is missing."""
    received = _fake_manipulation_node(ros, name='recorder_node')
    pilot = Pilot(ros.add(PilotNode('early_pilot', context=ros.context)), ros.executor)
    outcome = pilot.command('reach', 1.0, timeout_sec=1.0)
    assert outcome.accepted is None and 'manipulation_node is not there' in outcome.reason, outcome
    assert not received


def test_every_cli_option_has_help_with_unit_or_default():
    def parsers(p: argparse.ArgumentParser):
        yield p
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub in action.choices.values():
                    yield from parsers(sub)

    missing = [f'{p.prog} {"/".join(a.option_strings) or a.dest}' for p in parsers(build_parser())
               for a in p._actions if not isinstance(a, (argparse._HelpAction, argparse._SubParsersAction))
               and not a.help]
    assert not missing, missing
