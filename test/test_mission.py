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

from coman_valve_ros import names
from coman_valve_ros.core.kinematics import DualArmKinematics
from coman_valve_ros.recording import BagReader
from coman_valve_ros.testing.cpu_load import cpu_bound_processes
from coman_valve_ros.tools.bag_tf import load_tf
from coman_valve_ros.tools.plots import bag_decoders

VENV_BIN = Path(sys.executable).parent
TARGET_DEG = 120.0
MISSION_TOPICS = {'/coman/joint_states', '/coman/joint_impedance_cmd', '/coman/manipulation/state',
                  '/coman/manipulation/command', '/coman/manipulation/arm_targets', '/coman/walk/state',
                  '/coman/valve/data', '/coman/impedance/state', '/coman/sim/ground_truth/valve', '/clock',
                  '/tf', '/tf_static', '/robot_description', '/coman/markers'}


pytestmark = pytest.mark.mission


@pytest.mark.parametrize('load', [0, 2], ids=['quiet', 'two_cpu_bound_processes_beside'])
def test_a_whole_mission_succeeds(tmp_path: Path, load: int) -> None:
    cmd = [str(VENV_BIN / 'coman-valve'), 'scenario', '--processes', '--no-progress', '--no-plots',
           '--clock-mode', 'lockstep', '--target-angle', str(TARGET_DEG), '--mission-timeout', '420',
           '--bags-dir', str(tmp_path), '--run-name', 'mission']
    if load == 0:
        cmd.append('--screenshots')         # the web console too, and a headless Chromium taking its pictures
    with cpu_bound_processes(load):
        proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, timeout=480)
    bag = tmp_path / 'mission'
    summary = json.loads((bag / 'summary.json').read_text())
    assert proc.returncode == 0 and summary['success'], (summary['failure_reason'], proc.stderr[-3000:])
    assert abs(summary['angle_turned_deg'] - TARGET_DEG) <= 5.0, summary['angle_turned_deg']
    assert 2 <= summary['cycles'] <= 3, summary['cycles']   # two 60 deg cycles (+ a top-up when the hands felt less)
    codes = summary['node_exit_codes']
    # 7 nodes + the recorder (+ the console with --screenshots)
    assert len(codes) == 8 + (load == 0) and all(c == 0 for c in codes.values()), codes
    for log in (tmp_path / 'mission_logs').glob('*.log'):
        assert 'Traceback' not in log.read_text(), log.name
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    missing = MISSION_TOPICS - {t for t, n in counts.items() if n > 0}
    assert not missing, (missing, counts)
    if load == 0:
        _frames_from_the_bag_alone(bag)
        _markers_in_the_bag(bag)
        _console_screenshots(summary)


def _console_screenshots(summary: dict) -> None:
    """--screenshots: the console at three phases, PNG files under the bag folder (where Chromium exists)."""
    from coman_valve_ros.testing.browser import BrowserUnavailable, find_chromium
    try:
        find_chromium()
    except BrowserUnavailable:
        assert summary['screenshots'] == []          # said on stderr; the mission is not failed for it
        return
    shots = [Path(p) for p in summary['screenshots']]
    assert [p.stem for p in shots] == ['1_approached', '2_rotating', '3_done'], shots
    assert all(p.parent == Path(summary['bag']) / 'screenshots' and p.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
               for p in shots)


def _markers_in_the_bag(bag: Path) -> None:
    """markers_node's MarkerArrays are in the bag (issue 23): the valve estimate, the ground truth, the grasp
    points, the hand targets, the wrist forces, and both arms' desired and realized stiffness ellipsoids."""
    reader = BagReader(bag)
    dec = bag_decoders(reader, {names.MARKERS})
    drawn: set[tuple[str, int]] = set()
    for raw in reader.messages(set(dec)):
        drawn |= {(m.ns, m.id) for m in dec[raw.topic](raw.data).markers if m.action == 0}   # ADD
    expected = {('valve_estimate', 0), ('ground_truth', 0), ('grasp_points', 0), ('hand_targets', 0),
                *((ns, i) for ns in ('wrist_wrench', 'stiffness_desired', 'stiffness_realized') for i in (0, 1))}
    assert expected <= drawn, expected - drawn


def _frames_from_the_bag_alone(bag: Path) -> None:
    """The bag alone gives the robot's frames (issue 23): the URDF, and torso -> hands at a recorded /tf stamp
    equal to the control core's FK of the joint_states of that stamp; torso -> valve_estimate equal to the
    confirmed ValveData it came from; world -> base (the sim's ground truth)."""
    buf, urdf = load_tf(bag)
    assert urdf is not None and '<robot' in urdf
    reader = BagReader(bag)
    dec = bag_decoders(reader, {names.TF, names.JOINT_STATES, names.VALVE_DATA})
    tf_stamps, valve_stamps, joint_states, valves = set(), set(), {}, []
    for raw in reader.messages(set(dec)):
        msg = dec[raw.topic](raw.data)
        if raw.topic == names.TF:
            tf_stamps |= {(t.header.stamp.sec, t.header.stamp.nanosec) for t in msg.transforms
                          if t.child_frame_id == 'L_wrist2'}
            valve_stamps |= {(t.header.stamp.sec, t.header.stamp.nanosec) for t in msg.transforms
                             if t.child_frame_id == names.FRAME_VALVE_ESTIMATE}
        elif raw.topic == names.JOINT_STATES:
            joint_states[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = msg
        elif msg.confirmed and msg.detections > 0:
            valves.append(msg)
    stamps = sorted(tf_stamps & set(joint_states))
    assert len(stamps) > 100, len(stamps)
    kin = DualArmKinematics.from_urdf()
    for stamp in stamps[:: max(1, len(stamps) // 5)]:
        js = joint_states[stamp]
        kin.update(dict(zip(js.name, js.position)))
        t = stamp[0] + stamp[1] * 1e-9
        for arm, frame in (('left', names.FRAME_LEFT_HAND), ('right', names.FRAME_RIGHT_HAND)):
            p, R = kin.hand_pose(arm)
            T = buf.lookup(names.FRAME_TORSO, frame, t)
            assert abs(T[:3, 3] - p).max() < 1e-6 and abs(T[:3, :3] - R).max() < 1e-6, (arm, t)
    valves = [v for v in valves if (v.header.stamp.sec, v.header.stamp.nanosec) in valve_stamps]
    assert valves, 'no confirmed valve estimate with its transform in the bag'
    v = valves[-1]
    T = buf.lookup(names.FRAME_TORSO, names.FRAME_VALVE_ESTIMATE, v.header.stamp.sec + v.header.stamp.nanosec * 1e-9)
    c = v.center.position
    assert abs(T[:3, 3] - [c.x, c.y, c.z]).max() < 1e-9
    assert buf.parent(names.FRAME_BASE) == names.FRAME_WORLD
