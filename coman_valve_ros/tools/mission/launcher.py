"""Starting and stopping a mission's nodes, and the DDS domain they run on.

The nodes run either composed in the runner's process (:class:`ComposedNodes`, one executor thread each) or as
separate processes (:class:`NodeProcesses`, the executables ``ros2 run`` starts). ``launch`` is not on the PyPI
ROS stack, so this is a small launcher of its own: per node its ``config/<node>.yaml``, then the mission profile
``config/mission.yaml``, then the run's own values (seed, clock mode, bag folder; a generated params file for a
process), later files overriding earlier ones as with ``ros2 run ... --params-file A --params-file B``.
"""
from __future__ import annotations

import importlib
import os
import signal
import subprocess
import sys
import threading
import time
from functools import cache
from pathlib import Path
from typing import Any

import yaml

from coman_valve_ros import names
from coman_valve_ros.dds import DOMAIN_ID_ENV, claim_domain, isolate_dds
from coman_valve_ros.model import package_prefixes
from coman_valve_ros.tools.mission.config import MissionFailed, ScenarioConfig

#: The robot's nodes, in start order: executable name -> module.
ROBOT_NODES = {
    'sim_node': 'coman_valve_ros.nodes.sim_node',
    'impedance_planner_node': 'coman_valve_ros.nodes.impedance_planner_node',
    'manipulation_node': 'coman_valve_ros.nodes.manipulation_node',
    'perception_node': 'coman_valve_ros.nodes.perception_node',
    'walking_node': 'coman_valve_ros.nodes.walking_node',
    'robot_state_node': 'coman_valve_ros.nodes.robot_state_node',
    'markers_node': 'coman_valve_ros.nodes.markers_node',       # for viewers: the bag shows the task in Foxglove
}
RECORDER_NODE = ('recorder_node', 'coman_valve_ros.nodes.recorder_node')
#: --console / --screenshots: the web pilot console, started after the robot's nodes
CONSOLE_NODE = ('console_node', 'coman_valve_ros.nodes.console_node')
#: --processes: scheduler niceness of the nodes off the control loop. The lockstep loop (sim_node ->
#: joint_states -> impedance_planner_node -> command -> sim_node, with manipulation_node's set-points) is
#: serial; on two cores every message it publishes wakes these subscribers too, and the kernel lets a woken
#: process preempt the publisher. Niced, they run while the loop waits instead of in its way (as on a robot,
#: where the joint loop has the real-time priority).
BACKGROUND_NICENESS = {'recorder_node': 10, 'perception_node': 10, 'walking_node': 10, 'robot_state_node': 10,
                       'markers_node': 10, 'console_node': 10}
#: config/ file of the per-node parameters every mission applies on top of the nodes' own files
MISSION_PROFILE = 'mission.yaml'


def node_class(module_name: str) -> type:
    """The one rclpy Node subclass defined in ``module_name`` (one Node class per file)."""
    from rclpy.node import Node

    module = importlib.import_module(module_name)
    classes = [v for v in vars(module).values()
               if isinstance(v, type) and issubclass(v, Node) and v.__module__ == module.__name__]
    if len(classes) != 1:
        raise RuntimeError(f'{module_name} defines {len(classes)} Node classes; expected exactly one')
    return classes[0]


def _config_dirs() -> list[Path]:
    """config/ of the source tree, then share/coman_valve_ros/config of each install prefix."""
    return [Path(__file__).resolve().parents[3] / 'config',
            *(prefix / 'share' / 'coman_valve_ros' / 'config' for prefix in package_prefixes())]


def config_path(*filenames: str) -> Path | None:
    """The first config file found: folder by folder (:func:`_config_dirs`), each of ``filenames`` in turn."""
    return next((folder / name for folder in _config_dirs() for name in filenames if (folder / name).is_file()),
                None)


#: nodes whose config file is not named after them
CONFIG_NAMES = {'impedance_planner_node': 'impedance.yaml'}


def config_file(node_name: str) -> Path | None:
    """config/<node>.yaml, config/<node without _node>.yaml or its :data:`CONFIG_NAMES` entry, from the source
    tree or an install."""
    return config_path(f'{node_name}.yaml', f'{node_name.removesuffix("_node")}.yaml',
                       *([CONFIG_NAMES[node_name]] if node_name in CONFIG_NAMES else []))


@cache
def _mission_profile() -> tuple[Path | None, frozenset[str]]:
    """config/mission.yaml and the nodes it has parameters for."""
    path = config_path(MISSION_PROFILE)
    if path is None:
        return None, frozenset()
    return path, frozenset(yaml.safe_load(path.read_text()) or {})


def params_files(node_name: str) -> list[Path]:
    """The parameter files of ``node_name`` in a mission, in order: its own config, then the mission profile."""
    own = config_file(node_name)
    profile, profiled = _mission_profile()
    return [p for p in (own, profile if node_name in profiled else None) if p is not None]


