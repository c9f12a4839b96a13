"""``coman-valve``: the command line for people.

    coman-valve demo                        the default mission, recorded, plotted, summarised (make demo)
    coman-valve scenario [options]          one mission with chosen valve / friction / start pose / seed
    coman-valve montecarlo --trials N       randomised missions, JSON statistics
    coman-valve pilot status                latched manipulation / walking state and the last valve estimate
    coman-valve pilot switch start|stop     the manipulation module's switch port
    coman-valve pilot command reach|grasp|rotate|release|disengage [--angle-deg A]
    coman-valve pilot walk --forward F --lateral L --rotate-deg R   (flatWalk; all zero = stop)
    coman-valve pilot approach [--angle-deg A]   walk to a stance from which the valve can be turned
    coman-valve pilot shell                 interactive prompt with the same commands

The pilot commands talk to nodes started by hand (``ros2 run coman_valve_ros <node>`` or the executables on
the venv PATH) over their public topics; the README shows the same with ``ros2 topic pub``.
Exit status: 0 on success, 1 when a command was rejected or unanswered, 2 on usage errors.
"""
from __future__ import annotations

import argparse
import cmd
import math
import shlex
import sys
from collections.abc import Callable
from typing import Any

from coman_valve_ros import names
from coman_valve_ros.interfaces import ManipulationCommandWord
from coman_valve_ros.manipulation.state_machine import COMPLETIONS, TRANSITIONS

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
#: status waits at most this long for the latched states [s] (they arrive once discovery matched)
STATUS_TIMEOUT = 5.0
#: the stable state each primitive ends in when it finished (``command --wait``)
PRIMITIVE_ENDS_IN = {command: COMPLETIONS[motion] for (_, command), motion in TRANSITIONS.items()}


def _add_pilot_commands(sub: argparse._SubParsersAction) -> None:
    """The pilot's subcommands; each names the function that runs it (``pilot_action``)."""
    sub.add_parser('status', help='show the latched states and the last valve estimate').set_defaults(
        pilot_action=pilot_status)
    p = sub.add_parser('switch', help='start / stop the manipulation module')
    p.add_argument('word', choices=list(names.MANIPULATION_SWITCH_WORDS),
                   help='start (also acknowledges a fault) or stop (hold)')
    p.set_defaults(pilot_action=pilot_switch)
    p = sub.add_parser('command', help='send a manipulation primitive')
    p.add_argument('primitive', choices=[word.value for word in ManipulationCommandWord],
                   help='the paper\'s primitive')
    p.add_argument('--angle-deg', type=float, default=0.0,
                   help='rotation for reach / rotate [deg], right-handed about the valve axis (default: 0 = keep '
                        'the current)')
    p.add_argument('--wait', action='store_true', help='wait until the motion has finished (at most 600 s)')
    p.set_defaults(pilot_action=pilot_command)
    p = sub.add_parser('walk', help='flatWalk: forward / lateral [m], rotate [deg]; all zero = stop')
    p.add_argument('--forward', type=float, default=0.0, help='forward [m], base frame (default: %(default)s)')
    p.add_argument('--lateral', type=float, default=0.0, help='lateral [m], left positive (default: %(default)s)')
    p.add_argument('--rotate-deg', type=float, default=0.0,
                   help='rotation [deg], counter-clockwise positive (default: %(default)s)')
    p.add_argument('--no-wait', action='store_true', help='do not wait for the walk to finish (default: wait up '
                   'to 600 s)')
    p.set_defaults(pilot_action=pilot_walk)
    p = sub.add_parser('approach', help='plan a stance, walk there, refine (ApproachValve action)')
    p.add_argument('--angle-deg', type=float, default=90.0,
                   help='valve rotation the stance must allow [deg] (default: %(default)s)')
    p.set_defaults(pilot_action=pilot_approach)
    sub.add_parser('shell', help='interactive prompt').set_defaults(pilot_action=pilot_shell)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='coman-valve', description=__doc__.split('\n\n')[0])
    sub = parser.add_subparsers(dest='tool', required=True)
    pilot = sub.add_parser('pilot', help='commands for a person driving nodes started by hand')
    pilot.add_argument('--timeout', type=float, default=30.0,
                       help='how long to wait for an answer [s]: a state, the node (at most 10 s), a command\'s '
                            'answer (a Reach plans for up to a few seconds first) (default: %(default)s)')
    pilot.set_defaults(func=run_pilot)
    _add_pilot_commands(pilot.add_subparsers(dest='action', required=True))
    from coman_valve_ros.tools.mission import cli as mission_cli   # (its heavy imports only when a mission runs)

    mission_cli.add_arguments(sub.add_parser('scenario', help='run one mission'), demo=False)
    mission_cli.add_arguments(sub.add_parser('demo', help='the default mission (what make demo runs)'), demo=True)
    mission_cli.add_montecarlo_arguments(sub.add_parser('montecarlo', help='randomised missions, JSON statistics'))
    return parser


