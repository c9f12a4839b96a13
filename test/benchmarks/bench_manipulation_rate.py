"""Benchmark: can the manipulation + impedance planner path run at 1 kHz? Prints JSON.

1. Pure per-call cost (this Python process): PhaseMotion.step (the manipulation node's per-tick work: quintic or
   arc sample + clamped CLIK for both arms) in Reach and Rotate, and ImpedanceLoop.cycle (the planner node's
   per-joint_states work: Eqs. (1)-(8), realized stiffness, safety; fed a 33-joint joint_states sample as the
   node passes it) for both mappings. Budget: 1000 us. ``cpu_mean_us`` = CPU time of this thread per call
   (what other load on the machine inflates least; the wall-clock median and p99 are reported too).
2. Through ROS, in one process (SingleThreadedExecutor): a fake robot publishes /clock + joint_states every
   1 ms of sim time as fast as the graph answers; manipulation_node streams at control_rate = 1000 Hz (Reach),
   impedance_planner_node answers every joint_states. Reported: sim ms processed per wall second (>= 1000 means
   the pair sustains 1 kHz in real time), ArmTargets and commands per sim second.
3. With ``--processes S``: the nodes as separate processes (their console scripts, each spinning its own
   EventsExecutor as ``ros2 run`` starts them), in real time for S wall seconds, against ``--robot sim`` (the
   real sim_node paced at real_time_factor 1.0, joint_states_rate 1000, camera off unless ``--camera``) and/or
   ``--robot fake`` (this process publishes /clock, 33-joint joint_states and both wrenches every 1 ms of
   wall time); see :func:`separate_processes` for what is counted and how. Reported per wall second:
   joint_states (ticks), ArmTargets, commands; the fraction of ticks answered within the tick; command age
   [ticks] and latency [us] median / p99; CPU % of each process (100 = one core) and CPU us per tick; the
   1-minute load average (other processes on the machine make every real-time number pessimistic) and the
   machine's CPU time split over the window (``host_cpu_percent``; ``steal`` = time the hypervisor ran other
   guests while this VM wanted the CPU); with ``--robot sim`` also the fraction answered per 1 s window against
   that window's steal, and its mean over the windows without any (see :func:`_by_steal`).
   ``--rate`` sets the robot's joint_states rate and control_rate together (default 1000 Hz); ``--priority``
   raises this session's scheduler priority over other users' work, ``--nice manipulation_node=10`` starts a node
   at a lower priority, ``--pin sim_node=0`` runs a node on one CPU (see :func:`separate_processes`);
   ``--composed`` runs manipulation_node and impedance_planner_node composed in one process
   (``control_container``).

  .venv/bin/python test/benchmarks/bench_manipulation_rate.py [--calls 2000] [--ticks 2000]
  .venv/bin/python test/benchmarks/bench_manipulation_rate.py --only-processes --processes 10 [--robot sim]
  .venv/bin/python test/benchmarks/bench_manipulation_rate.py --only-processes --processes 10 --robot sim --composed
"""
from __future__ import annotations

import argparse
import json
import math
import os
import struct
import sys
import time
from pathlib import Path

import numpy as np