def free_tcp_port(host: str = '127.0.0.1') -> int:
    """A TCP port free on ``host`` now (the OS's pick), for a node that must listen on a port the runner knows."""
    import socket

    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def node_parameters(name: str, config: ScenarioConfig, run_dir: Path) -> dict[str, Any]:
    """Per-run parameter overrides for node ``name`` (on top of :func:`params_files`)."""
    params: dict[str, Any] = {'use_sim_time': True}
    if name == 'sim_node':
        params.update(gui=config.gui, seed=int(config.seed), clock_mode=config.clock_mode,
                      real_time_factor=float(config.real_time_factor))
    if name == 'perception_node':
        params['mask_source'] = config.mask_source
    if name == 'recorder_node':
        # publish_times off: the recorder spins the EventsExecutor (a third of the CPU per message); the
        # mission's analysis uses log times only.
        params.update(output_dir=str(run_dir.parent), run_name=run_dir.name, publish_times=False)
        if not config.record_all:
            params['rate_limits'] = [f'{names.CAMERA_COLOR}:{config.camera_record_rate}',
                                     f'{names.CAMERA_DEPTH}:{config.camera_record_rate}',
                                     f'{names.PERCEPTION_OVERLAY}:{config.camera_record_rate}']
    return params


def write_params_file(path: Path, node_name: str, params: dict[str, Any]) -> Path:
    """``params`` as a ROS parameter file for ``node_name`` (``--params-file``): YAML written by a YAML writer,
    so a string, a list or a bool needs no command-line quoting."""
    path.write_text(yaml.safe_dump({node_name: {'ros__parameters': params}}, default_flow_style=False))
    return path


class ComposedNodes:
    """All nodes in this process, each spun by its own executor thread.

    One thread per node, so a node whose callback computes for seconds (walking_node's stance search) does
    not hold back the others (the lockstep simulator waits for the impedance planner every tick).
    """

    def __init__(self, context: Any) -> None:
        self.context = context
        self.nodes: dict[str, Any] = {}
        self.executors: dict[str, Any] = {}
        self.threads: dict[str, threading.Thread] = {}
        self.errors: dict[str, str] = {}

    def start(self, name: str, module: str, params: dict[str, Any]) -> None:
        from rclpy.parameter import Parameter

        cls = node_class(module)
        cli_args = ['--ros-args']
        for path in params_files(name):
            cli_args += ['--params-file', str(path)]
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        self.add(name, cls(context=self.context, cli_args=cli_args if len(cli_args) > 1 else [],
                           parameter_overrides=overrides))

    def add(self, name: str, node: Any) -> None:
        """Spin ``node`` in a thread of its own (also used for the runner's pilot node)."""
        from rclpy.executors import SingleThreadedExecutor

        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(node)
        self.nodes[name] = node
        self.executors[name] = executor

        def spin() -> None:
            try:
                executor.spin()
            except Exception as exc:  # noqa: BLE001 - reported as a dead node
                self.errors[name] = repr(exc)

        thread = threading.Thread(target=spin, name=f'spin-{name}', daemon=True)
        self.threads[name] = thread
        thread.start()

    def dead(self) -> list[str]:
        return sorted(self.errors)

    def shutdown(self) -> None:
        """Stop spinning first (no callback may run on a node being destroyed), then destroy every node
        (the recorder finalizes its bag in destroy_node)."""
        for executor in self.executors.values():
            executor.shutdown(timeout_sec=5.0)
        for thread in self.threads.values():
            thread.join(timeout=5.0)
        for name in reversed(list(self.nodes)):
            self.nodes.pop(name).destroy_node()


