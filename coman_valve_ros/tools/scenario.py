"""The scenario runner behind ``coman-valve scenario`` / ``coman-valve demo`` / ``coman-valve montecarlo``.

It plays the paper's experiment end to end like a pilot would, only through the nodes' public topics,
services and actions: reset the world, wait for perception to confirm the valve, walk to a stance
(ApproachValve), then repeat Reach - Grasp - Rotate - Release - Disengage (paper Fig. 6) until the valve has
turned by the target angle. Everything is recorded to ``bags/<run-name>/`` and plotted there, and a summary is
printed and written as JSON.

The robot's nodes run either composed in this process (default) or as separate processes (``--processes``),
the way users start them with ``ros2 run``. Ground truth (``/coman/sim/ground_truth/*``) is read only to
*report* how far the valve really turned; nothing drives the mission from it.
"""
from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from coman_valve_ros import names
from coman_valve_ros.model import package_prefixes

#: The robot's nodes, in start order: executable name -> module.
ROBOT_NODES = {
    'sim_node': 'coman_valve_ros.nodes.sim_node',
    'impedance_planner_node': 'coman_valve_ros.nodes.impedance_planner_node',
    'manipulation_node': 'coman_valve_ros.nodes.manipulation_node',
    'perception_node': 'coman_valve_ros.nodes.perception_node',
    'walking_node': 'coman_valve_ros.nodes.walking_node',
}
RECORDER_NODE = ('recorder_node', 'coman_valve_ros.nodes.recorder_node')
#: --processes: scheduler niceness of the nodes off the control loop. The lockstep loop (sim_node ->
#: joint_states -> impedance_planner_node -> command -> sim_node, with manipulation_node's set-points) is
#: serial; on two cores every message it publishes wakes these subscribers too, and the kernel lets a woken
#: process preempt the publisher. Niced, they run while the loop waits instead of in its way (as on a robot,
#: where the joint loop has the real-time priority).
BACKGROUND_NICENESS = {'recorder_node': 10, 'perception_node': 10, 'walking_node': 10}
#: A mission succeeds when the valve (ground truth) turned at least the target minus this [deg].
ANGLE_TOLERANCE_DEG = 5.0
#: manipulation_node's stable state -> the primitive a pilot sends next (paper Fig. 6).
NEXT_PRIMITIVE = {'idle': 'reach', 'disengaged': 'reach', 'reached': 'grasp', 'grasped': 'rotate',
                  'rotated': 'release', 'released': 'disengage'}


class ProgressPrinter:
    """The mission's progress: on a terminal one live line, redrawn at most ``period`` [s wall] apart; into a
    file or a pipe one line per phase change (``make demo > log`` wrote thousands of ``\\r``-joined copies)."""

    def __init__(self, stream: Any, period: float = 0.1) -> None:
        self.stream = stream
        self.live = bool(getattr(stream, 'isatty', lambda: False)())
        self.period = period
        self._phase: str | None = None
        self._shown = -math.inf

    def show(self, line: str, phase: str) -> None:
        """``line``: the full status; ``phase``: what must change for a new line in a file."""
        if self.live:
            now = time.monotonic()
            if phase != self._phase or now - self._shown >= self.period:
                self._phase, self._shown = phase, now
                self.stream.write('\r' + line)
                self.stream.flush()
        elif phase != self._phase:
            self._phase = phase
            self.stream.write(line.rstrip() + '\n')
            self.stream.flush()


@dataclass
class ScenarioConfig:
    """One mission. Distances [m], angles [deg] (human-facing), friction [Nm], spring [Nm/rad]."""

    valve_distance: float = 1.5      # valve centre from the robot's start, horizontal [m]
    valve_bearing: float = 15.0      # direction of the valve seen from the start, left positive [deg]
    valve_height: float = 0.69       # valve centre above ground [m] (torso height: where 90 deg turns fit)
    valve_radius: float = 0.15       # rim radius [m]
    valve_face_yaw: float = 0.0      # valve face turned away from the start direction [deg]
    friction: float = 2.0            # Coulomb friction torque of the valve joint [Nm]
    spring: float = 0.0              # torsional spring [Nm/rad]
    start_x: float = 0.0             # robot base start in world [m]
    start_y: float = 0.0
    start_yaw: float = 0.0           # [deg]
    target_angle: float = 360.0      # total valve opening to reach [deg]
    rotate_step: float = 60.0        # valve rotation per Reach-Grasp-Rotate-Release-Disengage cycle [deg]
                                     # (60: with 3 spokes the hands meet the same spoke pattern each cycle);
                                     # halved (down to min_rotate_step) while no stance allows it
    min_rotate_step: float = 20.0    # [deg]
    grasp_retries: int = 3           # grasp attempts after one that ended back in 'reached'
    max_reapproaches: int = 2        # when a cycle's grasps all failed: back off, look again, approach anew
    reapproach_backoff: float = 0.5  # [m] walked backwards before a re-approach (the camera sees the valve again)
    max_faults: int = 3              # safety faults acknowledged ('start') and recovered from per mission
    seed: int = 1
    gui: bool = False
    processes: bool = False
    record: bool = True
    record_all: bool = False         # camera streams at full rate too
    camera_record_rate: float = 1.0  # [Hz] camera streams in the default bag
    camera_rate_manipulating: float = 1.0   # [Hz] sim camera while manipulating (0: unchanged). At the stance
                                     # the valve is below the camera's view and perception is not needed; a
                                     # frame costs the sim ~25 ms (~1/4 of the loop at 10 Hz)
    run_name: str = ''
    bags_dir: str = 'bags'
    clock_mode: str = 'lockstep'     # lockstep: as fast as the nodes keep up; paced: real time
    real_time_factor: float = 1.0
    domain_id: int = -1              # ROS_DOMAIN_ID of the mission's nodes; -1: $ROS_DOMAIN_ID if set, else a
                                     # free one (two missions on one machine must not hear each other's /clock)
    mission_timeout: float = 900.0   # [s] of wall time
    step_timeout: float = 240.0      # [s] of wall time per primitive
    progress: bool = True
    plots: bool = True
    after_death: float = 3.0         # [s sim] after a node died, the others keep running this long, so the
                                     # bag records how the robot comes to rest (bounded in wall time)

    def world_request(self) -> Any:
        """The ResetWorld request for this mission (valve pose from distance/bearing/height/face yaw)."""
        from geometry_msgs.msg import Pose2D  # noqa: PLC0415

        from coman_valve_msgs.srv import ResetWorld  # noqa: PLC0415

        yaw0 = math.radians(self.start_yaw)
        direction = yaw0 + math.radians(self.valve_bearing)
        centre = np.array([self.start_x + self.valve_distance * math.cos(direction),
                           self.start_y + self.valve_distance * math.sin(direction), self.valve_height])
        # Valve z: out of the face, toward the start position (turned by valve_face_yaw).
        facing = direction + math.pi + math.radians(self.valve_face_yaw)
        z_axis = np.array([math.cos(facing), math.sin(facing), 0.0])
        x_axis = np.cross([0.0, 0.0, 1.0], z_axis)
        x_axis /= np.linalg.norm(x_axis)
        y_axis = np.cross(z_axis, x_axis)
        qx, qy, qz, qw = rotation_to_quaternion(np.column_stack([x_axis, y_axis, z_axis]))
        request = ResetWorld.Request()
        request.valve_pose.position.x, request.valve_pose.position.y, request.valve_pose.position.z = map(
            float, centre)
        request.valve_pose.orientation.x = qx
        request.valve_pose.orientation.y = qy
        request.valve_pose.orientation.z = qz
        request.valve_pose.orientation.w = qw
        request.valve_radius = float(self.valve_radius)
        request.stand_height = float(self.valve_height)
        request.friction_torque = float(self.friction)
        request.spring_stiffness = float(self.spring)
        request.viscous_damping = -1.0
        request.robot_start = Pose2D(x=float(self.start_x), y=float(self.start_y), theta=yaw0)
        request.seed = int(self.seed)
        return request


