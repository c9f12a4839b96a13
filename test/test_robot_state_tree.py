"""robot_state (pure): the URDF joint tree for /tf and /tf_static, and the TF buffer that answers look-ups from
recorded transforms; checked against the control core's kinematics (Pinocchio) on COMAN's URDF."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from coman_valve_ros import names
from coman_valve_ros.core.kinematics import DualArmKinematics
from coman_valve_ros.core.rotations import quaternion_to_matrix
from coman_valve_ros.model import coman_urdf_path
from coman_valve_ros.robot_state.tf_buffer import TfBuffer, TfLookupError
from coman_valve_ros.robot_state.urdf_tree import RobotTree, UrdfTreeError, parse_joints

URDF = Path(coman_urdf_path()).read_text()


def _buffer(tree: RobotTree, q: dict[str, float], t: float = 0.0) -> TfBuffer:
    buf = TfBuffer()
    for parent, child, T in tree.fixed():
        buf.add(parent, child, 0.0, T, static=True)
    for parent, child, T in tree.moving(q):
        buf.add(parent, child, t, T)
    return buf


def test_the_tree_gives_the_hand_and_camera_poses_of_the_control_core() -> None:
    tree = RobotTree(URDF)
    assert tree.root == [names.FRAME_BASE]
    assert {c for _, c, _ in tree.fixed()} >= {'left_hand', 'right_hand', 'camera'}
    kin = DualArmKinematics.from_urdf()
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = {j: float(rng.uniform(-0.6, 0.6)) for j in tree.movable}
        kin.update(q)
        buf = _buffer(tree, q)
        for arm, frame in (('left', names.FRAME_LEFT_HAND), ('right', names.FRAME_RIGHT_HAND)):
            p, R = kin.hand_pose(arm)
            T = buf.lookup(names.FRAME_TORSO, frame)
            np.testing.assert_allclose(T[:3, 3], p, atol=1e-9)
            np.testing.assert_allclose(T[:3, :3], R, atol=1e-9)
        p, R = kin.camera_pose()
        T = buf.lookup(names.FRAME_TORSO, names.FRAME_CAMERA)
        np.testing.assert_allclose(T[:3, 3], p, atol=1e-9)
        np.testing.assert_allclose(T[:3, :3], R, atol=1e-9)
    # A joint without a measurement is not published (no made-up pose): its child is then unknown.
    q.pop('LShSag')
    assert 'L_shoulder_sag' not in {c for _, c, _ in tree.moving(q)}


def test_bad_urdf_is_refused_by_name() -> None:
    with pytest.raises(UrdfTreeError, match='not XML'):
        parse_joints('<robot')
    with pytest.raises(UrdfTreeError, match="joint 'j': type 'floating'"):
        parse_joints('<robot><joint name="j" type="floating"><parent link="a"/><child link="b"/></joint></robot>')
    with pytest.raises(UrdfTreeError, match="joint 'j': origin xyz"):
        parse_joints('<robot><joint name="j" type="fixed"><parent link="a"/><child link="b"/>'
                     '<origin xyz="0 nan 0"/></joint></robot>')
    with pytest.raises(UrdfTreeError, match='zero axis'):
        parse_joints('<robot><joint name="j" type="revolute"><parent link="a"/><child link="b"/>'
                     '<axis xyz="0 0 0"/></joint></robot>')
    two = ('<robot><joint name="j" type="fixed"><parent link="a"/><child link="c"/></joint>'
           '<joint name="k" type="fixed"><parent link="b"/><child link="c"/></joint></robot>')
    with pytest.raises(UrdfTreeError, match="link 'c' is the child of more than one joint"):
        RobotTree(two)


def test_buffer_interpolates_holds_statics_and_refuses_to_extrapolate() -> None:
    buf = TfBuffer()
    Ts = np.eye(4)
    Ts[:3, 3] = (0.0, 0.0, 1.0)
    buf.add('base', 'torso', 0.0, Ts, static=True)

    def yaw(a: float, x: float) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = quaternion_to_matrix(0.0, 0.0, math.sin(a / 2), math.cos(a / 2))
        T[:3, 3] = (x, 0.0, 0.0)
        return T

    buf.add('torso', 'hand', 1.0, yaw(0.0, 0.0))
    buf.add('torso', 'hand', 2.0, yaw(math.pi / 2, 1.0))
    T = buf.lookup('base', 'hand', 1.5)
    np.testing.assert_allclose(T[:3, 3], (0.5, 0.0, 1.0), atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], yaw(math.pi / 4, 0.0)[:3, :3], atol=1e-12)
    np.testing.assert_allclose(buf.lookup('hand', 'base', 2.0), np.linalg.inv(buf.lookup('base', 'hand', 2.0)))
    np.testing.assert_allclose(buf.lookup('base', 'torso', 100.0), Ts)              # static: any time
    with pytest.raises(TfLookupError, match='known only until 2.000000 s'):
        buf.lookup('base', 'hand', 2.5)
    with pytest.raises(TfLookupError, match='known only from 1.000000 s'):
        buf.lookup('base', 'hand', 0.5)
    with pytest.raises(TfLookupError, match="frame 'nowhere' unknown"):
        buf.lookup('base', 'nowhere', 1.0)
    buf.add('map', 'marker', 0.0, np.eye(4), static=True)
    with pytest.raises(TfLookupError, match='not connected'):
        buf.lookup('base', 'marker')
    with pytest.raises(ValueError, match="frame 'hand': parent 'base'"):
        buf.add('base', 'hand', 3.0, np.eye(4))


def test_buffer_cache_time_drops_old_samples_and_keeps_the_window() -> None:
    """A live buffer (markers_node) keeps ``cache_time`` of history, as tf2's does: older samples are gone, the
    window still interpolates; a bag reader's buffer (None) keeps everything."""
    live, full = TfBuffer(cache_time=2.0), TfBuffer()
    for k in range(101):                         # 0 .. 10 s at 10 Hz, x = t
        T = np.eye(4)
        T[0, 3] = 0.1 * k
        live.add('torso', 'hand', 0.1 * k, T)
        full.add('torso', 'hand', 0.1 * k, T)
    assert live.lookup('torso', 'hand', 9.05)[0, 3] == pytest.approx(9.05)
    with pytest.raises(TfLookupError, match='known only from'):
        live.lookup('torso', 'hand', 7.5)
    assert full.lookup('torso', 'hand', 0.55)[0, 3] == pytest.approx(0.55)