class NodeProcesses:
    """Each node as its own process (the venv's executables, as `ros2 run` would start them)."""

    stop_timeout = 10.0   # [s wall] from SIGINT to SIGKILL

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Any] = {}
        self.exit_codes: dict[str, int] = {}     # of the stopped nodes

    def command(self, name: str, params: dict[str, Any]) -> list[str]:
        """The command line of node ``name``: its executable and parameter files, the run's values last (a file
        written into the log folder)."""
        # lib/coman_valve_ros/<exe> of the install (colcon, apt: where `ros2 run` looks), else next to python
        found = [*(p / 'lib' / 'coman_valve_ros' / name for p in package_prefixes()),
                 Path(sys.executable).parent / name]
        exe = next((e for e in found if e.exists()), None)
        if exe is None:
            raise MissionFailed(f'executable {name} not found (looked in {[str(e) for e in found]})')
        self.log_dir.mkdir(parents=True, exist_ok=True)
        cmd = [str(exe), '--ros-args']
        for path in [*params_files(name), write_params_file(self.log_dir / f'{name}.params.yaml', name, params)]:
            cmd += ['--params-file', str(path)]
        return cmd

    def start(self, name: str, _module: str, params: dict[str, Any]) -> None:
        cmd = self.command(name, params)
        log = open(self.log_dir / f'{name}.log', 'w')  # noqa: SIM115 - closed in shutdown
        self.logs[name] = log
        niceness = BACKGROUND_NICENESS.get(name, 0)
        self.procs[name] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=dict(os.environ),
                                            preexec_fn=lambda: _prepare_child(niceness))

    def dead(self) -> list[str]:
        return sorted(n for n, p in self.procs.items() if p.poll() is not None)

    def stop(self, name: str, sig: int = signal.SIGINT) -> None:
        self._stop_all([name], sig)

    def shutdown(self) -> None:
        self._stop_all(list(reversed(list(self.procs))))

    def _stop_all(self, names_: list[str], sig: int = signal.SIGINT) -> None:
        """Signal all at once, then wait with one deadline (not one per node); SIGKILL what is left (said on
        stderr: a node that ignores SIGINT is a bug of its main())."""
        timeout = self.stop_timeout
        procs = {n: self.procs.pop(n) for n in names_ if n in self.procs}
        for proc in procs.values():
            if proc.poll() is None:
                proc.send_signal(sig)
        deadline = time.monotonic() + timeout
        for name, proc in procs.items():
            try:
                proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                print(f'scenario: {name} did not exit within {timeout:g} s of signal {int(sig)}: SIGKILL',
                      file=sys.stderr, flush=True)
                proc.kill()
                proc.wait(timeout=5)
            self.exit_codes[name] = proc.returncode
            log = self.logs.pop(name, None)
            if log:
                log.close()


def nice_this_thread(niceness: int, absolute: bool = False) -> int | None:
    """Lower (or, ``absolute``, set) the scheduler niceness of the calling thread only (Linux: per thread);
    returns the niceness it had, or None when not permitted (raising it back needs CAP_SYS_NICE: then
    processes started from this thread later inherit it, which keeps their order)."""
    try:
        tid = threading.get_native_id()
        before = os.getpriority(os.PRIO_PROCESS, tid)
        os.setpriority(os.PRIO_PROCESS, tid, niceness if absolute else min(19, before + niceness))
        return before
    except (OSError, AttributeError):
        return None


def _prepare_child(niceness: int) -> None:
    """In the child, before exec: lower its priority by ``niceness`` (see BACKGROUND_NICENESS) and make it
    end with the runner."""
    if niceness:
        try:
            os.nice(niceness)
        except OSError:
            pass    # not permitted: same priority as the loop, only slower
    terminate_with_parent()


def terminate_with_parent() -> None:
    """In the child, before exec: SIGTERM it when the runner dies, however it dies (Linux PR_SET_PDEATHSIG).
    A runner killed by SIGKILL or an unhandled SIGTERM otherwise leaves its nodes running, still driving a
    simulator and using the CPU. And SIGINT back to its default: a runner started where SIGINT is ignored (a
    background job of a non-interactive shell, nohup) would pass that on, and its nodes would not hear the
    polite stop; each would wait out the stop timeout and be killed."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)   # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass    # not Linux: the runner's own shutdown still stops its nodes


#: the domain this process claimed for its missions (one claim serves every mission it runs)
_claimed_domain: int | None = None


def mission_domain(requested: int) -> int:
    """The DDS domain for a mission's nodes (inherited by the node processes through the environment):
    ``requested`` >= 0, else ``$ROS_DOMAIN_ID`` when set, else a free domain claimed for this process (with
    localhost-only discovery; see :func:`coman_valve_ros.dds.isolate_dds`). Without this two missions on one
    machine (a benchmark next to a demo) drive each other's nodes: the walking node of one hears the other's
    /clock and step status."""
    global _claimed_domain
    if requested >= 0:
        os.environ[DOMAIN_ID_ENV] = str(int(requested))
        return int(requested)
    if _claimed_domain is not None:
        return _claimed_domain
    env = os.environ.get(DOMAIN_ID_ENV, '').strip()
    if env:
        try:
            return int(env)
        except ValueError as exc:
            raise MissionFailed(f'{DOMAIN_ID_ENV}={env!r} is not an integer') from exc
    _claimed_domain = isolate_dds()
    print(f'mission nodes on {DOMAIN_ID_ENV}={_claimed_domain} (a free domain; set {DOMAIN_ID_ENV} or '
          f'--domain-id to choose it, e.g. to watch with ros2 topic echo)', file=sys.stderr, flush=True)
    return _claimed_domain


def trial_domain(trial: int) -> int:
    """A free DDS domain of its own for Monte Carlo trial ``trial`` (unless $ROS_DOMAIN_ID is set). The
    participants of the trial before are still in their peers' discovery data until their leases expire:
    on a shared domain a new walking_node counted the dead sim_node's BaseStep subscription as matched and
    its first step went nowhere (seed 7, trial index 3, in three runs: 'no status for step 1'). The domain is
    exported with localhost-only discovery (the node processes inherit it)."""
    return isolate_dds(claim_domain(os.getpid() + 7 * trial))
