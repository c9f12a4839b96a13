"""One mission end to end: :class:`MissionRig` (the DDS context, the nodes, the pilot and the observer, and their
teardown) around a :class:`~coman_valve_ros.tools.mission.mission.Mission`; the bag, the plots and summary.json."""
from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from coman_valve_ros.tools.mission.config import ANGLE_TOLERANCE_DEG, MissionFailed, MissionResult, ScenarioConfig
from coman_valve_ros.tools.mission.launcher import (BACKGROUND_NICENESS, CONSOLE_NODE, RECORDER_NODE, ROBOT_NODES,
                                                    ComposedNodes, NodeProcesses, free_tcp_port, mission_domain,
                                                    nice_this_thread, node_parameters)
from coman_valve_ros.tools.mission.mission import Mission
from coman_valve_ros.tools.mission.observer import Observer


class MissionRig:
    """The nodes of one mission and the runner's own pilot node, from ``__enter__`` to ``__exit__``.

    Entering makes the rclpy context on ``result.domain_id``, the launcher (composed or ``--processes``), the
    pilot and the observer; :meth:`start_nodes` starts the recorder and the robot. Leaving fills the result's
    measured fields, stops the recorder first (it finalizes the bag while the robot still runs), then every node.
    """

    def __init__(self, config: ScenarioConfig, run_dir: Path, result: MissionResult, wall_start: float) -> None:
        self.config = config
        self.run_dir = run_dir
        self.result = result
        self.wall_start = wall_start        # [s monotonic] the mission's start, for mission_timeout
        self.recorder_started = False
        self._pilot_niceness: int | None = None
        self.executor: Any = None
        self.screenshots: Any = None        # --screenshots: the ConsoleScreenshots browser

    def __enter__(self) -> MissionRig:
        import rclpy

        from coman_valve_ros.tools.pilot import Pilot, PilotNode

        config = self.config
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, domain_id=self.result.domain_id)
        self.runner = (NodeProcesses(self.run_dir.parent / f'{self.run_dir.name}_logs') if config.processes
                       else ComposedNodes(self.context))
        self.pilot_node = PilotNode('scenario_pilot', context=self.context,
                                    parameter_overrides=[rclpy.parameter.Parameter('use_sim_time', value=True)])
        self.observer = Observer(self.pilot_node)
        if config.processes:
            from rclpy.experimental import EventsExecutor

            self.executor = EventsExecutor(context=self.context)
            self.executor.add_node(self.pilot_node)
        else:
            self.runner.add('scenario_pilot', self.pilot_node)
        # Every bounded wait watches the nodes, not only those that report progress: a walking_node killed
        # mid-approach sends no more feedback, and the approach's own timeout is step_timeout * 2 + 10 s.
        self.pilot = Pilot(self.pilot_node, self.executor, watch=self.check_alive)
        return self

    def start_nodes(self) -> None:
        """The recorder first (when recording), then the robot's nodes in :data:`ROBOT_NODES` order."""
        config = self.config
        if config.record:
            self.run_dir.parent.mkdir(parents=True, exist_ok=True)
            self.runner.start(*RECORDER_NODE, node_parameters(RECORDER_NODE[0], config, self.run_dir))
            self.recorder_started = True
        for name, module in ROBOT_NODES.items():
            self.runner.start(name, module, node_parameters(name, config, self.run_dir))
        if config.console or config.screenshots:
            port = config.console_port if config.console and config.console_port > 0 else free_tcp_port()
            self.runner.start(*CONSOLE_NODE, {**node_parameters(CONSOLE_NODE[0], config, self.run_dir), 'port': port})
            self.result.console_url = f'http://127.0.0.1:{port}/'
            print(f'web pilot console: {self.result.console_url}', flush=True)
        if config.processes:
            # The pilot is off the control loop too: its thread (the one spinning it) yields to the loop.
            self._pilot_niceness = nice_this_thread(BACKGROUND_NICENESS['recorder_node'])

    def check_alive(self) -> None:
        """Raise :class:`MissionFailed` when a node died or the mission's wall time is up."""
        dead = self.runner.dead()
        if dead:
            raise MissionFailed(f'node(s) died: {", ".join(dead)}')
        if time.monotonic() - self.wall_start > self.config.mission_timeout:
            raise MissionFailed(f'mission timeout ({self.config.mission_timeout:.0f} s wall) exceeded')

    def after_death(self, reason: str) -> None:
        """A node died: command nothing more, but let the others run ``after_death`` s of sim time (the recorder
        keeps recording how the robot comes to rest: the sim's watchdog hold, a walk step finishing)."""
        # Said at once (stderr), not only in the summary written after the shutdown.
        print(f'\nMISSION FAILED: {reason}; stopping the other nodes after {self.config.after_death:g} s of sim '
              'time', file=sys.stderr, flush=True)
        if self.config.after_death <= 0.0:
            return
        t0 = self.observer.sim_time
        # Wall bound: the sim may be dead too, or (lockstep, planner dead) stalled for its lockstep_timeout.
        self.pilot.spin_until(lambda: self.observer.sim_time >= t0 + self.config.after_death,
                              20.0 + 10.0 * self.config.after_death, watched=False)

    def __exit__(self, *_exc: object) -> None:
        import rclpy

        if self._pilot_niceness is not None:
            nice_this_thread(self._pilot_niceness, absolute=True)   # nodes started later must not inherit it
        self._measure()
        if self.screenshots is not None:
            self.screenshots.close()
            self.result.screenshots = list(self.screenshots.saved)
            for problem in self.screenshots.problems:
                print(f'WARNING: {problem}', file=sys.stderr)
        if self.recorder_started and self.config.processes:
            self.runner.stop(RECORDER_NODE[0])  # SIGINT: the recorder finalizes the bag while the robot still runs
        self.runner.shutdown()
        self.result.node_exit_codes = dict(getattr(self.runner, 'exit_codes', {}))
        if self.config.processes:
            self.executor.shutdown(timeout_sec=2.0)
            self.pilot_node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def _measure(self) -> None:
        """The result's measured fields: dead nodes, times, peak forces, the stiffness during the Rotates."""
        result, observer = self.result, self.observer
        result.dead_nodes = self.runner.dead()
        result.sim_time = observer.sim_time
        result.wall_time = time.monotonic() - self.wall_start
        result.real_time_factor = result.sim_time / result.wall_time if result.wall_time > 0 else 0.0
        result.peak_force_hand_y = dict(observer.peak_y)
        result.peak_force_hand_z = dict(observer.peak_z)
        if observer.k_x_d:
            result.k_x_d_final = observer.k_x_d[-1]
            result.k_x_d_peak = max(observer.k_x_d)


