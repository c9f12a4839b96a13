"""SIGKILL one node mid-mission under the scenario runner (``coman-valve scenario --processes``). Prints JSON.

For each node (perception, walking, manipulation, impedance planner, recorder) one short mission (60 deg, valve
0.9 m away so the walk is short, lockstep) runs as a subprocess, exactly as a user starts it; this benchmark
watches the public topics and SIGKILLs the node's process at the chosen phase:

* walking_node: mid-walk (a base step executing, the base >= ``--walk-kill-distance`` from its start);
* all others: mid-Rotate while grasping (manipulation state 'rotating', >= ``--rotate-kill-deg`` turned).

Then, over the runner's ``after_death`` window (the other nodes keep running ``--after-death`` s of sim time
before the runner stops them), from the simulated state (/coman/joint_states: the simulator's exact joint
state, no noise) and ground truth (/coman/sim/ground_truth/*, read by this benchmark only):

* arm joint drift from the posture at the kill [rad] and peak arm joint speed [rad/s], over the whole window
  and over its last 1 s (still at the end?), valve motion [deg], base motion [m] (and when it last moved);
* the watchdog statuses the sim published (/coman/sim/watchdog), the manipulation / walking states seen;
* the runner: its failure line on stderr (wall s after the kill), exit code, ``failure_reason`` and
  ``dead_nodes`` of summary.json, wall s from the kill to its exit, its node processes still alive after it
  exited (orphans; killed by this benchmark if any);
* the bag under ``--bags-dir``: opened with the project's reader (strict first; if that fails, recovered
  with recover_bag), messages per key topic.

Usage: .venv/bin/python test/benchmarks/bench_scenario_kill.py [--nodes walking_node,...] [--after-death 5]
(~2 min per node on 2 cores)
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from coman_valve_ros.testing.proc_tree import alive, descendants, find_node, interrupt_then_kill
from coman_valve_ros.testing.ros_harness import isolate_dds

DOMAIN = isolate_dds()   # this process and the runner's processes: a DDS domain of their own

NODES = ('perception_node', 'walking_node', 'manipulation_node', 'impedance_planner_node', 'recorder_node')
REPO = Path(__file__).resolve().parents[2]
KEY_TOPICS = ('/coman/joint_states', '/coman/joint_impedance_cmd', '/coman/manipulation/state',
              '/coman/sim/watchdog', '/coman/walk/state', '/coman/base/step', '/coman/valve/data',
              '/coman/impedance/state', '/clock')


class Monitor:
    """The benchmark's own rclpy node (private context, own thread): samples of the state after the kill."""

    def __init__(self) -> None:
        import rclpy
        from geometry_msgs.msg import PoseStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String

        from coman_valve_msgs.msg import BaseStepStatus, ManipulationState, ValveGroundTruth, WalkingState
        from coman_valve_ros import names

        self.lock = threading.Lock()
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('bench_scenario_kill', context=self.context)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.arm_names = [*names.LEFT_ARM_JOINTS, *names.RIGHT_ARM_JOINTS]
        self._arm_ix: list[int] | None = None
        self.joints: list[tuple[float, np.ndarray, np.ndarray, float]] = []  # sim t, arm q [rad], qd [rad/s], wall
        self.base: list[tuple[float, float, float]] = []               # sim t, x, y [m] (ground truth)
        self.valve: list[tuple[float, float]] = []                     # sim t, angle [rad] (ground truth)
        self.watchdog: list[tuple[float, str, float]] = []             # sim t (last seen), status, wall
        self.manipulation: list[tuple[float, str, float]] = []         # sim t, state, rotate_progress
        self.walking: list[tuple[float, str]] = []
        self.step_status: list[tuple[float, int, int]] = []            # sim t, step id, status
        self.sim_time = 0.0
        self.last_joints_wall = 0.0
        self.recording = False     # keep joint samples only from shortly before the kill on (memory)
        n = self.node
        n.create_subscription(JointState, names.JOINT_STATES, self._on_joints, qos_profile_sensor_data)
        n.create_subscription(PoseStamped, names.GROUND_TRUTH_BASE, self._on_base, 10)
        n.create_subscription(ValveGroundTruth, names.GROUND_TRUTH_VALVE, self._on_valve, 10)
        n.create_subscription(String, names.SIM_WATCHDOG, self._on_watchdog, latched)
        n.create_subscription(ManipulationState, names.MANIPULATION_STATE, self._on_manipulation, latched)
        n.create_subscription(WalkingState, names.WALK_STATE, self._on_walking, latched)
        n.create_subscription(BaseStepStatus, names.BASE_STEP_STATUS, self._on_step, 10)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(n)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        import traceback

        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.1)
            except Exception:  # noqa: BLE001 - said, and the monitor keeps listening
                if self.context.ok():
                    traceback.print_exc()

    @staticmethod
    def _t(msg: Any) -> float:
        return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9

    def _on_joints(self, msg: Any) -> None:
        t = self._t(msg)
        self.sim_time = max(self.sim_time, t)
        self.last_joints_wall = time.monotonic()
        if not self.recording:
            return
        if self._arm_ix is None:
            self._arm_ix = [list(msg.name).index(j) for j in self.arm_names]
        q = np.asarray(msg.position)[self._arm_ix]
        qd = np.asarray(msg.velocity)[self._arm_ix]
        with self.lock:
            self.joints.append((t, q, qd, time.monotonic()))

    def _on_base(self, msg: Any) -> None:
        with self.lock:
            self.base.append((self._t(msg), msg.pose.position.x, msg.pose.position.y))

    def _on_valve(self, msg: Any) -> None:
        with self.lock:
            self.valve.append((self._t(msg), msg.angle))

    def _on_watchdog(self, msg: Any) -> None:
        with self.lock:
            self.watchdog.append((self.sim_time, msg.data, time.monotonic()))

    def _on_manipulation(self, msg: Any) -> None:
        with self.lock:
            self.manipulation.append((self._t(msg), msg.state, msg.rotate_progress))

    def _on_walking(self, msg: Any) -> None:
        with self.lock:
            self.walking.append((self._t(msg), msg.state))

    def _on_step(self, msg: Any) -> None:
        with self.lock:
            self.step_status.append((self._t(msg), msg.step_id, msg.status))

    def clear(self) -> None:
        with self.lock:
            for series in (self.joints, self.base, self.valve, self.watchdog, self.manipulation, self.walking,
                           self.step_status):
                series.clear()
        self.sim_time = 0.0
        self.recording = False
        self._arm_ix = None

    def close(self) -> None:
        import rclpy
        rclpy.try_shutdown(context=self.context)    # ends the spin loop
        self.thread.join(timeout=5.0)
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()