def rotation_to_quaternion(R: np.ndarray) -> tuple[float, float, float, float]:
    """Rotation matrix -> quaternion (x, y, z, w)."""
    from coman_valve_ros.core.rotations import matrix_to_quaternion  # noqa: PLC0415

    return matrix_to_quaternion(R)


@dataclass
class MissionResult:
    """Summary of one mission (also written as summary.json beside the bag)."""

    success: bool = False
    failure_reason: str = ''
    angle_turned_deg: float = 0.0            # ground truth valve angle change [deg]
    angle_commanded_deg: float = 0.0         # the module's Rotates completed, as commanded [deg]
    angle_measured_deg: float = 0.0          # what the module measured turned with its hands [deg]
    target_angle_deg: float = 0.0
    cycles: int = 0
    grasp_retries: int = 0
    reapproaches: list[str] = field(default_factory=list)   # why each re-approach was made
    faults: list[str] = field(default_factory=list)  # safety faults recovered from (cycle, primitive: reason)
    peak_force_hand_y: dict[str, float] = field(default_factory=dict)  # [N] per arm, during rotate
    peak_force_hand_z: dict[str, float] = field(default_factory=dict)
    k_x_d_final: float = float('nan')        # [N/m] at the end of the last rotate
    k_x_d_peak: float = float('nan')
    sim_time: float = 0.0                    # [s]
    wall_time: float = 0.0                   # [s]
    real_time_factor: float = 0.0
    approach: dict[str, Any] = field(default_factory=dict)
    dead_nodes: list[str] = field(default_factory=list)
    node_exit_codes: dict[str, int] = field(default_factory=dict)   # --processes: each node's exit status at the
                                             # end (0 = clean; -9 = SIGKILLed after not exiting on SIGINT)
    search_turns_deg: list[float] = field(default_factory=list)  # turns in place made to find the valve [deg]
    domain_id: int = -1                      # ROS_DOMAIN_ID the mission ran on
    bag: str = ''
    plots: list[str] = field(default_factory=list)
    config: dict[str, Any] = field(default_factory=dict)


def node_class(module_name: str) -> type:
    """The one rclpy Node subclass defined in ``module_name`` (one Node class per file)."""
    from rclpy.node import Node  # noqa: PLC0415

    module = importlib.import_module(module_name)
    classes = [v for v in vars(module).values()
               if isinstance(v, type) and issubclass(v, Node) and v.__module__ == module.__name__]
    if len(classes) != 1:
        raise RuntimeError(f'{module_name} defines {len(classes)} Node classes; expected exactly one')
    return classes[0]


def config_file(node_name: str) -> Path | None:
    """config/<node>.yaml from the source tree, or the installed share/coman_valve_ros/config."""
    short = node_name.removesuffix('_node')
    candidates = [Path(__file__).resolve().parents[2] / 'config',
                  *(prefix / 'share' / 'coman_valve_ros' / 'config' for prefix in package_prefixes())]
    for folder in candidates:
        for name in (f'{node_name}.yaml', f'{short}.yaml'):
            if (folder / name).is_file():
                return folder / name
    return None


