"""Benchmark: what the five robot nodes cost the machine when nothing is commanded. Prints one JSON object.

The nodes start as a user starts them, each its own process from its console script with its config file
(``<venv>/bin/<node> --ros-args --params-file config/<x>.yaml``): sim_node, perception_node, walking_node,
manipulation_node, impedance_planner_node, in a DDS domain of their own on localhost only. Once every node is
in the ROS graph, joint_states flow and walking_node has published its state (the robot stands), this process
drops its subscriptions to them (it adds no reader to any stream but the 1 Hz /diagnostics) and waits
``--warmup`` seconds. Then it reads each node's CPU time (utime + stime of /proc/<pid>/stat: all its threads,
plus any child process) over ``--seconds`` wall seconds. The camera runs at its configured rate; no command
is sent.

``cores`` = CPU seconds per wall second of each node (1.0 = one core fully busy); ``total`` = their sum.
``targets`` are the idle budgets of issue 19; ``within_targets`` is true when every listed node (and the
total) is at or below its target. With ``--repeat N`` the window is measured N times back to back: ``cores``
and ``total`` are then the per-node medians and ``windows`` lists every window.
``sim_joint_states_per_wall_s`` (sim_node's /diagnostics; nominal = its joint_states_rate, 500 Hz) says
whether the sim kept real time: well below it, the machine was too loaded and every figure is an
underestimate.

  .venv/bin/python test/benchmarks/bench_idle_graph.py [--warmup 15] [--seconds 10] [--repeat 1]
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from coman_valve_ros.testing.proc_tree import alive, descendants
from coman_valve_ros.tools.mission.launcher import terminate_with_parent

REPO = Path(__file__).resolve().parents[2]
#: node executable -> its config file (config/<x>.yaml), in start order
NODES = {'sim_node': 'sim.yaml', 'perception_node': 'perception.yaml', 'walking_node': 'walking.yaml',
         'manipulation_node': 'manipulation.yaml', 'impedance_planner_node': 'impedance.yaml'}
#: idle budgets [cores] (issue 19)
TARGETS = {'walking_node': 0.05, 'manipulation_node': 0.05, 'impedance_planner_node': 0.1, 'total': 1.2}
READY_TIMEOUT = 120.0   # [s wall] from start until every node is up and joint_states flow
STOP_TIMEOUT = 10.0     # [s wall] from SIGINT to SIGTERM, and again from SIGTERM to SIGKILL


def start_nodes(log_dir: Path) -> dict[str, subprocess.Popen]:
    """Start every node of :data:`NODES` from the console script next to this interpreter; stdout and
    stderr go to ``log_dir/<node>.log``."""
    bindir = Path(sys.executable).parent
    procs: dict[str, subprocess.Popen] = {}
    for name, config in NODES.items():
        cmd = [str(bindir / name), '--ros-args', '--params-file', str(REPO / 'config' / config)]
        with open(log_dir / f'{name}.log', 'w') as log:     # the child keeps its own copy of the descriptor
            procs[name] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=REPO,
                                           env=dict(os.environ), preexec_fn=terminate_with_parent)
    return procs


def stop_nodes(procs: dict[str, subprocess.Popen]) -> dict[str, int | None]:
    """SIGINT every node at once, then SIGTERM and finally SIGKILL what is left, each after
    :data:`STOP_TIMEOUT`; returns the exit codes."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        running = [p for p in procs.values() if p.poll() is None]
        if not running:
            break
        for proc in running:
            proc.send_signal(sig)
        deadline = time.monotonic() + STOP_TIMEOUT
        for proc in running:
            try:
                proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
    return {name: proc.poll() for name, proc in procs.items()}