def pure(n: int) -> dict:
    from coman_valve_ros.core.kinematics import ARMS, DualArmKinematics
    from coman_valve_ros.core.impedance import ImpedanceConfig
    from coman_valve_ros.manipulation.impedance_loop import K_JOINT_MAX, K_JOINT_MIN, ImpedanceLoop, Targets
    from coman_valve_ros.manipulation.motion import ARM_JOINT_NAMES, MotionConfig, MotionPlanner, ValveEstimate
    from coman_valve_ros.manipulation.state_machine import State
    from coman_valve_ros.simulation.world import DEFAULT_POSTURE

    R = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    valve = ValveEstimate(np.array([0.30, 0.0, 0.0]), R, 0.15)
    q0 = np.array([DEFAULT_POSTURE[j] for j in ARM_JOINT_NAMES])
    mp = MotionPlanner(MotionConfig(arc_centering=2.0 / 3.0))
    out = {}

    def stats(ts: list[float], cpu: float | None = None) -> dict:
        a = np.array(ts) * 1e6
        out = {'median_us': round(float(np.median(a)), 1), 'p99_us': round(float(np.percentile(a, 99)), 1)}
        if cpu is not None:      # CPU time of this thread per call: what load on the machine does not inflate
            out['cpu_mean_us'] = round(cpu / len(ts) * 1e6, 1)
        return out

    reach = mp.plan(State.REACHING, q0, None, valve, math.pi / 2)
    ts, t, c0 = [], 0.0, time.thread_time()
    for _ in range(n):
        s = time.perf_counter()
        sp = reach.step(t)
        ts.append(time.perf_counter() - s)
        t = min(t + 0.001, reach.duration)
    out['motion_step_reach'] = stats(ts, time.thread_time() - c0)
    while not reach.done(t):
        sp = reach.step(t)
        t += 0.005
    grasp = mp.plan(State.GRASPING, sp.q_d, sp.q_d, valve, math.pi / 2)
    t = 0.0
    while not grasp.done(t):
        sp = grasp.step(t)
        t += 0.005
    rot = mp.plan(State.ROTATING, sp.q_d, sp.q_d, valve, math.pi / 2, (1.0, 1.0))
    ts, t, c0 = [], 0.0, time.thread_time()
    for _ in range(n):
        s = time.perf_counter()
        sp = rot.step(t)
        ts.append(time.perf_counter() - s)
        t = min(t + 0.001, rot.duration)
    out['motion_step_rotate'] = stats(ts, time.thread_time() - c0)
    kin = DualArmKinematics.from_urdf()
    # as impedance_planner_node passes a joint_states sample: all 33 robot joints + the hand synergies
    from coman_valve_ros import names
    from coman_valve_ros.manipulation.impedance_loop import JointPositions
    js_names = [*names.ROBOT_JOINTS, *names.HAND_SYNERGY_JOINTS.values()]
    q_full = dict.fromkeys(js_names, 0.0) | {j: DEFAULT_POSTURE[j] for j in js_names if j in DEFAULT_POSTURE}
    q_full.update(zip(ARM_JOINT_NAMES, sp.q_d))
    q_js = JointPositions(js_names, np.array([q_full[j] for j in js_names]))
    wr = {a: np.array([1.0, 2.0, -9.0, 0.1, 0.0, 0.0]) for a in ARMS}
    for mapping in ('paper', 'realized'):
        for phase in ('reach', 'rotate'):
            loop = ImpedanceLoop(kin, ImpedanceConfig(k_min=np.array(K_JOINT_MIN), k_max=np.array(K_JOINT_MAX),
                                                      mapping=mapping))
            loop.set_targets(Targets.build(list(ARM_JOINT_NAMES), list(sp.q_d), list(sp.qd_d),
                                           {'left': (sp.left[:3, 3], sp.left[:3, :3]),
                                            'right': (sp.right[:3, 3], sp.right[:3, :3])}, phase, 0.0))
            ts, c0 = [], time.thread_time()
            for i in range(n):
                s = time.perf_counter()
                loop.cycle(q_js, 0.001 * i, np.zeros(14), wr)
                ts.append(time.perf_counter() - s)
            out[f'impedance_cycle_{mapping}_{phase}'] = stats(ts, time.thread_time() - c0)
    return out