def node_parameters(name: str, config: ScenarioConfig, run_dir: Path) -> dict[str, Any]:
    """Per-node parameter overrides for this mission (on top of config/<node>.yaml)."""
    params: dict[str, Any] = {'use_sim_time': True}
    if name == 'sim_node':
        params.update(gui=config.gui, seed=int(config.seed), clock_mode=config.clock_mode,
                      real_time_factor=float(config.real_time_factor))
    if name == 'walking_node':
        # Mission profile: stand where manipulation_node's grasp and arcs are validated (valve about 0.30 m
        # ahead of the torso); farther stances are IK-feasible but the hands' approach meets the spokes.
        params['placement.distance_max'] = 0.33
    if name == 'recorder_node':
        # publish_times off: the recorder spins the EventsExecutor (a third of the CPU per message); the
        # mission's analysis uses log times only.
        params.update(output_dir=str(run_dir.parent), run_name=run_dir.name, publish_times=False)
        if not config.record_all:
            params['rate_limits'] = [f'{names.CAMERA_COLOR}:{config.camera_record_rate}',
                                     f'{names.CAMERA_DEPTH}:{config.camera_record_rate}',
                                     f'{names.PERCEPTION_OVERLAY}:{config.camera_record_rate}']
    return params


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
        from rclpy.parameter import Parameter  # noqa: PLC0415

        cls = node_class(module)
        cli_args = []
        path = config_file(name)
        if path is not None:
            cli_args = ['--ros-args', '--params-file', str(path)]
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        self.add(name, cls(context=self.context, cli_args=cli_args, parameter_overrides=overrides))

    def add(self, name: str, node: Any) -> None:
        """Spin ``node`` in a thread of its own (also used for the runner's pilot node)."""
        from rclpy.executors import SingleThreadedExecutor  # noqa: PLC0415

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

    def spin_in_background(self) -> None:
        pass  # each node spins from add()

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

    def start(self, name: str, _module: str, params: dict[str, Any]) -> None:
        # lib/coman_valve_ros/<exe> of the install (colcon, apt: where `ros2 run` looks), else next to python
        found = [*(p / 'lib' / 'coman_valve_ros' / name for p in package_prefixes()),
                 Path(sys.executable).parent / name]
        exe = next((e for e in found if e.exists()), None)
        if exe is None:
            raise MissionFailed(f'executable {name} not found (looked in {[str(e) for e in found]})')
        cmd = [str(exe), '--ros-args']
        path = config_file(name)
        if path is not None:
            cmd += ['--params-file', str(path)]
        for key, value in params.items():
            cmd += ['-p', f'{key}:={_ros_arg_value(value)}']
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = open(self.log_dir / f'{name}.log', 'w')  # noqa: SIM115 - closed in shutdown
        self.logs[name] = log
        niceness = BACKGROUND_NICENESS.get(name, 0)
        self.procs[name] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=dict(os.environ),
                                            preexec_fn=lambda: _prepare_child(niceness))

    def spin_in_background(self) -> None:
        pass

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


def _nice_this_thread(niceness: int, absolute: bool = False) -> int | None:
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
    _terminate_with_parent()


def _terminate_with_parent() -> None:
    """In the child, before exec: SIGTERM it when the runner dies, however it dies (Linux PR_SET_PDEATHSIG).
    A runner killed by SIGKILL or an unhandled SIGTERM otherwise leaves its nodes running, still driving a
    simulator and using the CPU."""
    try:
        import ctypes  # noqa: PLC0415

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)   # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass    # not Linux: the runner's own shutdown still stops its nodes


def _ros_arg_value(value: Any) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(f"'{v}'" if isinstance(v, str) else str(v) for v in value) + ']'
    return str(value)


class Observer:
    """Subscriptions the runner uses to report (wrenches, impedance state, ground truth). Sim time comes from
    the node's own clock (``use_sim_time``: its TimeSource already takes /clock; a second /clock subscription
    would cost another callback per tick)."""

    def __init__(self, node: Any) -> None:
        from geometry_msgs.msg import WrenchStamped  # noqa: PLC0415

        from coman_valve_msgs.msg import ImpedanceState, ValveGroundTruth  # noqa: PLC0415

        self._clock = node.get_clock()
        self.valve_angle: float | None = None
        self.phase = ''
        self.k_x_d: list[float] = []
        self.peak_y = {'left': 0.0, 'right': 0.0}
        self.peak_z = {'left': 0.0, 'right': 0.0}
        self.rotating = False
        # Ground truth: reporting only (how far the valve really turned).
        node.create_subscription(ValveGroundTruth, names.GROUND_TRUTH_VALVE, self._on_valve_truth, 10)
        node.create_subscription(ImpedanceState, names.IMPEDANCE_STATE, self._on_impedance, 10)
        self._node, self._wrench_type = node, WrenchStamped
        self._wrench_subs: list[Any] = []

    @property
    def sim_time(self) -> float:
        """[s] the latest /clock (0 before the first)."""
        return self._clock.now().nanoseconds * 1e-9

    def _on_valve_truth(self, msg: Any) -> None:
        self.valve_angle = msg.angle if msg.present else None

    def _on_impedance(self, msg: Any) -> None:
        self.phase = msg.phase
        self.rotating = msg.phase == 'rotate'
        if self.rotating:
            self.k_x_d.append(msg.k_x_d)
        self._listen_to_wrenches(self.rotating)

    def _listen_to_wrenches(self, on: bool) -> None:
        """The wrist wrenches (two streams at the control rate) are taken only while a Rotate runs, the only
        time their peaks are reported: the rest of the mission they would cost the loop's publisher a delivery
        per tick each."""
        if on and not self._wrench_subs:
            self._wrench_subs = [self._node.create_subscription(
                self._wrench_type, names.WRIST_WRENCH[arm], lambda msg, arm=arm: self._on_wrench(arm, msg), 10)
                for arm in ('left', 'right')]
        elif not on and self._wrench_subs:
            for sub in self._wrench_subs:
                self._node.destroy_subscription(sub)
            self._wrench_subs = []

    def _on_wrench(self, arm: str, msg: Any) -> None:
        # The F/T frames are aligned with the hand frames (sim/README.md), so y/z are the constrained axes.
        if self.rotating:
            self.peak_y[arm] = max(self.peak_y[arm], abs(msg.wrench.force.y))
            self.peak_z[arm] = max(self.peak_z[arm], abs(msg.wrench.force.z))


