"""tools.hand_errors and the Fig. 10 comparison: hand position errors and Eq. (6) of runs from synthetic bags."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from coman_valve_ros import names
from coman_valve_ros.core.kinematics import ARMS, DualArmKinematics
from coman_valve_ros.recording import Recorder
from coman_valve_ros.testing.bags import typestore
from coman_valve_ros.tools import bag_plot
from coman_valve_ros.tools.hand_errors import hand_position_errors
from coman_valve_ros.tools.plots import first_rotate_update_law

TG = 'coman_valve_msgs/msg/ArmTargets'
JS = 'sensor_msgs/msg/JointState'
IMP = 'coman_valve_msgs/msg/ImpedanceState'
#: per phase the offset of the desired hand position from the measured one along torso x [m] (left, right)
OFFSETS = {'reach': (0.004, 0.001), 'grasp': (0.02, 0.02), 'rotate': (0.010, 0.003)}


@pytest.fixture(scope='module')
def ts():
    return typestore(TG, IMP)


@pytest.fixture(scope='module')
def kin() -> DualArmKinematics:
    return DualArmKinematics.from_urdf()


def _header(t, ns: int):
    return t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](sec=ns // 10**9, nanosec=ns % 10**9),
                                    frame_id='torso')


def make_run(ts, kin, path: Path, k_x_end: float = 800.0) -> Path:
    """0.5 s reach, 0.3 s grasp, 1 s rotate at 100 Hz; the arms still at a bent posture; desired hands offset
    by OFFSETS; ImpedanceState with k_x_d ramping to ``k_x_end`` during the rotate."""
    t = ts.types
    rec = Recorder(path)
    rec.add_topic(names.ARM_TARGETS, TG)
    rec.add_topic(names.JOINT_STATES, JS)
    rec.add_topic(names.IMPEDANCE_STATE, IMP)
    joints = list(kin.joint_names)
    q = np.zeros(len(joints))
    for arm in ARMS:
        q[joints.index(names.ARM_JOINTS[arm][3])] = -1.2
    kin.update_positions(joints, q)
    p, _, _ = kin.hands()
    P, Q4, Pt = t['geometry_msgs/msg/Pose'], t['geometry_msgs/msg/Quaternion'], t['geometry_msgs/msg/Point']
    phases = ['reach'] * 50 + ['grasp'] * 30 + ['rotate'] * 100
    for i, phase in enumerate(phases):
        ns = 10**9 + i * 10_000_000
        js = t[JS](header=_header(t, ns), name=joints, position=q, velocity=np.zeros(len(joints)),
                   effort=np.zeros(len(joints)))
        rec.write(names.JOINT_STATES, bytes(ts.serialize_cdr(js, JS)), ns)
        hands = [P(position=Pt(x=float(p[k, 0] + OFFSETS[phase][k]), y=float(p[k, 1]), z=float(p[k, 2])),
                   orientation=Q4(x=0.0, y=0.0, z=0.0, w=1.0)) for k in range(2)]
        tg = t[TG](header=_header(t, ns + 1), phase=phase, joint_names=[], position=np.zeros(0),
                   velocity=np.zeros(0), left_hand=hands[0], right_hand=hands[1], reset_stiffness_adaptation=False)
        rec.write(names.ARM_TARGETS, bytes(ts.serialize_cdr(tg, TG)), ns + 1)
        arm = t['coman_valve_msgs/msg/ArmImpedance'](
            frame_id='left_hand', desired_stiffness=np.zeros(36), realized_stiffness=np.zeros(36),
            desired_damping=np.zeros(36), joint_names=[], joint_stiffness=np.zeros(0), joint_damping=np.zeros(0),
            tracking_error_x=0.0, stiffness_fit_error=0.0)
        k_x = 200.0 + (k_x_end - 200.0) * max(0, i - 80) / 99.0
        imp = t[IMP](header=_header(t, ns + 2), phase=phase, mapping='realized', left=arm, right=arm,
                     e_x=0.006, k_x_d=k_x, adapting=phase == 'rotate')
        rec.write(names.IMPEDANCE_STATE, bytes(ts.serialize_cdr(imp, IMP)), ns + 2)
    rec.close()
    return path


def test_errors_at_the_reach_end_and_during_rotate(ts, kin, tmp_path: Path) -> None:
    out = hand_position_errors(make_run(ts, kin, tmp_path / 'run'), kin=kin)
    assert out['reach_end_mm'] == {'left': [pytest.approx(4.0, abs=1e-3)], 'right': [pytest.approx(1.0, abs=1e-3)]}
    rot = out['rotate_mm']
    assert rot['left']['median'] == pytest.approx(10.0, abs=0.01)
    assert rot['left']['max'] == pytest.approx(10.0, abs=0.01)
    assert rot['right']['median'] == pytest.approx(3.0, abs=0.01)
    assert 45 <= rot['left']['samples'] <= 51          # 1 s of rotate sampled every 20 ms


def test_a_bag_without_targets_gives_nothing(ts, kin, tmp_path: Path) -> None:
    rec = Recorder(tmp_path / 'empty')
    rec.add_topic(names.JOINT_STATES, JS)
    rec.close()
    assert hand_position_errors(tmp_path / 'empty', kin=kin) == {}


def test_fig10_compares_the_update_law_of_two_runs(ts, kin, tmp_path: Path, capsys) -> None:
    high = make_run(ts, kin, tmp_path / 'high', k_x_end=1500.0)
    low = make_run(ts, kin, tmp_path / 'low', k_x_end=600.0)
    t, e_x, k_x = first_rotate_update_law(high)
    assert t[0] == pytest.approx(0.0) and t[-1] == pytest.approx(0.99, abs=0.011)
    assert k_x[-1] == pytest.approx(1500.0) and e_x[0] == pytest.approx(0.006)
    assert first_rotate_update_law(low)[2][-1] == pytest.approx(600.0)
    out = tmp_path / 'fig10.png'
    with pytest.raises(SystemExit) as done:
        bag_plot.main(['--compare', f'2 Nm={high}', f'0.5 Nm={low}', '--out', str(out)])
    assert done.value.code == 0 and out.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert f'wrote {out}' in capsys.readouterr().out
    with pytest.raises(SystemExit) as bad:
        bag_plot.main(['--compare', 'no-label-here', '--out', str(out)])
    assert bad.value.code == 2 and 'LABEL=BAG' in capsys.readouterr().err
