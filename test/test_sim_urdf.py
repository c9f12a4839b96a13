"""The COMAN URDF loads in PyBullet and Pinocchio and follows the team's frame conventions."""
from __future__ import annotations

import numpy as np
import pytest

from coman_valve_ros import names
from coman_valve_ros.model import coman_urdf_path

STAND_BASE_HEIGHT = 0.5168   # [m] waist above ground with straight legs (0.1024+0.1234+0.201+0.09)


def _pin_frames():
    pin = pytest.importorskip('pinocchio')
    model = pin.buildModelFromUrdf(coman_urdf_path())
    data = model.createData()
    q = pin.neutral(model)
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    return pin, model, data


def test_pinocchio_has_all_robot_joints_and_frames():
    pin, model, data = _pin_frames()
    joint_names = set(model.names)
    assert set(names.ROBOT_JOINTS) <= joint_names
    extra = joint_names - set(names.ROBOT_JOINTS) - {'universe'}
    assert extra and all('Finger' in n for n in extra), extra
    for frame in ('base', 'torso', 'left_hand', 'right_hand', 'left_ft_sensor', 'right_ft_sensor', 'camera'):
        assert model.existFrame(frame), frame
    mass = pin.computeTotalMass(model) + 1.8   # + the root link (waist), which Pinocchio leaves out
    assert 29.0 < mass < 35.0
    for j in names.ROBOT_JOINTS:
        jid = model.getJointId(j)
        idx = model.joints[jid].idx_q
        assert model.effortLimit[model.joints[jid].idx_v] > 0
        assert model.velocityLimit[model.joints[jid].idx_v] > 0
        assert model.lowerPositionLimit[idx] < model.upperPositionLimit[idx]


def test_hand_frames_follow_the_convention_at_zero():
    pin, model, data = _pin_frames()
    r_torso = data.oMf[model.getFrameId('torso')].rotation
    for side in ('left', 'right'):
        hand = data.oMf[model.getFrameId(f'{side}_hand')]
        r = r_torso.T @ hand.rotation
        np.testing.assert_allclose(r, np.diag([1.0, -1.0, -1.0]), atol=1e-9)
        # 0.07 m below the wrist (Wrj2), 0.057 m sensor above Wrj1
        wrist = data.oMi[model.getJointId(('L' if side == 'left' else 'R') + 'Wrj2')].translation
        np.testing.assert_allclose(wrist - hand.translation, [0, 0, 0.07], atol=1e-9)
        ft = data.oMf[model.getFrameId(f'{side}_ft_sensor')].translation
        np.testing.assert_allclose(ft - wrist, [0, 0, 0.057], atol=1e-9)


def test_camera_height_and_view():
    pin, model, data = _pin_frames()
    cam = data.oMf[model.getFrameId('camera')]
    assert abs(cam.translation[2] + STAND_BASE_HEIGHT - 1.28) < 0.01
    z_opt, x_opt = cam.rotation[:, 2], cam.rotation[:, 0]
    assert z_opt[0] > 0.7 and z_opt[2] < -0.4        # forward and down
    np.testing.assert_allclose(x_opt, [0, -1, 0], atol=1e-9)   # x right


def test_pybullet_loads_and_matches_pinocchio():
    import pybullet as p
    pin, model, data = _pin_frames()
    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(coman_urdf_path(), [0, 0, 0], useFixedBase=True, physicsClientId=cid)
        link = {p.getJointInfo(body, i, physicsClientId=cid)[12].decode(): i
                for i in range(p.getNumJoints(body, physicsClientId=cid))}
        for frame in ('left_hand', 'right_hand', 'camera', 'torso'):
            pos = p.getLinkState(body, link[frame], physicsClientId=cid)[4]
            np.testing.assert_allclose(pos, data.oMf[model.getFrameId(frame)].translation, atol=1e-6)
    finally:
        p.disconnect(cid)


def test_model_path_env_override_and_missing(tmp_path, monkeypatch):
    from coman_valve_ros import model as model_path
    (tmp_path / 'coman.urdf').write_text('<robot name="x"/>')
    monkeypatch.setenv('COMAN_VALVE_SIM_DIR', str(tmp_path))
    assert model_path.coman_urdf_path() == str(tmp_path / 'coman.urdf')
    monkeypatch.setenv('COMAN_VALVE_SIM_DIR', str(tmp_path / 'nowhere'))
    monkeypatch.setattr(model_path, '__file__', str(tmp_path / 'a' / 'model.py'))
    monkeypatch.setattr(model_path.sys, 'prefix', str(tmp_path / 'prefix'))
    monkeypatch.setitem(__import__('sys').modules, 'ament_index_python', None)
    monkeypatch.setitem(__import__('sys').modules, 'ament_index_python.packages', None)
    with pytest.raises(model_path.ModelNotFoundError) as info:
        model_path.coman_urdf_path()
    assert len(info.value.searched) >= 3