class MissionFailed(RuntimeError):
    """The mission stopped; the message says where and why."""


def back_off_arms_after_failed_grasps(pilot: Any, step_timeout: float, progress: Any, where: str = '') -> Any:
    """From reached / released after failed grasps: open the hands in place first (manipulation_node refuses to
    move the arms away while an interrupted Grasp may have left the fingers closed on the rim, and refuses
    'release' when none was), then disengage. ``pilot``: a :class:`~coman_valve_ros.tools.pilot.Pilot`;
    ``progress(primitive)`` is called while waiting. Returns the manipulation state after it (None: no answer);
    raises :class:`MissionFailed` when disengage is refused."""
    if pilot.command('release', 0.0).accepted:
        pilot.wait_for_state(set(NEXT_PRIMITIVE), step_timeout, progress=lambda: progress('release'))
    state = pilot.node.manipulation_state
    if state is None or state.state not in ('reached', 'released'):
        return state
    outcome = pilot.command('disengage', 0.0)
    if not outcome.accepted:
        raise MissionFailed(f'{where}disengage refused: {outcome.describe()}')
    return pilot.wait_for_state(set(NEXT_PRIMITIVE), step_timeout, progress=lambda: progress('disengage'))


def mission_domain(requested: int) -> int:
    """The DDS domain for a mission's nodes (inherited by the node processes through the environment):
    ``requested`` >= 0, else ``$ROS_DOMAIN_ID`` when set, else a free domain claimed for this process (with
    localhost-only discovery; see :func:`coman_valve_ros.testing.ros_harness.isolate_dds`). Without this two
    missions on one machine (a benchmark next to a demo) drive each other's nodes: the walking node of one
    hears the other's /clock and step status."""
    from coman_valve_ros.testing.ros_harness import DOMAIN_ID_ENV, isolate_dds  # noqa: PLC0415

    global _CLAIMED_DOMAIN
    if requested >= 0:
        os.environ[DOMAIN_ID_ENV] = str(int(requested))
        return int(requested)
    if _CLAIMED_DOMAIN is not None:
        return _CLAIMED_DOMAIN
    env = os.environ.get(DOMAIN_ID_ENV, '').strip()
    if env:
        try:
            return int(env)
        except ValueError as exc:
            raise MissionFailed(f'{DOMAIN_ID_ENV}={env!r} is not an integer') from exc
    _CLAIMED_DOMAIN = isolate_dds()
    print(f'mission nodes on {DOMAIN_ID_ENV}={_CLAIMED_DOMAIN} (a free domain; set {DOMAIN_ID_ENV} or '
          f'--domain-id to choose it, e.g. to watch with ros2 topic echo)', file=sys.stderr, flush=True)
    return _CLAIMED_DOMAIN


_CLAIMED_DOMAIN: int | None = None


def trial_domain(trial: int) -> int:
    """A free DDS domain of its own for Monte Carlo trial ``trial`` (unless $ROS_DOMAIN_ID is set). The
    participants of the trial before are still in their peers' discovery data until their leases expire:
    on a shared domain a new walking_node counted the dead sim_node's BaseStep subscription as matched and
    its first step went nowhere (seed 7, trial index 3, in three runs: 'no status for step 1'). The domain is
    exported with localhost-only discovery (the node processes inherit it)."""
    from coman_valve_ros.testing.ros_harness import _claim_domain, isolate_dds  # noqa: PLC0415

    return isolate_dds(_claim_domain(os.getpid() + 7 * trial))


def run_mission(config: ScenarioConfig) -> MissionResult:
    """Run one mission; never raises for mission failures (they are in the result)."""
    import rclpy  # noqa: PLC0415
    from rclpy.experimental import EventsExecutor  # noqa: PLC0415

    from coman_valve_msgs.srv import ResetWorld  # noqa: PLC0415
    from coman_valve_ros.tools.pilot import Pilot, PilotNode  # noqa: PLC0415

    run_name = config.run_name or time.strftime('run_%Y%m%d_%H%M%S')
    run_dir = Path(config.bags_dir).resolve() / run_name
    result = MissionResult(target_angle_deg=config.target_angle, config=asdict(config))
    wall_start = time.monotonic()
    result.domain_id = mission_domain(config.domain_id)
    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=result.domain_id)
    runner = (NodeProcesses(run_dir.parent / f'{run_name}_logs') if config.processes
              else ComposedNodes(context))
    pilot_node = PilotNode('scenario_pilot', context=context,
                           parameter_overrides=[rclpy.parameter.Parameter('use_sim_time', value=True)])
    observer = Observer(pilot_node)
    if config.processes:
        executor = EventsExecutor(context=context)
        executor.add_node(pilot_node)
        pilot = Pilot(pilot_node, executor)
    else:
        runner.add('scenario_pilot', pilot_node)
        pilot = Pilot(pilot_node, None)
    plain_spin_until = pilot.spin_until
    recorder_started = False
    pilot_niceness: int | None = None
    try:
        if config.record:
            run_dir.parent.mkdir(parents=True, exist_ok=True)
            runner.start(*RECORDER_NODE, node_parameters(RECORDER_NODE[0], config, run_dir))
            recorder_started = True
        for name, module in ROBOT_NODES.items():
            runner.start(name, module, node_parameters(name, config, run_dir))
        runner.spin_in_background()
        if config.processes:
            # The pilot is off the control loop too: its thread (the one spinning it) yields to the loop.
            pilot_niceness = _nice_this_thread(BACKGROUND_NICENESS['recorder_node'])
        _drive_mission(config, pilot, observer, runner, result, ResetWorld, wall_start)
        result.success = (result.angle_turned_deg >= config.target_angle - ANGLE_TOLERANCE_DEG
                          and not result.failure_reason)
        if not result.success and not result.failure_reason:
            result.failure_reason = (f'the valve turned {result.angle_turned_deg:.1f} deg (ground truth) of '
                                     f'{config.target_angle:.0f} deg while the module measured '
                                     f'{result.angle_measured_deg:.1f} deg with its hands: they did not hold the rim')
    except MissionFailed as exc:
        result.failure_reason = str(exc)
        if runner.dead():
            _after_death(config, plain_spin_until, observer, str(exc))
    except KeyboardInterrupt:
        result.failure_reason = 'interrupted by the user'
    finally:
        if pilot_niceness is not None:
            _nice_this_thread(pilot_niceness, absolute=True)   # nodes started later must not inherit it
        result.dead_nodes = runner.dead()
        result.sim_time = observer.sim_time
        result.wall_time = time.monotonic() - wall_start
        result.real_time_factor = result.sim_time / result.wall_time if result.wall_time > 0 else 0.0
        result.peak_force_hand_y = dict(observer.peak_y)
        result.peak_force_hand_z = dict(observer.peak_z)
        if observer.k_x_d:
            result.k_x_d_final = observer.k_x_d[-1]
            result.k_x_d_peak = max(observer.k_x_d)
        if recorder_started and config.processes:
            runner.stop(RECORDER_NODE[0])  # SIGINT: the recorder finalizes the bag while the robot still runs
        runner.shutdown()
        result.node_exit_codes = dict(getattr(runner, 'exit_codes', {}))
        if config.processes:
            executor.shutdown(timeout_sec=2.0)
            pilot_node.destroy_node()
        rclpy.try_shutdown(context=context)
    if config.record:
        result.bag = str(run_dir)
        if config.plots and run_dir.exists():
            result.plots = _plot(run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / 'summary.json').write_text(json.dumps(asdict(result), indent=2, default=float))
    return result