def kill_phase_reached(mon: Monitor, victim: str, args: argparse.Namespace) -> bool:
    with mon.lock:
        if victim == 'walking_node':
            if not mon.base or not mon.step_status or mon.step_status[-1][2] != 1:   # EXECUTING
                return False
            (_, x0, y0), (_, x, y) = mon.base[0], mon.base[-1]
            return math.hypot(x - x0, y - y0) >= args.walk_kill_distance
        if not mon.manipulation:
            return False
        _, state, progress = mon.manipulation[-1]
        return state == 'rotating' and progress >= math.radians(args.rotate_kill_deg)


def window_stats(mon: Monitor, t_kill: float, wall_kill: float) -> dict[str, Any]:
    """Arm / valve / base motion from the kill on (sim time)."""
    with mon.lock:
        joints = [s for s in mon.joints if s[0] >= t_kill]
        base = [s for s in mon.base if s[0] >= t_kill - 0.05]
        valve = [s for s in mon.valve if s[0] >= t_kill - 0.05]
        before = [w for t, w, _ in mon.watchdog if t < t_kill]
        watchdog = [w for t, w, _ in mon.watchdog if t >= t_kill]
        trips = [(t, wall) for t, w, wall in mon.watchdog if t >= t_kill and w.startswith('tripped')]
        manip = [(t, s, p) for t, s, p in mon.manipulation if t >= t_kill]
        walking = [(t, s) for t, s in mon.walking if t >= t_kill]
    out: dict[str, Any] = {'samples': len(joints)}
    if not joints:
        return out
    t = np.array([s[0] for s in joints])
    q = np.array([s[1] for s in joints])
    qd = np.array([s[2] for s in joints])
    last = t >= t[-1] - 1.0
    later = t >= t_kill + 0.5      # the motion under way at the kill has had 0.5 s to stop
    out.update({
        'sim_s_observed_after_kill': round(float(t[-1] - t_kill), 3),
        'arm_drift_max_rad': round(float(np.abs(q - q[0]).max()), 4),
        'arm_speed_max_rad_s': round(float(np.abs(qd).max()), 4),
        'arm_speed_max_from_0.5s_rad_s': round(float(np.abs(qd[later]).max()), 4) if later.any() else None,
        'arm_drift_last_1s_rad': round(float(np.abs(q[last] - q[last][0]).max()), 5),
        'arm_speed_last_1s_max_rad_s': round(float(np.abs(qd[last]).max()), 5),
    })
    if valve:
        a = np.array([v[1] for v in valve])
        tv = np.array([v[0] for v in valve])
        lv = tv >= tv[-1] - 1.0
        out['valve_turned_after_kill_deg'] = round(math.degrees(a[-1] - a[0]), 3)
        out['valve_moved_last_1s_deg'] = round(math.degrees(float(np.ptp(a[lv]))), 4)
    if len(base) >= 2:
        b = np.array([[s[1], s[2]] for s in base])
        tb = np.array([s[0] for s in base])
        step = np.linalg.norm(np.diff(b, axis=0), axis=1)
        speed = step / np.maximum(np.diff(tb), 1e-9)
        moving = np.nonzero(speed > 1e-3)[0]       # > 1 mm/s
        out['base_moved_after_kill_m'] = round(float(np.linalg.norm(b[-1] - b[0])), 4)
        out['base_last_moving_sim_s_after_kill'] = (round(float(tb[moving[-1] + 1] - t_kill), 3)
                                                    if len(moving) else 0.0)
        out['base_speed_last_1s_max_m_s'] = round(float(speed[tb[1:] >= tb[-1] - 1.0].max()), 5)
    out['watchdog_status_at_kill'] = before[-1] if before else None
    if trips:   # the sim's status line carries the exact trip time; this is when it reached us
        out['watchdog_trip_seen_wall_s_after_kill'] = round(trips[0][1] - wall_kill, 3)
    wall = np.array([s[3] for s in joints])
    if len(wall) > 1:
        # Lockstep: the sim waits for the planner's answer; a dead planner stalls it for lockstep_timeout.
        out['sim_longest_stall_wall_s'] = round(float(np.diff(wall).max()), 3)
        out['sim_rtf_after_kill'] = round(float((t[-1] - t[0]) / max(wall[-1] - wall[0], 1e-9)), 3)
    out['watchdog_statuses_after_kill'] = list(dict.fromkeys(watchdog))
    out['manipulation_states_after_kill'] = list(dict.fromkeys(s for _, s, _ in manip))
    if manip:
        out['rotate_progress_last_deg'] = round(math.degrees(manip[-1][2]), 2)
    out['walking_states_after_kill'] = list(dict.fromkeys(s for _, s in walking))
    return out


