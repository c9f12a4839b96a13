"""The mission runner's command line: ``coman-valve scenario`` / ``demo`` / ``montecarlo`` (argparse wiring)."""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

from coman_valve_ros.tools.mission.config import ScenarioConfig

#: help of every ScenarioConfig field as a CLI option (unit in brackets; argparse adds the default)
OPTION_HELP: dict[str, str] = {
    'valve_distance': 'valve centre from the robot start, horizontal [m]',
    'valve_bearing': 'direction of the valve seen from the start, left positive [deg]',
    'valve_height': 'valve centre above the ground [m] (0.6..1.0)',
    'valve_radius': 'rim radius [m] (0.08..0.25)',
    'valve_face_yaw': 'valve face turned away from the start direction [deg]',
    'friction': 'Coulomb friction torque of the valve joint [Nm]',
    'spring': 'torsional spring of the valve joint [Nm/rad]',
    'valve_material': 'paint of the rim and spokes: red, grey, black or yellow',
    'scene': 'open (valve on a post), wall (on a wall panel) or cluttered_wall (pipes, a gauge, boxes, a lever)',
    'clutter_seed': 'layout of the clutter and the light of the wall scenes [-]',
    'mask_source': "perception's candidate pixels: colour (red), depth (thin structures, any paint) or both",
    'start_x': 'robot base start x in the world [m]',
    'start_y': 'robot base start y in the world [m]',
    'start_yaw': 'robot base start heading in the world [deg]',
    'target_angle': 'total valve opening to reach [deg]',
    'rotate_step': 'valve rotation per Reach-Grasp-Rotate-Release-Disengage cycle [deg]; halved while no stance '
                   'allows it',
    'min_rotate_step': 'smallest rotation per cycle the halving goes down to [deg]',
    'grasp_retries': 'grasp attempts after one that ended back in "reached" [-]',
    'max_reapproaches': 'back-off-and-approach-anew rounds when every grasp of a cycle failed [-]',
    'reapproach_backoff': 'distance walked backwards before a re-approach [m]',
    'max_faults': 'safety faults acknowledged (switch start) and recovered from per mission [-]',
    'seed': 'random seed of the world (sensor noise) [-]; lockstep runs with one seed repeat',
    'gui': 'open the PyBullet window',
    'processes': 'every node as its own process (as ros2 run starts them) instead of composed in this one',
    'record': 'record the mission to bags/<run-name>/ (MCAP)',
    'record_all': 'record the camera streams at full rate too (about 2 MB per RGB-D pair at 640x480)',
    'camera_record_rate': 'rate of the camera streams in the default bag [Hz]',
    'camera_rate_manipulating': 'sim camera rate while manipulating [Hz]; 0 = unchanged',
    'run_name': 'bag folder name under --bags-dir; empty = run_<date>_<time>',
    'bags_dir': 'folder of the bags [path]',
    'clock_mode': 'lockstep (the sim waits for the controllers: the outcome does not depend on the machine\'s '
                  'speed) or paced (real time)',
    'real_time_factor': 'paced mode: sim seconds per wall second [-]; 0 = as fast as possible',
    'domain_id': 'ROS_DOMAIN_ID of the mission\'s nodes; -1 = $ROS_DOMAIN_ID if set, else a free one',
    'mission_timeout': 'whole mission bound [s wall]',
    'step_timeout': 'bound per primitive (reach, grasp, ...) [s wall]',
    'progress': 'show progress: a live line on a terminal, one line per phase change otherwise',
    'plots': 'write the plots (paper Figs. 7-9, valve angle) beside the bag',
    'after_death': 'after a node died, how long the others keep running so the bag shows the robot come to '
                   'rest [s sim]',
    'console': 'serve the web pilot console (console_node) during the mission; its URL is printed',
    'console_port': 'TCP port of the console [-]; 0 = a free one',
    'screenshots': 'save screenshots of the console at three phases (at the stance, in the first Rotate, at the '
                   'end) under the bag folder (needs Chromium; starts the console)',
}


def add_arguments(parser: argparse.ArgumentParser, demo: bool) -> None:
    """One option per :class:`ScenarioConfig` field (``--valve-distance`` ...), plus ``--summary``."""
    # The demo runs every node as its own process, as users start them with `ros2 run` (and it uses
    # both cores); `scenario` composes them in this process unless --processes.
    defaults = ScenarioConfig(processes=True, run_name='') if demo else ScenarioConfig()
    for name, value in asdict(defaults).items():
        flag = '--' + name.replace('_', '-')
        text = OPTION_HELP[name] + ' (default: %(default)s)'
        if isinstance(value, bool):
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=value, help=OPTION_HELP[name])
        else:
            parser.add_argument(flag, type=type(value), default=value, help=text)
    parser.add_argument('--summary', type=str, default='', help='also write the summary JSON here [path] '
                        '(default: none)')
    parser.set_defaults(func=run_scenario)


def add_montecarlo_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``coman-valve montecarlo``."""
    parser.add_argument('--trials', type=int, default=20, help='randomised missions to run [-] (default: %(default)s)')
    parser.add_argument('--seed', type=int, default=7, help='seed of the randomisation [-] (default: %(default)s)')
    parser.add_argument('--target-angle', type=float, default=90.0,
                        help='valve opening per trial [deg] (default: %(default)s)')
    parser.add_argument('--processes', action='store_true',
                        help='every node as its own process (default: composed in this one)')
    parser.add_argument('--record', action=argparse.BooleanOptionalAction, default=False,
                        help='record each trial to bags/montecarlo_<seed>_<k>/')
    parser.add_argument('--output', type=str, default='', help='write the JSON here too [path] (default: none)')
    parser.set_defaults(func=run_montecarlo)


def run_scenario(args: argparse.Namespace) -> int:
    """One mission from the options; prints the summary; 1 when it failed."""
    from coman_valve_ros.tools.mission.runner import run_mission

    config = ScenarioConfig(**{k: getattr(args, k) for k in asdict(ScenarioConfig())})
    result = run_mission(config)
    summary = json.dumps(asdict(result), indent=2, default=float)
    print(summary)
    if args.summary:
        Path(args.summary).write_text(summary)
    if not result.success:
        print(f'MISSION FAILED: {result.failure_reason or "valve not turned far enough"}', file=sys.stderr)
        return 1
    return 0


def run_montecarlo(args: argparse.Namespace) -> int:
    """``coman-valve montecarlo``: :func:`~coman_valve_ros.tools.mission.montecarlo.run_montecarlo`."""
    from coman_valve_ros.tools.mission import montecarlo

    return montecarlo.run_montecarlo(args.trials, args.seed, args.target_angle, args.processes, args.record,
                                     args.output)

