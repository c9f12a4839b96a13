"""The scenario runner notices a node killed mid-mission: `coman-valve scenario --processes` as a user runs it,
walking_node SIGKILLed mid-walk (the approach then sends no more feedback: a runner that only checked its nodes
on feedback would wait for the approach's timeout, step_timeout * 2 + 10 s). The runner must name the dead node
(stderr, summary.json, exit code 1) at once, stop the other processes (no orphans) and leave a bag the project's
reader opens. The full set of kills with measurements is test/benchmarks/bench_scenario_kill.py."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from coman_valve_msgs.msg import WalkingState
from coman_valve_ros import names
from coman_valve_ros.recording import BagReader
from coman_valve_ros.testing.proc_tree import alive, descendants, find_node
from coman_valve_ros.tools.mission.launcher import NodeProcesses, terminate_with_parent

VENV_BIN = Path(sys.executable).parent


def test_runner_reports_a_node_killed_mid_mission(ros, tmp_path: Path) -> None:
    walking = ros.collect(WalkingState, names.WALK_STATE, QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    cmd = [str(VENV_BIN / 'coman-valve'), 'scenario', '--processes', '--no-progress', '--no-plots',
           '--target-angle', '60', '--valve-distance', '0.9', '--after-death', '0.5', '--mission-timeout', '300',
           '--bags-dir', str(tmp_path), '--run-name', 'kill']
    runner = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    procs: dict[int, str] = {}
    try:
        # Mid-mission: the approach walk is under way (the world was reset, perception confirmed the valve).
        ros.wait_until(lambda: (procs.update(descendants(runner.pid)) or True)
                       and any(m.state == 'walking' for m in walking) or runner.poll() is not None,
                       120.0, 'the approach walk')
        assert runner.poll() is None, runner.communicate(timeout=10)[1][-3000:]
        victim = find_node(runner.pid, 'walking_node')
        assert victim is not None, procs
        assert len(procs) >= 6, procs    # recorder + 5 robot nodes
        os.kill(victim, signal.SIGKILL)
        t_kill = time.monotonic()
        # Without noticing, the runner would wait for the approach's result (490 s by default).
        _, err = runner.communicate(timeout=60)
        exit_after = time.monotonic() - t_kill
    finally:
        if runner.poll() is None:    # failed: let the runner stop its nodes, then make sure none is left
            runner.send_signal(signal.SIGINT)
            try:
                runner.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                runner.kill()
                runner.communicate()
            for p in procs:
                if alive(p):
                    os.kill(p, signal.SIGKILL)
    assert runner.returncode == 1, err[-3000:]
    assert 'MISSION FAILED: node(s) died: walking_node' in err, err[-3000:]
    summary = json.loads((tmp_path / 'kill' / 'summary.json').read_text())
    assert summary['dead_nodes'] == ['walking_node']
    assert summary['failure_reason'] == 'node(s) died: walking_node'
    assert not summary['success']
    assert exit_after < 40.0, exit_after
    time.sleep(0.5)    # reparented zombies are reaped by init
    survivors = {p: c for p, c in procs.items() if alive(p)}
    for p in survivors:
        os.kill(p, signal.SIGKILL)
    assert not survivors, survivors
    # The recorder was stopped by SIGINT: a finalised bag, readable strictly.
    bag = BagReader(tmp_path / 'kill').summary()
    assert bag.complete
    assert bag.topics[names.JOINT_STATES].count > 100
    assert bag.topics[names.WALK_STATE].count > 0


def test_shutdown_signals_all_nodes_at_once_and_kills_those_that_ignore_sigint(tmp_path: Path, capfd) -> None:
    runner = NodeProcesses(tmp_path)
    runner.stop_timeout = 3.0
    ignore = ('import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); print("up", flush=True); '
              'time.sleep(60)')
    obey = 'import time; print("up", flush=True); time.sleep(60)'
    for name, code in (('stubborn_a', ignore), ('polite', obey), ('stubborn_b', ignore)):
        runner.logs[name] = open(tmp_path / f'{name}.log', 'w')  # noqa: SIM115 - closed by the runner
        # (terminate_with_parent: SIGINT at its default even when this test runs where it is ignored)
        runner.procs[name] = subprocess.Popen([sys.executable, '-c', code], stdout=subprocess.PIPE, text=True,
                                              preexec_fn=terminate_with_parent)
    procs = dict(runner.procs)
    for proc in procs.values():
        assert proc.stdout.readline().strip() == 'up'     # SIGINT handler installed
    t0 = time.monotonic()
    runner.shutdown()
    elapsed = time.monotonic() - t0
    assert not runner.procs and not runner.logs
    assert procs['polite'].returncode == -signal.SIGINT or procs['polite'].returncode == 1
    assert procs['stubborn_a'].returncode == -signal.SIGKILL and procs['stubborn_b'].returncode == -signal.SIGKILL
    assert elapsed < 5.5, elapsed    # one shared deadline (3 s), not 3 s per node (>= 6 s)
    err = capfd.readouterr().err
    assert 'stubborn_a did not exit within 3 s' in err and 'stubborn_b did not exit' in err and 'polite' not in err
    for proc in procs.values():
        proc.stdout.close()


def test_node_children_hear_sigint_even_when_the_runner_ignores_it() -> None:
    """A runner started with SIGINT ignored (nohup, a background job without job control) must not pass that on
    to its nodes: the preexec of every node child (terminate_with_parent) restores the default."""
    probe = 'import signal; print(signal.getsignal(signal.SIGINT) is signal.default_int_handler)'
    code = ('import signal, subprocess, sys\n'
            'from coman_valve_ros.tools.mission.launcher import terminate_with_parent\n'
            'signal.signal(signal.SIGINT, signal.SIG_IGN)\n'
            f'plain = subprocess.run([sys.executable, "-c", {probe!r}], capture_output=True, text=True).stdout\n'
            f'node = subprocess.run([sys.executable, "-c", {probe!r}], capture_output=True, text=True,\n'
            '                      preexec_fn=terminate_with_parent).stdout\n'
            'print(plain.strip(), node.strip())\n')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    assert out.stdout.split() == ['False', 'True'], (out.stdout, out.stderr)