def _after_death(config: ScenarioConfig, spin_until: Any, observer: Observer, reason: str) -> None:
    """A node died: command nothing more, but let the others run ``after_death`` s of sim time (the recorder
    keeps recording how the robot comes to rest: the sim's watchdog hold, a walk step finishing)."""
    # Said at once (stderr), not only in the summary written after the shutdown.
    print(f'\nMISSION FAILED: {reason}; stopping the other nodes after {config.after_death:g} s of sim time',
          file=sys.stderr, flush=True)
    if config.after_death <= 0.0:
        return
    t0 = observer.sim_time
    # Wall bound: the sim may be dead too, or (lockstep, planner dead) stalled for its lockstep_timeout.
    spin_until(lambda: observer.sim_time >= t0 + config.after_death, 20.0 + 10.0 * config.after_death)


def _plot(run_dir: Path) -> list[str]:
    try:
        from coman_valve_ros.tools.bag_plot import plot_bag  # noqa: PLC0415

        return [str(p) for p in plot_bag(run_dir, run_dir)]
    except Exception as exc:  # noqa: BLE001 - plots are a convenience; the bag is the record
        print(f'plots failed: {exc}', file=sys.stderr)
        return []


#: Headings [deg] relative to the start, looked from in turn while perception has not confirmed the valve.
SEARCH_HEADINGS_DEG = (0.0, 20.0, -20.0, 40.0, -40.0, 60.0, -60.0)


def _search_valve(config: ScenarioConfig, pilot: Any, observer: Any, progress: Any) -> list[float]:
    """Turn in place through :data:`SEARCH_HEADINGS_DEG` until perception confirms the valve; returns the turns
    made [deg]. Raises :class:`MissionFailed` when no heading shows it."""
    node = pilot.node
    turns: list[float] = []
    heading = 0.0

    def confirmed() -> bool:
        return node.valve is not None and node.valve.confirmed and node.valve.header.stamp.sec + \
            node.valve.header.stamp.nanosec * 1e-9 >= t_look

    for target in SEARCH_HEADINGS_DEG:
        while abs(target - heading) > 1e-6:      # flatWalk limits one rotate to 0.8 rad: turn 40 deg at most
            turn = max(-40.0, min(40.0, target - heading))
            progress(f'looking for the valve: turning {turn:+.0f} deg')
            state = pilot.walk(0.0, 0.0, math.radians(turn), timeout_sec=60.0)
            if state is None or state.state != 'done':
                raise MissionFailed(f'valve search: turn of {turn:+.0f} deg not done '
                                    f'({state.state + ": " + state.reason if state else "no answer"})')
            heading += turn
            turns.append(turn)
        t_look = observer.sim_time
        # 3 consistent detections at 10 Hz are needed; 4 s of sim time leave room for a slow first frame.
        if pilot.spin_until(lambda: (progress('waiting for the valve') or True) and (
                confirmed() or observer.sim_time > t_look + 4.0), 120.0) and confirmed():
            return turns
    raise MissionFailed(f'perception did not confirm a valve from headings {list(SEARCH_HEADINGS_DEG)} deg')