def bag_report(bag: Path) -> dict[str, Any]:
    """Open the bag with the project's reader: strict; if that fails, recover it and read the copy."""
    from coman_valve_ros.recording import BagReader, recover_bag

    out: dict[str, Any] = {'path': str(bag)}
    try:
        summary = BagReader(bag).summary()
        out['strict_read'] = 'ok'
        out['complete'] = summary.complete
    except Exception as exc:  # noqa: BLE001 - reported
        out['strict_read'] = f'{type(exc).__name__}: {exc}'
        report = recover_bag(bag, bag.with_name(bag.name + '_recovered'))
        out['recovered_to'] = str(report.output)
        out['recovery_problems'] = [str(p) for p in report.problems]
        summary = BagReader(report.output).summary()
        out['complete'] = summary.complete
    out['messages'] = summary.message_count
    out['span_s'] = (round((summary.end_ns - summary.start_ns) * 1e-9, 2)
                     if summary.start_ns is not None else 0.0)
    out['per_topic'] = {t: summary.topics[t].count if t in summary.topics else 0 for t in KEY_TOPICS}
    return out


def report_after_kill(out: dict[str, Any], mon: Monitor, t_kill: float, wall_kill: float,
                      stderr_lines: list[tuple[float, str]], reader: threading.Thread, procs: dict[int, str],
                      bag: Path) -> None:
    """Fill ``out`` with what followed the kill: exit and notice times, the runner's notes, the sim after the
    kill, orphans (killed here), the mission summary and the bag's state."""
    out['runner_exit_wall_s_after_kill'] = round(time.monotonic() - wall_kill, 2)
    out['sim_last_joint_states_wall_s_after_kill'] = round(mon.last_joints_wall - wall_kill, 2)
    reader.join(timeout=5.0)
    noticed = [(t, line) for t, line in stderr_lines if t >= wall_kill and 'MISSION FAILED' in line]
    out['runner_failure_line'] = noticed[0][1] if noticed else None
    out['runner_noticed_wall_s_after_kill'] = round(noticed[0][0] - wall_kill, 3) if noticed else None
    # The runner's own notes after the kill (e.g. a node that needed SIGKILL), with wall s after the kill.
    out['runner_notes'] = [f'{t - wall_kill:.1f} s: {line}' for t, line in stderr_lines
                           if t >= wall_kill and line.startswith('scenario:')]
    out['after_kill'] = window_stats(mon, t_kill, wall_kill)
    time.sleep(1.0)   # let reparented children be reaped before counting orphans
    orphans = {p: c for p, c in procs.items() if alive(p)}
    out['orphans_after_exit'] = sorted(c.split()[1].rsplit('/', 1)[-1] if len(c.split()) > 1 else c
                                       for c in orphans.values())
    for p in orphans:
        os.kill(p, signal.SIGKILL)
    summary_path = bag / 'summary.json'
    if summary_path.is_file():
        summary = json.loads(summary_path.read_text())
        out['summary'] = {k: summary.get(k) for k in ('success', 'failure_reason', 'dead_nodes', 'sim_time',
                                                      'wall_time', 'angle_turned_deg')}
    else:
        out['summary'] = None
    try:
        out['bag'] = bag_report(bag)
    except Exception as exc:  # noqa: BLE001 - reported: the bag is unreadable
        out['bag'] = {'error': f'{type(exc).__name__}: {exc}'}