def _valve_message():
    """The valve estimate both ROS parts send manipulation_node: 0.15 m radius, 0.30 m ahead of the torso,
    confirmed."""
    from coman_valve_msgs.msg import ValveData
    from coman_valve_ros.core.rotations import matrix_to_quaternion

    v = ValveData(radius=0.15, confidence=1.0, confirmed=True)
    v.header.frame_id = 'torso'
    v.center.position.x = 0.30
    o = v.center.orientation
    o.x, o.y, o.z, o.w = matrix_to_quaternion(np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    return v


class _LockstepRobot:
    """through_ros's fake robot node: publishes /clock + arm joint_states one 1 ms sim tick at a time and
    waits for the planner's command answering it; counts ArmTargets and commands."""

    def __init__(self, ctx, ex) -> None:
        from rclpy.node import Node
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String

        from coman_valve_msgs.msg import ArmTargets, JointImpedanceCommand, ManipulationCommand, ValveData
        from coman_valve_ros import names
        from coman_valve_ros.manipulation.motion import ARM_JOINT_NAMES
        from coman_valve_ros.simulation.world import DEFAULT_POSTURE

        self._clock_type, self._joint_state_type = Clock, JointState
        self.ex = ex
        self.node = robot = Node('fake_robot', context=ctx)
        self.pub_clock = robot.create_publisher(Clock, names.CLOCK, 10)
        self.pub_js = robot.create_publisher(JointState, names.JOINT_STATES, 10)
        self.pub_sw = robot.create_publisher(String, names.MANIPULATION_SWITCH, 10)
        self.pub_cmd = robot.create_publisher(ManipulationCommand, names.MANIPULATION_COMMAND, 10)
        self.pub_valve = robot.create_publisher(ValveData, names.VALVE_DATA, 10)
        self.got = {'targets': 0, 'cmds': 0, 'last_cmd_ns': -1}
        robot.create_subscription(ArmTargets, names.ARM_TARGETS,
                                  lambda m: self.got.__setitem__('targets', self.got['targets'] + 1), 10)
        robot.create_subscription(JointImpedanceCommand, names.JOINT_IMPEDANCE_CMD, self._on_cmd, 10)
        self.joint_names = list(ARM_JOINT_NAMES)
        self.q = [DEFAULT_POSTURE[j] for j in ARM_JOINT_NAMES]
        self.t_ns = 10 * 10 ** 9

    def _on_cmd(self, m) -> None:
        self.got['cmds'] += 1
        self.got['last_cmd_ns'] = m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec

    def tick(self) -> None:
        self.t_ns += 10 ** 6
        c = self._clock_type()
        c.clock.sec, c.clock.nanosec = self.t_ns // 10 ** 9, self.t_ns % 10 ** 9
        self.pub_clock.publish(c)
        js = self._joint_state_type(name=self.joint_names, position=self.q)
        js.header.stamp = c.clock
        self.pub_js.publish(js)
        deadline = time.monotonic() + 1.0
        while self.got['last_cmd_ns'] < self.t_ns and time.monotonic() < deadline:   # lockstep: wait for the answer
            self.ex.spin_once(timeout_sec=0.001)
        self.ex.spin_once(timeout_sec=0.0)

    def ticks(self, n: int) -> None:
        for _ in range(n):
            self.tick()


def through_ros(ticks: int) -> dict:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from std_msgs.msg import String

    from coman_valve_msgs.msg import ManipulationCommand
    from coman_valve_ros.nodes.impedance_planner_node import ImpedancePlannerNode
    from coman_valve_ros.nodes.manipulation_node import ManipulationNode
    from coman_valve_ros.testing.ros_harness import isolate_dds

    isolate_dds()
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    manip = ManipulationNode(context=ctx, parameter_overrides=[Parameter('control_rate', value=1000.0)])
    planner = ImpedancePlannerNode(context=ctx)
    robot = _LockstepRobot(ctx, ex)
    for n in (manip, planner, robot.node):
        ex.add_node(n)
    robot.ticks(200)
    robot.pub_sw.publish(String(data='start'))
    robot.pub_valve.publish(_valve_message())
    robot.ticks(50)
    robot.pub_cmd.publish(ManipulationCommand(command='reach', angle=math.pi / 2))
    robot.ticks(50)
    got = robot.got
    n0, c0 = got['targets'], got['cmds']
    w0 = time.perf_counter()
    robot.ticks(ticks)
    wall = time.perf_counter() - w0
    sim = ticks * 1e-3
    res = {'sim_ms_per_wall_s': round(ticks / wall, 1), 'arm_targets_per_sim_s': round((got['targets'] - n0) / sim, 1),
           'commands_per_sim_s': round((got['cmds'] - c0) / sim, 1), 'ticks': ticks, 'wall_s': round(wall, 2)}
    for n in (manip, planner, robot.node):
        ex.remove_node(n)
        n.destroy_node()
    ex.shutdown()
    rclpy.try_shutdown(context=ctx)
    return res


SIM_PARAMS = ('clock_mode:=paced', 'real_time_factor:=1.0')


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time [s] of a process so far (/proc/<pid>/stat)."""
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _host_cpu_jiffies() -> list[int]:
    """The machine's CPU time so far by kind (/proc/stat 'cpu' line): user, nice, system, idle, iowait, irq,
    softirq, steal [clock ticks]."""
    with open('/proc/stat') as f:
        return [int(v) for v in f.readline().split()[1:9]]


def _host_cpu_split(j0: list[int], j1: list[int]) -> dict[str, float]:
    """Percent of all CPUs' time between two :func:`_host_cpu_jiffies` readings by kind; ``steal`` is what the
    hypervisor gave to other guests while this VM wanted to run (it makes every real-time number here worse)."""
    d = [b - a for a, b in zip(j0, j1)]
    total = max(1, sum(d))
    return {k: round(100.0 * v / total, 1) for k, v in
            zip(('user', 'nice', 'system', 'idle', 'iowait', 'irq', 'softirq', 'steal'), d)}


def _by_steal(windows: list[dict]) -> dict:
    """The sim's 1 s diagnostics windows against the hypervisor's steal in each (the /proc/stat reading at the
    arrival of a window minus the one at the previous window's): per window (steal % of both CPUs, fraction
    answered), the mean fraction answered over the windows with no steal at all and over the others, and their
    correlation. The windows' edges are the arrival of the diagnostics, a few ms after the sim closed them."""
    pairs = []
    for prev, row in zip(windows, windows[1:]):
        d = [b - a for a, b in zip(prev['host_jiffies'], row['host_jiffies'])]
        pairs.append((round(100.0 * d[7] / max(1, sum(d)), 2), row['fraction_answered']))
    if not pairs:
        return {}
    calm = [a for st, a in pairs if st == 0.0]
    stolen = [a for st, a in pairs if st > 0.0]
    x, y = np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
    corr = float(np.corrcoef(x, y)[0, 1]) if x.std() > 0 and y.std() > 0 else math.nan
    return {'windows_steal_percent_and_answered': pairs,
            'fraction_answered_windows_without_steal': round(float(np.mean(calm)), 4) if calm else None,
            'windows_without_steal': len(calm),
            'fraction_answered_windows_with_steal': round(float(np.mean(stolen)), 4) if stolen else None,
            'windows_with_steal': len(stolen),
            'correlation_steal_answered': round(corr, 3)}


def _set_autogroup_niceness(priority: int) -> None:
    """The nice value of this session's scheduler autogroup: this process and the nodes it starts."""
    if priority:
        with open('/proc/self/autogroup', 'w') as f:
            f.write(str(priority))


def _popen_options(name: str, niceness: dict[str, int], pinning: dict[str, int]) -> dict:
    """Popen options of node process ``name``: output discarded, started at its nice increment and pinned to
    its CPU (set before exec: every thread the node makes inherits both)."""
    import subprocess

    n, cpu = niceness.get(name, 0), pinning.get(name)

    def before_exec() -> None:
        if n:
            os.nice(n)
        if cpu is not None:
            os.sched_setaffinity(0, {cpu})
    return dict(stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                preexec_fn=before_exec if (n or cpu is not None) else None)


def _start_processes(robot: str, camera: bool, rate: float, clock_rate: float, sim_params: tuple[str, ...],
                     niceness: dict[str, int], composed: bool, pinning: dict[str, int]) -> dict:
    """Start the node processes separate_processes() measures (console scripts next to this interpreter)."""
    import subprocess

    bindir = os.path.dirname(sys.executable)
    procs: dict[str, subprocess.Popen] = {}
    if robot == 'sim':
        procs['sim_node'] = subprocess.Popen(
            [os.path.join(bindir, 'sim_node'), '--ros-args', '--log-level', 'warn',
             *[a for kv in SIM_PARAMS for a in ('-p', kv)], '-p', f'camera_enabled:={str(camera).lower()}',
             '-p', f'joint_states_rate:={rate}', '-p', f'clock_rate:={clock_rate}',
             *[a for kv in sim_params for a in ('-p', kv)]],
            **_popen_options('sim_node', niceness, pinning))
    if composed:
        procs['control_container'] = subprocess.Popen(
            [os.path.join(bindir, 'control_container'), '--ros-args', '--log-level', 'warn',
             '-p', f'manipulation_node:control_rate:={rate}', '-p', 'manipulation_node:reach_speed:=0.03'],
            **_popen_options('control_container', niceness, pinning))
    else:
        procs['manipulation_node'] = subprocess.Popen(
            [os.path.join(bindir, 'manipulation_node'), '--ros-args', '--log-level', 'warn',
             '-p', f'control_rate:={rate}', '-p', 'reach_speed:=0.03'],
            **_popen_options('manipulation_node', niceness, pinning))
        procs['impedance_planner_node'] = subprocess.Popen(
            [os.path.join(bindir, 'impedance_planner_node'), '--ros-args', '--log-level', 'warn'],
            **_popen_options('impedance_planner_node', niceness, pinning))
    return procs


def _stop_processes(procs: dict) -> None:
    """SIGTERM every node, SIGKILL one that has not exited within 5 s."""
    import subprocess

    for p in procs.values():
        p.terminate()
    for p in procs.values():
        try:
            p.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            p.kill()


#: CDR: 4-byte encapsulation header, then header.stamp (sec, nanosec)
_CDR_STAMP = struct.Struct('<iI')


class _RateMonitor:
    """separate_processes()'s own ROS node on an EventsExecutor: commands manipulation_node, and either reads
    the nodes' /diagnostics (``robot='sim'``) or is the fake robot and counts the answers with raw
    subscriptions (``robot='fake'``). Counting happens only while ``st['on']``."""

    def __init__(self, robot: str, rate: float) -> None:
        import rclpy
        from rclpy.experimental import EventsExecutor
        from rclpy.node import Node
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from diagnostic_msgs.msg import DiagnosticArray
        from std_msgs.msg import String

        from coman_valve_msgs.msg import (ArmTargets, JointImpedanceCommand, ManipulationCommand, ManipulationState,
                                          ValveData)
        from coman_valve_ros import names

        self._rclpy = rclpy
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx)
        self.ex = EventsExecutor(context=self.ctx)
        self.mon = mon = Node('rate_monitor', context=self.ctx)
        self.ex.add_node(mon)
        reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL, history=HistoryPolicy.KEEP_LAST)
        self.pub_sw = mon.create_publisher(String, names.MANIPULATION_SWITCH, 10)
        self.pub_cmd = mon.create_publisher(ManipulationCommand, names.MANIPULATION_COMMAND, 10)
        self.pub_valve = mon.create_publisher(ValveData, names.VALVE_DATA, 10)
        self.st = {'on': False, 'ticks': 0, 'targets': 0, 'cmds': 0, 'full': 0, 'in_tick': 0, 'last_clock': -1,
                   'ages': [], 'lat_us': [], 'clock_wall': {}, 'state': ''}
        self.tick_ns = int(round(1e9 / rate))     # robot tick [ns] (sim time = wall time)
        self.diags: dict[str, list[dict[str, float]]] = {'sim': [], 'planner': []}
        if robot == 'fake':
            mon.create_subscription(ArmTargets, names.ARM_TARGETS, self._on_targets, reliable, raw=True)
            mon.create_subscription(JointImpedanceCommand, names.JOINT_IMPEDANCE_CMD, self._on_command, reliable,
                                    raw=True)
        else:
            mon.create_subscription(DiagnosticArray, names.DIAGNOSTICS, self._on_diagnostics, reliable)
        mon.create_subscription(ManipulationState, names.MANIPULATION_STATE,
                                lambda m: self.st.__setitem__('state', m.state), latched)
        self.fake = self._fake_robot(mon) if robot == 'fake' else {}
        self.t_ns = 10 * 10 ** 9

    @staticmethod
    def _fake_robot(mon) -> dict:
        """Publishers and the reused joint_states message of the fake robot (the sim's 33 joints + hand
        synergies, zero velocities and efforts)."""
        import array

        from geometry_msgs.msg import WrenchStamped
        from rclpy.qos import QoSProfile
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState

        from coman_valve_ros import names
        from coman_valve_ros.simulation.world import DEFAULT_POSTURE

        fake: dict = {'clock_type': Clock, 'wrench_type': WrenchStamped}
        fake['clock'] = mon.create_publisher(Clock, names.CLOCK, QoSProfile(depth=20))
        fake['js'] = mon.create_publisher(JointState, names.JOINT_STATES, QoSProfile(depth=20))
        fake['wr'] = [mon.create_publisher(WrenchStamped, names.WRIST_WRENCH[a], QoSProfile(depth=20))
                      for a in ('left', 'right')]
        jn = [*names.ROBOT_JOINTS, *names.HAND_SYNERGY_JOINTS.values()]
        fake['msg'] = JointState(name=jn)
        fake['msg'].position = array.array('d', [DEFAULT_POSTURE.get(j, 0.0) for j in jn])
        fake['msg'].velocity = array.array('d', bytes(8 * len(jn)))
        fake['msg'].effort = array.array('d', bytes(8 * len(jn)))
        return fake

    def _on_tick(self, t: int) -> None:      # the fake robot published tick t [ns]
        st = self.st
        st['last_clock'] = t
        if st['on']:
            st['ticks'] += 1
            cw = st['clock_wall']
            cw[t] = time.perf_counter()
            if len(cw) > 200:
                del cw[next(iter(cw))]

    def _on_targets(self, raw: bytes) -> None:
        self.st['targets'] += self.st['on']

    def _on_command(self, raw: bytes) -> None:
        st = self.st
        if not st['on']:
            return
        sec, nsec = _CDR_STAMP.unpack_from(raw, 4)
        t = sec * 1_000_000_000 + nsec
        st['cmds'] += 1
        st['full'] += len(raw) > 600      # 14 x 5 float64 arrays: an empty keep-alive is ~330 bytes
        age = st['last_clock'] - t
        st['ages'].append(age / self.tick_ns)
        st['in_tick'] += age == 0
        w = st['clock_wall'].get(t)
        if w is not None:
            st['lat_us'].append((time.perf_counter() - w) * 1e6)

    def _on_diagnostics(self, msg) -> None:
        for s in msg.status:
            key = 'sim' if s.name.startswith('sim_node') else 'planner' if s.name.startswith('impedance') else ''
            if key and self.st['on']:
                row = {kv.key: float(kv.value) for kv in s.values}
                if key == 'sim':
                    # the machine's CPU time at the end of this window: per window, how much the hypervisor stole
                    row['host_jiffies'] = _host_cpu_jiffies()
                self.diags[key].append(row)

    def _publish_fake_tick(self) -> None:
        fake = self.fake
        self.t_ns += self.tick_ns
        c = fake['clock_type']()
        c.clock.sec, c.clock.nanosec = divmod(self.t_ns, 10 ** 9)
        fake['clock'].publish(c)
        m = fake['msg']
        m.header.stamp = c.clock
        fake['js'].publish(m)
        self._on_tick(self.t_ns)
        for p in fake['wr']:
            w = fake['wrench_type']()
            w.header.stamp = c.clock
            p.publish(w)

    def spin_for(self, wall_s: float) -> None:
        """Spin for ``wall_s`` wall seconds; as the fake robot, publish a tick every ``tick_ns`` meanwhile."""
        fake = self.fake
        end = time.perf_counter() + wall_s
        nxt = time.perf_counter()
        while (now := time.perf_counter()) < end:
            if fake and now >= nxt:
                nxt += self.tick_ns * 1e-9
                self._publish_fake_tick()
                continue
            self.ex.spin_once(timeout_sec=max(0.0, min(end, nxt) - now) if fake else min(0.01, end - now))

    def start_reach(self, robot: str) -> None:
        """Wait (at most 60 s) for manipulation_node (and the sim's joint_states), then switch it on, send
        the valve and a slowed-down Reach, and let it stream for 1 s."""
        from std_msgs.msg import String

        from coman_valve_msgs.msg import ManipulationCommand
        from coman_valve_ros import names

        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and (self.pub_cmd.get_subscription_count() < 1 or robot == 'sim'
                                                and self.mon.count_publishers(names.JOINT_STATES) < 1):
            self.spin_for(0.05)
        self.spin_for(2.0)
        self.pub_sw.publish(String(data='start'))
        self.pub_valve.publish(_valve_message())
        self.spin_for(0.5)
        self.pub_cmd.publish(ManipulationCommand(command='reach', angle=math.pi / 2))
        self.spin_for(1.0)

    def close(self) -> None:
        self.ex.remove_node(self.mon)
        self.mon.destroy_node()
        self.ex.shutdown()
        self._rclpy.try_shutdown(context=self.ctx)