def _drive_mission(config: ScenarioConfig, pilot: Any, observer: Observer, runner: Any, result: MissionResult,
                   reset_type: Any, wall_start: float) -> None:
    node = pilot.node

    def check_alive() -> None:
        dead = runner.dead()
        if dead:
            raise MissionFailed(f'node(s) died: {", ".join(dead)}')
        if time.monotonic() - wall_start > config.mission_timeout:
            raise MissionFailed(f'mission timeout ({config.mission_timeout:.0f} s wall) exceeded')

    # Every bounded wait watches the nodes, not only those that report progress: a walking_node killed
    # mid-approach sends no more feedback, and the approach's own timeout is step_timeout * 2 + 10 s.
    plain_spin_until = pilot.spin_until
    pilot.spin_until = lambda predicate, timeout_sec: plain_spin_until(
        lambda: (check_alive() or True) and predicate(), timeout_sec)

    printer = ProgressPrinter(sys.stdout)

    def progress(text: str = '') -> None:
        check_alive()
        if not config.progress:
            return
        state = node.manipulation_state
        angle = observer.valve_angle
        phase = f'{state.state if state else "-":<12} cycle {result.cycles + 1}'
        printer.show(f'[{observer.sim_time:7.1f} s sim] {phase} valve '
                     f'{math.degrees(angle) if angle is not None else float("nan"):7.1f} / {config.target_angle:.0f}'
                     f' deg  k_x_d {observer.k_x_d[-1] if observer.k_x_d else float("nan"):6.1f} N/m {text:<30}',
                     phase=f'{phase} {text}')

    # 0. The recording: every run is recorded from its start. The recorder is started first but at a lower
    #    priority, and under load its first graph poll came after walking_node had died in a kill test (no
    #    walking state in the bag). Wait until it subscribes to each robot node's state topic.
    if config.record:
        topics = (names.JOINT_STATES, names.WALK_STATE, names.MANIPULATION_STATE, names.IMPEDANCE_FAULT,
                  names.VALVE_DATA)

        def unrecorded() -> list[str]:
            return [t for t in topics if not any(i.node_name == RECORDER_NODE[0]
                                                 for i in node.get_subscriptions_info_by_topic(t))]
        if not pilot.spin_until(lambda: not unrecorded(), 60.0):
            raise MissionFailed(f'the recorder did not subscribe to {unrecorded()} within 60 s: the run would not '
                                'be recorded from its start')

    # 1. World.
    reset = node.create_client(reset_type, names.SIM_RESET)
    if not pilot.spin_until(reset.service_is_ready, 60.0):
        raise MissionFailed('sim_node did not offer ' + names.SIM_RESET)
    future = reset.call_async(config.world_request())
    if not pilot.spin_until(future.done, 60.0) or not future.result().success:
        raise MissionFailed(f'world reset failed: {future.result().message if future.done() else "no answer"}')
    pilot.spin_until(lambda: observer.valve_angle is not None, 10.0)
    angle0 = observer.valve_angle or 0.0

    # 2. Perception must confirm the valve. The robot does not face it (the camera sees +-29 deg): like a pilot,
    #    look around by turning in place while it is not confirmed.
    result.search_turns_deg = _search_valve(config, pilot, observer, progress)

    # 3. Walk to a stance from which the turn is feasible. The arms' wrist limits make large turns feasible
    #    only for some valve poses: like a pilot, ask for less per cycle while no stance allows it.
    attempts: list[dict[str, Any]] = []

    def approach(rotate_step: float) -> float:
        """ApproachValve, halving the turn per cycle while no stance allows it; returns the turn [deg]."""
        while True:
            progress(f'approaching for {rotate_step:.0f} deg turns')
            answer = pilot.approach_valve(math.radians(rotate_step), timeout_sec=config.step_timeout * 2,
                                          feedback=lambda fb: progress(f'approach: {fb.feedback.phase}'))
            if answer is None:
                raise MissionFailed('approach_valve: no answer from walking_node')
            attempts.append({'rotate_step_deg': rotate_step, 'success': answer.success, 'message': answer.message,
                             'steps': answer.steps_taken, 'position_error_m': answer.stance_error_position,
                             'heading_error_rad': answer.stance_error_heading})
            result.approach = {'attempts': attempts}
            if answer.success:
                result.approach['rotate_step_deg'] = rotate_step
                return rotate_step
            if 'feasible' not in answer.message or rotate_step / 2 < config.min_rotate_step:
                raise MissionFailed(f'approach_valve failed: {answer.message}')
            rotate_step /= 2

    def camera_rate(rate: float) -> None:
        """The sim camera's rate (frames cost the loop; only the search and approach need many)."""
        if config.camera_rate_manipulating > 0.0:
            why = pilot.set_parameters('sim_node', {'camera_rate': float(rate)})
            if why:     # a slower mission, not a failed one
                print(f'\nscenario: camera rate not changed to {rate:g} Hz: {why}', file=sys.stderr, flush=True)

    def wait_for_valve_data(after: float) -> None:
        """At the stance the valve is below the camera's view; walking_node hands over the last confirmed
        estimate carried by odometry. Wait until manipulation_node holds valve data (and 1 s of sim time after
        ``after`` [s sim], so a re-approach's new estimate has replaced the old one)."""
        if not pilot.spin_until(lambda: (progress('waiting for valve data') or True)
                                and node.manipulation_state is not None and node.manipulation_state.valve_data_valid
                                and observer.sim_time >= after + 1.0, 30.0):
            raise MissionFailed('manipulation_node holds no valve data at the stance')

    rotate_step = approach(config.rotate_step)

    # 4. Cycles of Fig. 6 until the valve is open.
    outcome = pilot.switch('start', 10.0)
    if not outcome.accepted:
        raise MissionFailed('switch start: ' + outcome.describe())
    wait_for_valve_data(observer.sim_time - 1.0)
    camera_rate(config.camera_rate_manipulating)

    def acknowledge_fault(where: str = '') -> None:
        """'start' acknowledges a safety fault; wait until the module is back in a stable state."""
        ack = pilot.switch('start', 10.0)
        if not ack.accepted:
            raise MissionFailed(f'cycle {result.cycles + 1}: {where}fault not acknowledged: {ack.describe()}')
        pilot.spin_until(lambda: node.manipulation_state is not None
                         and node.manipulation_state.state in NEXT_PRIMITIVE, 10.0)

    def back_off_arms() -> Any:
        return back_off_arms_after_failed_grasps(pilot, config.step_timeout, progress,
                                                 f'cycle {result.cycles + 1}: ')

    def reapproach(why: str) -> None:
        """A pilot's recovery when every grasp of a cycle failed (the hands close on air or meet spokes: the
        estimate carried to the stance or the stance itself is off): back the arms off, walk back until the
        camera sees the valve, approach anew (fresh estimates, a new stance), then go on with the cycle."""
        result.reapproaches.append(f'cycle {result.cycles + 1}: {why}')
        state = node.manipulation_state
        if state is not None and state.state == 'fault':       # the last grasp ended in a safety stop
            result.faults.append(f'cycle {result.cycles + 1}, grasp: {state.reason}')
            acknowledge_fault('re-approach: ')
            state = node.manipulation_state
        if state is not None and state.state in ('reached', 'released'):
            state = back_off_arms()
        if state is None or state.state not in ('disengaged', 'idle'):
            raise MissionFailed(f'cycle {result.cycles + 1}: re-approach: arms not disengaged '
                                f'({state.state if state else "no state"})')
        camera_rate(10.0)
        progress('re-approach: backing off')
        walked = pilot.walk(-config.reapproach_backoff, 0.0, 0.0, timeout_sec=60.0)
        if walked is None or walked.state != 'done':
            raise MissionFailed(f'cycle {result.cycles + 1}: re-approach: backing off not done '
                                f'({walked.state + ": " + walked.reason if walked else "no answer"})')
        approach(rotate_step)
        wait_for_valve_data(observer.sim_time)
        camera_rate(config.camera_rate_manipulating)

    def turned() -> float:
        """Ground truth, for the report only [deg]."""
        return math.degrees((observer.valve_angle or angle0) - angle0)

    def module_turned() -> float:
        """What the module reports turned, measured by its hands on the rim [deg] (updated at each Release):
        what a pilot sees, so what decides how many cycles are still needed."""
        state = node.manipulation_state
        return math.degrees(state.angle_turned_measured) if state is not None else 0.0

    # A pilot's loop over Fig. 6: send the primitive that follows the module's stable state. A primitive that
    # could not finish returns the module to the state it was commanded from (a grasp blocked by a spoke ends
    # back in 'reached': retried, the module has learnt where the spoke is); a safety fault is acknowledged with
    # 'start' and the cycle goes on from where it stopped (a partial turn counts), a few times per mission.
    def commanded() -> float:
        """The module's Rotates completed, as commanded [deg] (reported beside the measured turn)."""
        state = node.manipulation_state
        return math.degrees(state.angle_turned) if state is not None else 0.0

    turned0, commanded0 = module_turned(), commanded()
    step = rotate_step
    grasp_attempts = 0
    last_grasp_failure = ''     # a fault acknowledged later clears the state's reason: kept for the report
    while module_turned() - turned0 < config.target_angle - 0.5:
        state = node.manipulation_state
        current = state.state if state is not None else ''
        primitive = NEXT_PRIMITIVE.get(current)
        if primitive is None:
            raise MissionFailed(f'cycle {result.cycles + 1}: manipulation_node in unexpected state {current!r}')
        if primitive == 'reach':
            remaining = config.target_angle - (module_turned() - turned0)
            step = min(rotate_step, max(remaining, 5.0))   # the last cycle turns what is left
            grasp_attempts = 0
        if primitive == 'grasp':
            grasp_attempts += 1
            if grasp_attempts > 1:
                result.grasp_retries += 1
            if grasp_attempts > config.grasp_retries + 1:
                if module_turned() - turned0 >= config.target_angle - ANGLE_TOLERANCE_DEG:
                    # Only a top-up was left and the valve is within the tolerance already: back off, stop.
                    result.faults.append(f'cycle {result.cycles + 1}: top-up grasp failed, stopped within '
                                         f'{ANGLE_TOLERANCE_DEG:g} deg of the target: {state.reason}')
                    back_off_arms()
                    break
                why = (f'no grasp after {grasp_attempts - 1} attempts: '
                       f'{last_grasp_failure or (state.reason if state else "")}')
                if len(result.reapproaches) < config.max_reapproaches:
                    reapproach(why)
                    grasp_attempts, last_grasp_failure = 0, ''
                    continue
                raise MissionFailed(f'cycle {result.cycles + 1}: {why}')
        # Reach plans the grasp for the coming turn, so it gets the angle too. (After a fault in Rotate the
        # module resumes in 'rotated' when the valve had turned, 'grasped' when not: the cycle goes on.)
        angle = math.radians(step) if primitive in ('reach', 'rotate') else 0.0
        outcome = pilot.command(primitive, angle)
        if outcome.accepted is False and outcome.state == 'fault':
            # A safety stop that came between reading the state and sending (the planner's fault is
            # asynchronous): the same recovery as a fault that ends a primitive.
            state = node.manipulation_state
        elif not outcome.accepted:
            raise MissionFailed(f'cycle {result.cycles + 1}: {outcome.describe()}')
        else:
            state = pilot.wait_for_state(set(NEXT_PRIMITIVE), config.step_timeout,
                                         progress=lambda: progress(primitive))
        if state is None:
            raise MissionFailed(f'cycle {result.cycles + 1}: {primitive} did not finish within '
                                f'{config.step_timeout:.0f} s')
        if state.state == 'disabled':
            raise MissionFailed(f'cycle {result.cycles + 1}: manipulation_node was stopped during {primitive}')
        if primitive == 'grasp' and state.state != 'grasped' and state.reason:
            last_grasp_failure = state.reason
        if state.state == 'fault':
            result.faults.append(f'cycle {result.cycles + 1}, {primitive}: {state.reason}')
            if len(result.faults) > config.max_faults:
                raise MissionFailed(f'cycle {result.cycles + 1}: {primitive} ended in fault: {state.reason} '
                                    f'({len(result.faults)} faults)')
            acknowledge_fault()
            continue
        if primitive == 'disengage' and state.state == 'disengaged':
            result.cycles += 1
            result.angle_turned_deg = turned()
            result.angle_commanded_deg = commanded() - commanded0
            result.angle_measured_deg = module_turned() - turned0
        if result.cycles > 3 * math.ceil(config.target_angle / rotate_step) + 2:
            raise MissionFailed(f'the valve turned only {turned():.1f} deg in {result.cycles} cycles')
    # The module's count is complete once the hands let go: finish the cycle like a pilot would.
    state = node.manipulation_state
    for primitive in ('release', 'disengage'):
        if state is not None and NEXT_PRIMITIVE.get(state.state) == primitive:
            if pilot.command(primitive, 0.0).accepted:
                state = pilot.wait_for_state(set(NEXT_PRIMITIVE), config.step_timeout,
                                             progress=lambda: progress(primitive))
            if state is not None and state.state == 'disengaged':
                result.cycles += 1
    result.angle_commanded_deg = commanded() - commanded0
    result.angle_measured_deg = module_turned() - turned0
    result.angle_turned_deg = turned()
    if config.progress and printer.live:
        print()         # end the live line


