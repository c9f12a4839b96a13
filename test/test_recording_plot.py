"""plot_bag / bag_plot: the paper's figures from a synthetic bag, and honest reports of what is missing."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from coman_valve_ros import names
from coman_valve_ros.recording import Recorder
from coman_valve_ros.testing.bags import typestore
from coman_valve_ros.tools.plots import plot_bag, plot_bag_report
from coman_valve_ros.tools import bag_plot

IMP = 'coman_valve_msgs/msg/ImpedanceState'
GT = 'coman_valve_msgs/msg/ValveGroundTruth'
WR = 'geometry_msgs/msg/WrenchStamped'
JS = 'sensor_msgs/msg/JointState'


@pytest.fixture(scope='module')
def ts():
    return typestore(IMP, GT)


def stiffness(diag: tuple[float, float, float]) -> np.ndarray:
    k = np.zeros((6, 6))
    k[0, 0], k[1, 1], k[2, 2] = diag
    k[3:, 3:] = np.eye(3) * 50.0
    return k.ravel()


def make_bag(ts, path: Path, with_impedance: bool = True) -> Path:
    t = ts.types
    header = t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](sec=0, nanosec=0),
                                      frame_id='torso')
    rec = Recorder(path)
    for topic, kind in ((names.WRIST_WRENCH['left'], WR), (names.WRIST_WRENCH['right'], WR),
                        (names.GROUND_TRUTH_VALVE, GT), (names.JOINT_STATES, JS)):
        rec.add_topic(topic, kind)
    if with_impedance:
        rec.add_topic(names.IMPEDANCE_STATE, IMP)
    V = t['geometry_msgs/msg/Vector3']
    for i in range(300):  # 10 ms steps; phase rotate in [1.0 s, 2.0 s)
        now = 1_000_000_000 + i * 10_000_000
        phase = 'rotate' if 100 <= i < 200 else 'reach'
        for side, topic in names.WRIST_WRENCH.items():
            w = t[WR](header=header, wrench=t['geometry_msgs/msg/Wrench'](
                force=V(x=0.0, y=(5.0 if side == 'left' else -5.0) * np.sin(i / 30), z=2.0),
                torque=V(x=0.0, y=0.0, z=0.0)))
            rec.write(topic, bytes(ts.serialize_cdr(w, WR)), now)
        pose = t['geometry_msgs/msg/Pose'](position=t['geometry_msgs/msg/Point'](x=0.0, y=0.0, z=0.0),
                                           orientation=t['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0,
                                                                                       z=0.0, w=1.0))
        gt = t[GT](header=header, present=True, pose=pose, radius=0.15, angle=0.01 * max(0, i - 100),
                   velocity=0.0, friction_torque=0.0, spring_stiffness=0.0, viscous_damping=0.0)
        rec.write(names.GROUND_TRUTH_VALVE, bytes(ts.serialize_cdr(gt, GT)), now)
        if with_impedance:
            arms = []
            for frame in ('left_hand', 'right_hand'):
                arms.append(t['coman_valve_msgs/msg/ArmImpedance'](
                    frame_id=frame, desired_stiffness=stiffness((200.0 + i, 100.0, 100.0)),
                    realized_stiffness=stiffness((190.0 + i, 105.0, 98.0)), desired_damping=np.zeros(36),
                    joint_names=['LShSag'], joint_stiffness=np.ones(1), joint_damping=np.ones(1),
                    tracking_error_x=0.001, stiffness_fit_error=0.05))
            imp = t[IMP](header=header, phase=phase, mapping='paper', left=arms[0], right=arms[1],
                         e_x=0.002, k_x_d=200.0 + i, adapting=phase == 'rotate')
            rec.write(names.IMPEDANCE_STATE, bytes(ts.serialize_cdr(imp, IMP)), now)
    rec.close()
    return path


def test_all_figures(ts, tmp_path: Path) -> None:
    bag = make_bag(ts, tmp_path / 'bag')
    report = plot_bag_report(bag, tmp_path / 'plots')
    assert [p.name for p in report.paths] == ['fig7_wrist_forces_rotate.png', 'fig8_stiffness_right.png',
                                              'fig9_stiffness_left.png', 'valve_angle.png']
    assert report.missing == []
    assert report.counts[names.IMPEDANCE_STATE] == 300
    ((start, end),) = report.rotate_windows
    assert start == pytest.approx(1.0) and end == pytest.approx(2.0)
    for path in report.paths:
        data = path.read_bytes()
        assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 10_000
    assert plot_bag(bag) == [bag / 'plots' / p.name for p in report.paths]  # default: <bag>/plots


def test_stiffness_ratios_during_rotate(ts, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The median realized / desired diagonal over the Rotate samples only (desired x 200 + i, realized 190 + i,
    i = 100..200 in the window; y 105/100, z 98/100), per arm; bag_plot prints them."""
    bag = make_bag(ts, tmp_path / 'bag')
    report = plot_bag_report(bag, tmp_path / 'plots')
    for side in ('left', 'right'):
        ratio = report.stiffness_ratio_rotate[side]
        assert ratio['x'] == pytest.approx(340.0 / 350.0, abs=1e-3)     # the median sample, i = 150
        assert ratio['y'] == pytest.approx(1.05) and ratio['z'] == pytest.approx(0.98)
    bag_plot.main([str(bag), '--out', str(tmp_path / 'p3')])
    assert 'realized / desired stiffness during Rotate (median): left x 0.971 y 1.05 z 0.98' in capsys.readouterr().out
    no_imp = plot_bag_report(make_bag(ts, tmp_path / 'no_imp', with_impedance=False), tmp_path / 'p4')
    assert no_imp.stiffness_ratio_rotate == {}


def test_missing_topics_are_named(ts, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = make_bag(ts, tmp_path / 'bag', with_impedance=False)
    report = plot_bag_report(bag, tmp_path / 'plots')
    assert [p.name for p in report.paths] == ['fig7_wrist_forces_rotate.png', 'valve_angle.png']
    assert any('Figs. 8-9' in m and names.IMPEDANCE_STATE in m for m in report.missing)
    assert any('Fig. 7' in m and names.IMPEDANCE_STATE in m for m in report.missing)

    empty = Recorder(tmp_path / 'empty')
    empty.add_topic(names.JOINT_STATES, JS)
    empty.close()
    with pytest.raises(SystemExit) as done:          # no figure written: a failure (it exited 0)
        bag_plot.main([str(tmp_path / 'empty'), '--out', str(tmp_path / 'p2')])
    assert done.value.code == 1
    captured = capsys.readouterr()
    assert names.GROUND_TRUTH_VALVE in captured.out and names.WRIST_WRENCH['left'] in captured.out
    assert 'nothing to plot' in captured.err
    # an output path that cannot be a folder: one line and exit 2, no traceback
    (tmp_path / 'a_file').write_text('')
    with pytest.raises(SystemExit) as done:
        bag_plot.main([str(bag), '--out', str(tmp_path / 'a_file')])
    assert done.value.code == 2 and 'cannot write the plots' in capsys.readouterr().err