def _judge(config: ScenarioConfig, result: MissionResult) -> None:
    """Success: the valve (ground truth) turned the target within :data:`ANGLE_TOLERANCE_DEG`."""
    result.success = (result.angle_turned_deg >= config.target_angle - ANGLE_TOLERANCE_DEG
                      and not result.failure_reason)
    if not result.success and not result.failure_reason:
        result.failure_reason = (f'the valve turned {result.angle_turned_deg:.1f} deg (ground truth) of '
                                 f'{config.target_angle:.0f} deg while the module measured '
                                 f'{result.angle_measured_deg:.1f} deg with its hands: they did not hold the rim')


def run_mission(config: ScenarioConfig) -> MissionResult:
    """Run one mission; never raises for mission failures (they are in the result)."""
    run_name = config.run_name or time.strftime('run_%Y%m%d_%H%M%S')
    run_dir = Path(config.bags_dir).resolve() / run_name
    result = MissionResult(target_angle_deg=config.target_angle, config=asdict(config))
    wall_start = time.monotonic()
    result.domain_id = mission_domain(config.domain_id)
    with MissionRig(config, run_dir, result, wall_start) as rig:
        try:
            rig.start_nodes()
            mission = Mission(config, rig.pilot, rig.observer, result, rig.check_alive)
            if config.screenshots:
                from coman_valve_ros.tools.mission.screenshots import ConsoleScreenshots

                shots = rig.screenshots = ConsoleScreenshots(result.console_url, run_dir / 'screenshots')
                mission.snapshot = shots.take
            mission.run()
            _judge(config, result)
        except MissionFailed as exc:
            result.failure_reason = str(exc)
            if rig.runner.dead():
                rig.after_death(str(exc))
        except KeyboardInterrupt:
            result.failure_reason = 'interrupted by the user'
    if config.record:
        result.bag = str(run_dir)
        if config.plots and run_dir.exists():
            result.plots, result.stiffness_ratio_rotate = _plot(run_dir)
            result.hand_position_error = _hand_errors(run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / 'summary.json').write_text(json.dumps(asdict(result), indent=2, default=float))
    return result


def _hand_errors(run_dir: Path) -> dict[str, Any]:
    """The run's hand position errors at the Reach ends and during Rotate [mm] (from the bag)."""
    try:
        from coman_valve_ros.tools.hand_errors import hand_position_errors

        return hand_position_errors(run_dir)
    except Exception as exc:  # noqa: BLE001 - a convenience, like the plots; the bag is the record
        print(f'hand position errors failed: {exc}', file=sys.stderr)
        return {}


def _plot(run_dir: Path) -> tuple[list[str], dict[str, dict[str, float]]]:
    """The plots of the run's bag, and its realized / desired stiffness ratios during Rotate."""
    try:
        from coman_valve_ros.tools.plots import plot_bag_report

        report = plot_bag_report(run_dir, run_dir)
        return [str(p) for p in report.paths], report.stiffness_ratio_rotate
    except Exception as exc:  # noqa: BLE001 - plots are a convenience; the bag is the record
        print(f'plots failed: {exc}', file=sys.stderr)
        return [], {}