def _mean(rows: list[dict], k: str) -> float:
    return round(float(np.nanmean([r.get(k, np.nan) for r in rows])), 3)


def _worst(rows: list[dict], k: str) -> float:
    return round(float(np.nanmax([r.get(k, np.nan) for r in rows])), 1)


def _sim_figures(diags: dict[str, list[dict]], wall: float, clock_rate: float,
                 sim_params: tuple[str, ...]) -> tuple[dict, float]:
    """``robot='sim'``: the figures from the nodes' /diagnostics windows, and the ticks in the window."""
    ds, dp = diags['sim'][1:], diags['planner'][1:]   # the first window started before the measurement
    if not ds or not dp:
        raise RuntimeError(f'no /diagnostics windows from the nodes (sim {len(ds)}, planner {len(dp)})')
    ticks = _mean(ds, 'ticks_per_s') * wall
    return {
        'clock_rate_hz': clock_rate, 'sim_params': list(sim_params), 'diagnostics_windows': [len(ds), len(dp)],
        'joint_states_per_wall_s': round(_mean(ds, 'ticks_per_s'), 1),
        'arm_targets_per_wall_s': round(_mean(dp, 'arm_targets_per_s'), 1),
        'planner_cycles_per_wall_s': round(_mean(dp, 'cycles_per_s'), 1),
        'commands_per_wall_s': round(_mean(ds, 'commands_per_s'), 1),
        'fraction_answered': _mean(ds, 'fraction_answered'),
        'fraction_answered_within_tick': _mean(ds, 'fraction_in_tick'),
        'command_age_ticks_median': float(np.median([r['age_ticks_median'] for r in ds])),
        'command_age_ticks_p99_worst_window': _worst(ds, 'age_ticks_p99'),
        'command_latency_us_median': round(float(np.median([r['latency_us_median'] for r in ds])), 1),
        'command_latency_us_p99_worst_window': _worst(ds, 'latency_us_p99'),
        'target_age_ticks_median': float(np.median([r.get('target_age_ticks_median', np.nan) for r in dp])),
        'target_age_ticks_p99_worst_window': _worst(dp, 'target_age_ticks_p99'),
        'fraction_targets_within_1_tick': _mean(dp, 'fraction_targets_within_1_tick'),
        **_by_steal(diags['sim'])}, ticks