def _cpu_seconds_of(pid: int) -> float:
    """utime + stime [s] of one process (all its threads) so far; 0 when it is gone."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def cpu_seconds(pid: int) -> float:
    """CPU time [s] of ``pid`` and of its live descendants so far. The console script re-executes Python in
    place (same pid, the rclpy wheels' bootstrap), so ``pid`` is the node's own interpreter."""
    return sum(_cpu_seconds_of(p) for p in (pid, *descendants(pid)))


def _dead(procs: dict[str, subprocess.Popen]) -> list[str]:
    return sorted(name for name, proc in procs.items() if proc.poll() is not None)


class Probe:
    """This process's own ROS node: waits for the graph to be ready, then reads only /diagnostics (1 Hz) to
    report the sim's joint_states rate per wall second (a sim that falls behind real time would make every
    figure an underestimate)."""

    def __init__(self) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from coman_valve_ros.nodes.qos import LATCHED
        from sensor_msgs.msg import JointState

        from coman_valve_msgs.msg import WalkingState
        from coman_valve_ros import names

        self._rclpy = rclpy
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.node = rclpy.create_node('idle_graph_probe', context=self.context)
        self.executor.add_node(self.node)
        self.seen: set[str] = set()
        self.sim_ticks_per_s: list[float] = []
        self.recording = False
        self._startup_subscriptions = [
            self.node.create_subscription(JointState, names.JOINT_STATES, lambda _m: self.seen.add('joint_states'),
                                          10),
            self.node.create_subscription(WalkingState, names.WALK_STATE, lambda _m: self.seen.add('walking_state'),
                                          LATCHED)]
        self.node.create_subscription(DiagnosticArray, names.DIAGNOSTICS, self._on_diagnostics, 10)

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            if self.recording and status.name.startswith('sim_node'):
                values = {kv.key: kv.value for kv in status.values}
                if 'ticks_per_s' in values:
                    self.sim_ticks_per_s.append(float(values['ticks_per_s']))

    def wait_ready(self, procs: dict[str, subprocess.Popen], timeout: float = READY_TIMEOUT) -> float:
        """Spin until every node of :data:`NODES` is in the graph and a joint_states message and a walking
        state arrived; then drop those two subscriptions (the measurement must not add a reader to them).
        Returns the wall time it took [s]; raises RuntimeError when a node died or the wait ran out."""
        start = time.monotonic()
        while True:
            self.executor.spin_once(timeout_sec=0.1)
            missing = set(NODES) - set(self.node.get_node_names())
            if not missing and {'joint_states', 'walking_state'} <= self.seen:
                break
            if _dead(procs):
                raise RuntimeError(f'node(s) exited during start-up: {_dead(procs)}')
            if time.monotonic() - start > timeout:
                raise RuntimeError(f'not ready after {timeout:g} s: nodes missing {sorted(missing)}, '
                                   f'received {sorted(self.seen)}')
        for subscription in self._startup_subscriptions:
            self.node.destroy_subscription(subscription)
        return time.monotonic() - start

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.executor.spin_once(timeout_sec=min(0.1, left))

    def close(self) -> None:
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self.executor.shutdown()
        self._rclpy.try_shutdown(context=self.context)


def measure_window(procs: dict[str, subprocess.Popen], probe: Probe, seconds: float) -> dict[str, Any]:
    """Cores used by each node over ``seconds`` wall seconds, and their total."""
    pids = {name: proc.pid for name, proc in procs.items()}
    before = {name: cpu_seconds(pid) for name, pid in pids.items()}
    wall_start = time.monotonic()
    probe.spin_for(seconds)
    wall = time.monotonic() - wall_start
    cores = {name: round((cpu_seconds(pid) - before[name]) / wall, 4) for name, pid in pids.items()}
    if _dead(procs):
        raise RuntimeError(f'node(s) exited during the measurement: {_dead(procs)}')
    return {'wall_s': round(wall, 2), 'cores': cores, 'total': round(sum(cores.values()), 4)}


def within_targets(cores: dict[str, float], total: float) -> bool:
    """True when every node with a target, and the total, is at or below its target."""
    measured = {**cores, 'total': total}
    return all(measured[name] <= limit for name, limit in TARGETS.items())


def summarize(windows: list[dict[str, Any]], seconds: float, warmup: float, ready_s: float) -> dict[str, Any]:
    """The JSON result: one window as it is, several as per-node medians (and the windows)."""
    cores = {name: round(statistics.median(w['cores'][name] for w in windows), 4) for name in NODES}
    total = round(statistics.median(w['total'] for w in windows), 4)
    out: dict[str, Any] = {'benchmark': 'bench_idle_graph', 'seconds': seconds, 'warmup_s': warmup,
                           'ready_after_s': round(ready_s, 1), 'cores': cores, 'total': total,
                           'targets': dict(TARGETS), 'within_targets': within_targets(cores, total),
                           'load_average_1min': round(os.getloadavg()[0], 2), 'cpus': os.cpu_count()}
    if len(windows) > 1:
        out['windows'] = windows
    return out


def run(warmup: float, seconds: float, repeat: int) -> dict[str, Any]:
    """Start the nodes, wait until they are ready, warm up, measure ``repeat`` windows, stop the nodes."""
    from coman_valve_ros.testing.ros_harness import isolate_dds

    isolate_dds()
    log_dir = Path(tempfile.mkdtemp(prefix='bench_idle_graph_'))
    procs = start_nodes(log_dir)
    probe = None
    try:
        probe = Probe()
        ready_s = probe.wait_ready(procs)
        probe.spin_for(warmup)
        probe.recording = True
        windows = [measure_window(procs, probe, seconds) for _ in range(repeat)]
    except RuntimeError as exc:
        raise RuntimeError(f'{exc} (node logs in {log_dir})') from exc
    finally:
        if probe is not None:
            probe.close()
        spawned = [pid for proc in procs.values() for pid in (proc.pid, *descendants(proc.pid))]
        exit_codes = stop_nodes(procs)
    leftovers = [pid for pid in spawned if alive(pid)]
    out = summarize(windows, seconds, warmup, ready_s)
    ticks = probe.sim_ticks_per_s
    out.update({'sim_joint_states_per_wall_s': round(statistics.mean(ticks), 1) if ticks else None,
                'exit_codes': exit_codes, 'orphans': leftovers, 'logs': str(log_dir)})
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--warmup', type=float, default=15.0,
                        help='[s wall] wait after the nodes are up before measuring')
    parser.add_argument('--seconds', type=float, default=10.0, help='[s wall] length of one measurement window')
    parser.add_argument('--repeat', type=int, default=1, help='measurement windows, back to back')
    args = parser.parse_args()
    if args.seconds <= 0 or args.warmup < 0 or args.repeat < 1:
        parser.error('--seconds must be > 0, --warmup >= 0 and --repeat >= 1')
    sys.stdout.flush()
    stdout = os.dup(1)
    os.dup2(2, 1)          # C-level prints of rclpy away from the JSON
    try:
        out = run(args.warmup, args.seconds, args.repeat)
    finally:
        sys.stdout.flush()
        os.dup2(stdout, 1)
    print(json.dumps(out))


if __name__ == '__main__':
    main()