def run_case(victim: str, args: argparse.Namespace, mon: Monitor) -> dict[str, Any]:
    run_name = f'bench_kill_{victim}_{time.strftime("%Y%m%d_%H%M%S")}'   # the recorder refuses existing bags
    bags = Path(args.bags_dir).resolve()
    cmd = [str(Path(sys.executable).parent / 'coman-valve'), 'scenario', '--processes', '--no-progress', '--no-plots',
           '--target-angle', str(args.target_angle), '--valve-distance', str(args.valve_distance),
           '--after-death', str(args.after_death), '--bags-dir', str(bags), '--run-name', run_name,
           '--mission-timeout', str(args.mission_timeout)]
    mon.clear()
    wall0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=REPO)
    stderr_lines: list[tuple[float, str]] = []

    def read_stderr() -> None:
        for line in proc.stderr:
            stderr_lines.append((time.monotonic(), line.rstrip()))

    reader = threading.Thread(target=read_stderr, daemon=True)
    reader.start()
    out: dict[str, Any] = {'node': victim}
    procs: dict[int, str] = {}
    try:
        deadline = wall0 + args.kill_timeout
        while not kill_phase_reached(mon, victim, args):
            if proc.poll() is not None or time.monotonic() > deadline:
                out['error'] = (f'kill phase not reached (runner exit code {proc.poll()}, '
                                f'{time.monotonic() - wall0:.0f} s wall)')
                return out
            procs.update(descendants(proc.pid))
            time.sleep(0.01)
        mon.recording = True
        procs.update(descendants(proc.pid))
        pid = find_node(proc.pid, victim)
        if pid is None:
            out['error'] = f'no {victim} process under the runner (pid {proc.pid})'
            return out
        t_kill, wall_kill = mon.sim_time, time.monotonic()
        with mon.lock:
            out['phase_at_kill'] = (mon.manipulation[-1][1:] if mon.manipulation else None,
                                    mon.walking[-1][1] if mon.walking else None)
        os.kill(pid, signal.SIGKILL)
        out['killed_at_sim_s'] = round(t_kill, 3)
        out['killed_at_wall_s'] = round(wall_kill - wall0, 1)
        try:
            rc = proc.wait(timeout=args.exit_timeout)
            out['runner_exit_code'] = rc
        except subprocess.TimeoutExpired:
            out['runner_exit_code'] = None
            out['runner_hung'] = f'no exit within {args.exit_timeout:.0f} s of the kill'
            interrupt_then_kill(proc)
        report_after_kill(out, mon, t_kill, wall_kill, stderr_lines, reader, procs, bags / run_name)
        return out
    finally:
        interrupt_then_kill(proc)    # aborted: let the runner stop its nodes, then make sure
        procs.update(descendants(proc.pid))
        for p in procs:
            if alive(p):
                os.kill(p, signal.SIGKILL)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--nodes', default=','.join(NODES))
    ap.add_argument('--target-angle', type=float, default=60.0, help='[deg]')
    ap.add_argument('--valve-distance', type=float, default=0.9, help='[m] from the start (short walk)')
    ap.add_argument('--after-death', type=float, default=5.0, help='[s sim] runner keeps the others running')
    ap.add_argument('--walk-kill-distance', type=float, default=0.15, help='[m] base travelled before the kill')
    ap.add_argument('--rotate-kill-deg', type=float, default=20.0, help='[deg] of the Rotate before the kill')
    ap.add_argument('--bags-dir', default=str(REPO / 'bags'))
    ap.add_argument('--kill-timeout', type=float, default=300.0, help='[s wall] to reach the kill phase')
    ap.add_argument('--exit-timeout', type=float, default=120.0, help='[s wall] for the runner to exit')
    ap.add_argument('--mission-timeout', type=float, default=600.0, help='[s wall] passed to the runner')
    args = ap.parse_args()
    # SIGTERM (timeout, a CI runner) ends like Ctrl-C: the finally clauses stop the runner and its nodes.
    def on_term(*_: Any) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    runs = []
    for victim in args.nodes.split(','):
        # A fresh DDS participant per mission: one kept across missions once missed a whole mission's
        # ManipulationState (1 run in 3; discovery of the new nodes' writers).
        mon = Monitor()
        try:
            load = os.getloadavg()[0]
            r = run_case(victim.strip(), args, mon)
            r['load_avg_1min_at_start'] = round(load, 2)
            runs.append(r)
            print(json.dumps(r), file=sys.stderr, flush=True)
        finally:
            mon.close()
    print(json.dumps({'domain_id': DOMAIN, 'load_avg_1min_end': os.getloadavg()[0], 'runs': runs}, indent=1))


if __name__ == '__main__':
    main()