# --- command line -----------------------------------------------------------------------------------
#: help of every ScenarioConfig field as a CLI option (unit in brackets; argparse adds the default)
OPTION_HELP: dict[str, str] = {
    'valve_distance': 'valve centre from the robot start, horizontal [m]',
    'valve_bearing': 'direction of the valve seen from the start, left positive [deg]',
    'valve_height': 'valve centre above the ground [m] (0.6..1.0)',
    'valve_radius': 'rim radius [m] (0.08..0.25)',
    'valve_face_yaw': 'valve face turned away from the start direction [deg]',
    'friction': 'Coulomb friction torque of the valve joint [Nm]',
    'spring': 'torsional spring of the valve joint [Nm/rad]',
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
}


def add_arguments(parser: argparse.ArgumentParser, demo: bool) -> None:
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


def add_montecarlo_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--trials', type=int, default=20, help='randomised missions to run [-] (default: %(default)s)')
    parser.add_argument('--seed', type=int, default=7, help='seed of the randomisation [-] (default: %(default)s)')
    parser.add_argument('--target-angle', type=float, default=90.0,
                        help='valve opening per trial [deg] (default: %(default)s)')
    parser.add_argument('--processes', action='store_true',
                        help='every node as its own process (default: composed in this one)')
    parser.add_argument('--record', action=argparse.BooleanOptionalAction, default=False,
                        help='record each trial to bags/montecarlo_<seed>_<k>/')
    parser.add_argument('--output', type=str, default='', help='write the JSON here too [path] (default: none)')