def run_pilot_action(pilot: Any, args: argparse.Namespace, out: Callable[[str], Any] = print) -> int:
    """Execute one pilot action (``args`` parsed by :func:`build_parser` or the shell); returns an exit status."""
    timeout = getattr(args, 'timeout', 30.0)
    if not (math.isfinite(timeout) and timeout >= 0.0):       # (a NaN timeout waited for ever)
        out(f'--timeout must be finite and >= 0, got {timeout}')
        return EXIT_USAGE
    return args.pilot_action(pilot, args, out)


def pilot_status(pilot: Any, args: argparse.Namespace, out: Callable[[str], Any]) -> int:
    """The latched states and the last valve estimate; fails when neither module's state arrived."""
    from coman_valve_ros.tools.pilot import format_manipulation_state, format_valve, format_walking_state

    node = pilot.node
    # every state asked for, each given the whole timeout (a latched one arrives once discovery matched)
    pilot.spin_until(lambda: None not in (node.manipulation_state, node.walking_state, node.valve),
                     min(args.timeout, STATUS_TIMEOUT))
    out(format_manipulation_state(node.manipulation_state))
    out(format_walking_state(node.walking_state))
    out(format_valve(node.valve))
    if node.impedance is not None:
        out(f'impedance: phase={node.impedance.phase} k_x_d={node.impedance.k_x_d:.1f} N/m '
            f'e_x={node.impedance.e_x * 1000:.1f} mm')
    # unanswered = neither module's latched state arrived (a missing valve estimate alone is no failure)
    return EXIT_OK if node.manipulation_state is not None or node.walking_state is not None else EXIT_FAILED


def pilot_switch(pilot: Any, args: argparse.Namespace, out: Callable[[str], Any]) -> int:
    outcome = pilot.switch(args.word, args.timeout)
    out(outcome.describe())
    return EXIT_OK if outcome.accepted else EXIT_FAILED


def pilot_command(pilot: Any, args: argparse.Namespace, out: Callable[[str], Any]) -> int:
    """A manipulation primitive; with ``--wait`` until the module is in the state the primitive ends in."""
    from coman_valve_ros.tools.pilot import TaskResult, format_manipulation_state, manipulation_result

    if not math.isfinite(args.angle_deg):
        out('rotate angle must be finite')
        return EXIT_USAGE
    outcome = pilot.command(args.primitive, math.radians(args.angle_deg), args.timeout)
    out(outcome.describe())
    if not outcome.accepted:
        return EXIT_FAILED
    if args.wait:
        done = PRIMITIVE_ENDS_IN[args.primitive]
        state = pilot.wait_for_state({done}, 600.0)
        out(format_manipulation_state(state))
        return EXIT_OK if manipulation_result(state, {done}) is TaskResult.SUCCEEDED else EXIT_FAILED
    return EXIT_OK