def _fake_figures(st: dict, wall: float) -> tuple[dict, float]:
    """``robot='fake'``: the figures this process counted as the robot, and the ticks in the window."""
    ages = np.array(st['ages']) if st['ages'] else np.zeros(1)
    lat = np.array(st['lat_us']) if st['lat_us'] else np.full(1, np.nan)
    return {
        'joint_states_per_wall_s': round(st['ticks'] / wall, 1),
        'arm_targets_per_wall_s': round(st['targets'] / wall, 1),
        'commands_per_wall_s': round(st['cmds'] / wall, 1),
        'full_commands_per_wall_s': round(st['full'] / wall, 1),
        'fraction_answered_within_tick': round(st['in_tick'] / max(1, st['ticks']), 3),
        'fraction_answered': round(st['cmds'] / max(1, st['ticks']), 3),
        'command_age_ticks_median': float(np.median(ages)),
        'command_age_ticks_p99': float(np.percentile(ages, 99)),
        'command_latency_us_median': round(float(np.median(lat)), 1),
        'command_latency_us_p99': round(float(np.percentile(lat, 99)), 1)}, st['ticks']


def _measure(monitor: _RateMonitor, procs: dict, robot: str, seconds: float) -> dict:
    """CPU of every process (and of this one) over ``seconds`` of counting by ``monitor``."""
    pids = {n: p.pid for n, p in procs.items()}
    pids['this (monitor' + (' + fake robot)' if robot == 'fake' else ')')] = os.getpid()
    st = monitor.st
    state0 = st['state']
    cpu0 = {n: _cpu_seconds(p) for n, p in pids.items()}
    host0 = _host_cpu_jiffies()
    w0 = time.perf_counter()
    st['on'] = True
    monitor.spin_for(seconds)
    st['on'] = False
    wall = time.perf_counter() - w0
    cpu_s = {n: _cpu_seconds(p) - cpu0[n] for n, p in pids.items()}
    return {'wall': wall, 'cpu_s': cpu_s, 'host_split': _host_cpu_split(host0, _host_cpu_jiffies()),
            'alive': {n: p.poll() is None for n, p in procs.items()}, 'states': [state0, st['state']]}