def montecarlo_configs(trials: int, seed: int, target_angle: float) -> list[ScenarioConfig]:
    """Randomised missions: distance 1-2 m, bearing +-30 deg, height 0.6-1.0 m, radius 0.1-0.2 m,
    friction 0.5-3 Nm."""
    rng = np.random.default_rng(seed)
    configs = []
    for k in range(trials):
        configs.append(ScenarioConfig(
            valve_distance=float(rng.uniform(1.0, 2.0)), valve_bearing=float(rng.uniform(-30.0, 30.0)),
            valve_height=float(rng.uniform(0.6, 1.0)), valve_radius=float(rng.uniform(0.1, 0.2)),
            friction=float(rng.uniform(0.5, 3.0)), target_angle=target_angle,
            rotate_step=min(ScenarioConfig.rotate_step, target_angle), seed=int(seed * 1000 + k), progress=False, plots=False,
            run_name=f'montecarlo_{seed}_{k:03d}'))
    return configs


def run_from_args(args: argparse.Namespace) -> int:
    if args.tool == 'montecarlo':
        results = []
        # A domain per trial, unless the user chose one ($ROS_DOMAIN_ID).
        own_domains = not os.environ.get('ROS_DOMAIN_ID', '').strip()
        for k, config in enumerate(montecarlo_configs(args.trials, args.seed, args.target_angle)):
            config.processes = args.processes
            config.record = args.record
            if own_domains:
                config.domain_id = trial_domain(k)
            r = run_mission(config)
            results.append(r)
            print(json.dumps({'trial': len(results), 'success': r.success, 'reason': r.failure_reason,
                              'angle_deg': round(r.angle_turned_deg, 1), 'wall_s': round(r.wall_time, 1)}),
                  flush=True)
        report = montecarlo_report(results)
        text = json.dumps(report, indent=2, default=float)
        print(text)
        if args.output:
            Path(args.output).write_text(text)
        return 0
    fields = {k: getattr(args, k) for k in asdict(ScenarioConfig())}
    config = ScenarioConfig(**fields)
    result = run_mission(config)
    summary = json.dumps(asdict(result), indent=2, default=float)
    print(summary)
    if args.summary:
        Path(args.summary).write_text(summary)
    if not result.success:
        print(f'MISSION FAILED: {result.failure_reason or "valve not turned far enough"}', file=sys.stderr)
        return 1
    return 0


def montecarlo_report(results: list[MissionResult]) -> dict[str, Any]:
    ok = [r for r in results if r.success]
    return {
        'trials': len(results),
        'success_rate': len(ok) / len(results) if results else 0.0,
        'time_per_trial_s': {'median': float(np.median([r.wall_time for r in results])) if results else None,
                             'max': float(max((r.wall_time for r in results), default=0.0))},
        'angle_error_deg': {'median': float(np.median([abs(r.angle_turned_deg - r.target_angle_deg)
                                                       for r in results])) if results else None},
        'peak_force_hand_y_N': float(max((max(r.peak_force_hand_y.values(), default=0.0) for r in results),
                                         default=0.0)),
        'peak_force_hand_z_N': float(max((max(r.peak_force_hand_z.values(), default=0.0) for r in results),
                                         default=0.0)),
        'failures': [{'trial': k, 'reason': r.failure_reason, 'config': r.config}
                     for k, r in enumerate(results) if not r.success],
    }
