"""A whole mission, as `make demo` runs it: `coman-valve scenario --processes` (every node its own process),
lockstep, two Fig. 6 cycles (120 deg). It must succeed, turn the simulated valve by 120 +- 5 deg (ground truth),
end every node cleanly and leave a bag that rosbags opens with the mission's topics. Lockstep means the outcome
does not depend on the machine's speed: the same mission with two CPU-bound processes beside it succeeds too."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader

from coman_valve_ros.testing.cpu_load import cpu_bound_processes

VENV_BIN = Path(sys.executable).parent
TARGET_DEG = 120.0
MISSION_TOPICS = {'/coman/joint_states', '/coman/joint_impedance_cmd', '/coman/manipulation/state',
                  '/coman/manipulation/command', '/coman/manipulation/arm_targets', '/coman/walk/state',
                  '/coman/valve/data', '/coman/impedance/state', '/coman/sim/ground_truth/valve', '/clock'}


pytestmark = pytest.mark.mission


@pytest.mark.parametrize('load', [0, 2], ids=['quiet', 'two_cpu_bound_processes_beside'])
def test_a_whole_mission_succeeds(tmp_path: Path, load: int) -> None:
    cmd = [str(VENV_BIN / 'coman-valve'), 'scenario', '--processes', '--no-progress', '--no-plots',
           '--clock-mode', 'lockstep', '--target-angle', str(TARGET_DEG), '--mission-timeout', '420',
           '--bags-dir', str(tmp_path), '--run-name', 'mission']
    with cpu_bound_processes(load):
        proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, timeout=480)
    bag = tmp_path / 'mission'
    summary = json.loads((bag / 'summary.json').read_text())
    assert proc.returncode == 0 and summary['success'], (summary['failure_reason'], proc.stderr[-3000:])
    assert abs(summary['angle_turned_deg'] - TARGET_DEG) <= 5.0, summary['angle_turned_deg']
    assert 2 <= summary['cycles'] <= 3, summary['cycles']   # two 60 deg cycles (+ a top-up when the hands felt less)
    codes = summary['node_exit_codes']
    assert len(codes) == 6 and all(c == 0 for c in codes.values()), codes     # 5 robot nodes + the recorder
    for log in (tmp_path / 'mission_logs').glob('*.log'):
        assert 'Traceback' not in log.read_text(), log.name
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    missing = MISSION_TOPICS - {t for t, n in counts.items() if n > 0}
    assert not missing, (missing, counts)