#: the processes separate_processes() can start (``--nice`` takes these names)
PROCESSES = ('sim_node', 'manipulation_node', 'impedance_planner_node', 'control_container')


def separate_processes(seconds: float, robot: str = 'sim', camera: bool = False, priority: int = 0,
                       rate: float = 1000.0, clock_rate: float = 100.0, sim_params: tuple[str, ...] = (),
                       niceness: dict[str, int] | None = None, composed: bool = False,
                       pinning: dict[str, int] | None = None) -> dict:
    """The nodes as their own processes (console scripts, as ``ros2 run`` starts them), in real time.
    ``composed``: manipulation_node and impedance_planner_node in one process (``control_container``)
    instead of two.

    ``robot='sim'``: the real sim_node process, paced at real_time_factor 1.0 with joint_states_rate 1000
    (camera off unless ``camera``); ``robot='fake'``: this process publishes /clock, joint_states (the sim's 33
    joints with efforts) and both wrist wrenches every 1 ms of wall time (sim time = wall time).
    manipulation_node runs at control_rate 1000 in a slowed-down Reach (reach_speed 0.03 m/s so the whole window
    is CLIK streaming), impedance_planner_node answers every joint_states.

    Measured with ``robot='sim'``: by the nodes themselves, read from /diagnostics. This process adds no reader
    to the 1 kHz streams (each reader costs its publisher a delivery, and it would load the 2 cores it measures).
    sim_node counts ticks, the commands answering them (stamp = tick stamp), within the tick (before the next
    tick was published), their age [ticks] and wall latency [us] from the tick's publication
    (simulation/link_stats.py). impedance_planner_node counts its cycles, the ArmTargets it received and the age of
    the targets each command used [ticks] (1 = manipulation answered the previous joint_states). The sim
    publishes /clock at ``clock_rate`` [Hz] (manipulation is ticked by joint_states, the planner by
    joint_states, so /clock only moves the nodes' sim-time clocks); 0 = every tick, as before.

    With ``robot='fake'`` this process is the robot and measures with raw (not deserialized) subscriptions on an
    EventsExecutor: ArmTargets, JointImpedanceCommand (stamp parsed from the CDR header). A tick counts as
    answered within the tick when a command stamped with it arrives before the next tick is published; wall
    latency = arrival of that command - publication of its tick. ``priority`` != 0: the nice value of this
    session's scheduler autogroup (Linux autogroups share the CPU between sessions first, so a per-process
    nice does nothing against other users' sessions); negative = the measured processes get precedence over
    other work on the machine, as a control stack would be run. Needs root; the value is reported.
    ``niceness``: per node (``sim_node``, ``manipulation_node``, ``impedance_planner_node``) the nice increment
    it starts with, e.g.
    ``{'manipulation_node': 10}``: the joint loop (sim <-> planner) first, the set-point generator after it, as
    on a robot whose joint loop has the real-time priority. ``pinning``: per node the one CPU it runs on (set
    before exec, so every thread it starts inherits it), e.g. ``{'sim_node': 0, 'control_container': 1}``: each
    process keeps its core's caches, and a message's wake-ups inside one process stay on one core.
    """
    from coman_valve_ros.testing.ros_harness import isolate_dds

    isolate_dds()
    _set_autogroup_niceness(priority)
    niceness = dict(niceness or {})
    pinning = dict(pinning or {})
    procs = _start_processes(robot, camera, rate, clock_rate, sim_params, niceness, composed, pinning)
    monitor = None
    try:
        monitor = _RateMonitor(robot, rate)
        monitor.start_reach(robot)
        window = _measure(monitor, procs, robot, seconds)
        wall, cpu_s = window['wall'], window['cpu_s']
        out = {'robot': robot + (' (camera on)' if camera and robot == 'sim' else ''), 'rate_hz': rate,
               'composed': composed, 'wall_s': round(wall, 2)}
        if robot == 'sim':
            figures, ticks = _sim_figures(monitor.diags, wall, clock_rate, sim_params)
        else:
            figures, ticks = _fake_figures(monitor.st, wall)
        out.update(figures)
        out.update({'cpu_percent': {n: round(100.0 * c / wall, 1) for n, c in cpu_s.items()},
                    'cpu_us_per_tick': {n: round(1e6 * c / max(1.0, ticks), 1) for n, c in cpu_s.items()},
                    'manipulation_state': window['states'], 'processes_alive': window['alive'],
                    'load_average_1min': round(os.getloadavg()[0], 2), 'host_cpu_percent': window['host_split'],
                    'niceness': niceness, 'pinning': pinning,
                    'autogroup': Path('/proc/self/autogroup').read_text().strip()})
        return out
    finally:
        _stop_processes(procs)
        if monitor is not None:
            monitor.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--calls', type=int, default=2000, help='calls per pure timing')
    ap.add_argument('--ticks', type=int, default=2000, help='1 ms sim ticks through ROS')
    ap.add_argument('--processes', type=float, default=0.0,
                    help='also run the nodes as separate processes in real time (--rate) for this many wall seconds')
    ap.add_argument('--robot', choices=('sim', 'fake', 'both'), default='both',
                    help='with --processes: the real sim_node (paced), a fake robot in this process, or both')
    ap.add_argument('--camera', action='store_true', help='with --robot sim: keep the sim camera on (10 Hz)')
    ap.add_argument('--rate', type=float, default=1000.0,
                    help='with --processes: joint_states rate of the robot and control_rate of manipulation [Hz]')
    ap.add_argument('--clock-rate', type=float, default=100.0,
                    help='with --robot sim: sim_node clock_rate [Hz] (/clock; 0 = every tick)')
    ap.add_argument('--sim-param', action='append', default=[], metavar='NAME:=VALUE',
                    help='with --robot sim: extra sim_node parameter (repeatable), e.g. wrench_rate:=500.0')
    ap.add_argument('--only-processes', action='store_true', help='skip the pure and in-process parts')
    ap.add_argument('--priority', type=int, default=0,
                    help='with --processes: nice value of this session\'s scheduler autogroup (e.g. -10, needs root)')
    ap.add_argument('--composed', action='store_true',
                    help='with --processes: manipulation_node and impedance_planner_node in one process '
                         '(control_container)')
    ap.add_argument('--nice', action='append', default=[], metavar='NODE=N',
                    help='with --processes: start NODE with nice increment N (repeatable), e.g. manipulation_node=10')
    ap.add_argument('--pin', action='append', default=[], metavar='NODE=CPU',
                    help='with --processes: run NODE (all its threads) on CPU only (repeatable), e.g. sim_node=0')
    args = ap.parse_args()
    niceness = {}
    for item in args.nice:
        node, _, n = item.partition('=')
        if node not in PROCESSES or not n.lstrip('-').isdigit():
            ap.error(f'--nice wants NODE=N with NODE one of {", ".join(PROCESSES)}: {item!r}')
        niceness[node] = int(n)
    pinning = {}
    for item in args.pin:
        node, _, cpu = item.partition('=')
        if node not in PROCESSES or not cpu.isdigit() or int(cpu) not in os.sched_getaffinity(0):
            ap.error(f'--pin wants NODE=CPU with NODE one of {", ".join(PROCESSES)} and a CPU of this '
                     f'machine {sorted(os.sched_getaffinity(0))}: {item!r}')
        pinning[node] = int(cpu)
    sys.stdout.flush()
    fd = os.dup(1)
    os.dup2(2, 1)          # C-level warnings away from the JSON
    out: dict = {'benchmark': 'bench_manipulation_rate', 'budget_us': 1000.0}
    if not args.only_processes:
        out['pure'] = pure(args.calls)
        out['ros_1khz'] = through_ros(args.ticks)
        out['sustains_1khz'] = out['ros_1khz']['sim_ms_per_wall_s'] >= 1000.0
    if args.processes > 0:
        for robot in (('sim', 'fake') if args.robot == 'both' else (args.robot,)):
            out[f'separate_processes_{args.rate:g}hz_{robot}'] = separate_processes(args.processes, robot, args.camera,
                                                                         args.priority, args.rate,
                                                                         args.clock_rate, tuple(args.sim_param),
                                                                         niceness, args.composed, pinning)
    sys.stdout.flush()
    os.dup2(fd, 1)
    print(json.dumps(out))


if __name__ == '__main__':
    main()