def pilot_walk(pilot: Any, args: argparse.Namespace, out: Callable[[str], Any]) -> int:
    """A flatWalk command; unless ``--no-wait`` until walking_node answers it (done or stopped: success)."""
    from coman_valve_ros.tools.pilot import TaskResult, format_walking_state, walk_result

    values = (args.forward, args.lateral, args.rotate_deg)
    if not all(math.isfinite(v) for v in values):
        out(f'walk command must be finite, got {values}')
        return EXIT_USAGE
    if args.no_wait:
        pilot.node.send_walk(args.forward, args.lateral, math.radians(args.rotate_deg))
        return EXIT_OK
    state = pilot.walk(args.forward, args.lateral, math.radians(args.rotate_deg), timeout_sec=600.0)
    out(format_walking_state(state))
    answer = walk_result(state, stop_command=not any(values))
    return EXIT_OK if answer in (TaskResult.SUCCEEDED, TaskResult.STOPPED) else EXIT_FAILED


def pilot_approach(pilot: Any, args: argparse.Namespace, out: Callable[[str], Any]) -> int:
    """The ApproachValve action, its feedback printed as it comes."""
    if not math.isfinite(args.angle_deg):
        out(f'approach angle must be finite, got {args.angle_deg}')
        return EXIT_USAGE
    result = pilot.approach_valve(math.radians(args.angle_deg), timeout_sec=300.0,
                                  feedback=lambda fb: out(f'  {fb.feedback.phase}: '
                                                          f'{fb.feedback.distance_to_stance:.3f} m to go'))
    if result is None:
        out('approach_valve: no answer from walking_node')
        return EXIT_FAILED
    out(f'approach_valve: {"succeeded" if result.success else "FAILED"}: {result.message} '
        f'(steps {result.steps_taken}, position error {result.stance_error_position * 1000:.1f} mm, '
        f'heading error {math.degrees(result.stance_error_heading):.2f} deg)')
    return EXIT_OK if result.success else EXIT_FAILED


def pilot_shell(pilot: Any, args: argparse.Namespace, _out: Callable[[str], Any]) -> int:
    PilotShell(pilot, args.timeout).cmdloop()
    return EXIT_OK


class PilotShell(cmd.Cmd):
    """Interactive pilot: the same commands as ``coman-valve pilot``, without the prefix."""

    intro = ('coman-valve pilot shell. Commands: status, switch start|stop, command <primitive> [--angle-deg A] '
             '[--wait], walk --forward F --lateral L --rotate-deg R, approach [--angle-deg A], quit.')
    prompt = 'pilot> '

    def __init__(self, pilot: Any, timeout: float) -> None:
        super().__init__()
        self.pilot = pilot
        self.timeout = timeout
        self.parser = argparse.ArgumentParser(prog='', add_help=False, exit_on_error=False)
        _add_pilot_commands(self.parser.add_subparsers(dest='action', required=True))

    def default(self, line: str) -> bool:
        if line.strip() in ('quit', 'exit', 'EOF'):
            return True
        try:
            args = self.parser.parse_args(shlex.split(line))
        except (argparse.ArgumentError, SystemExit, ValueError) as exc:
            print(f'not understood: {line!r} ({exc})')
            return False
        if args.action == 'shell':
            return False
        args.timeout = self.timeout
        try:
            run_pilot_action(self.pilot, args)
        except ValueError as exc:
            print(f'error: {exc}')
        return False

    def emptyline(self) -> bool:
        return False

    def do_EOF(self, _line: str) -> bool:   # (cmd's naming)
        return True


def run_pilot(args: argparse.Namespace) -> int:
    """``coman-valve pilot ...``: a pilot node on its own executor, one action."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from coman_valve_ros.tools.pilot import Pilot, PilotNode

    rclpy.init(args=['coman-valve', *args.ros_argv])
    node = PilotNode(parameter_overrides=[])
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        return run_pilot_action(Pilot(node, executor), args)
    except ValueError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return EXIT_USAGE
    except (KeyboardInterrupt, ExternalShutdownException):
        return EXIT_FAILED
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()


def main(argv: list[str] | None = None) -> int:
    from rclpy.utilities import remove_ros_args

    argv = sys.argv[1:] if argv is None else argv
    args = build_parser().parse_args(remove_ros_args(['coman-valve', *argv])[1:])
    args.ros_argv = argv        # rclpy.init takes the --ros-args section from the whole command line
    return args.func(args)


if __name__ == '__main__':
    sys.exit(main())
