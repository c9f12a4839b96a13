"""The CDR codecs of the 1 kHz streams (transport/cdr.py) against rclpy's own serializer."""
from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from coman_valve_msgs.msg import ArmImpedance, ArmTargets, ImpedanceState, JointImpedanceCommand
from geometry_msgs.msg import WrenchStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState

from coman_valve_ros.transport import cdr

NAME_SETS = [['a'], ['ab', 'cde', 'LShSag', 'RElbj'], [f'joint_{i}' * (i % 3 + 1) for i in range(33)]]


@pytest.mark.parametrize('names', NAME_SETS)
@pytest.mark.parametrize('frame', ['', 'torso', 'abc'])
def test_joint_state_round_trips(names: list[str], frame: str) -> None:
    rng = np.random.default_rng(len(names))
    n = len(names)
    p, v, e = rng.normal(size=(3, n))
    raw = cdr.Encoder(cdr.JOINT_STATE, frame, {'position': n, 'velocity': n, 'effort': n}, name=names).encode(
        12, 345678901, position=p, velocity=v, effort=e)
    msg = deserialize_message(raw, JointState)                     # rclpy reads what we write ...
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (12, 345678901, frame)
    assert list(msg.name) == names
    np.testing.assert_array_equal(msg.position, p)
    np.testing.assert_array_equal(msg.velocity, v)
    np.testing.assert_array_equal(msg.effort, e)
    dec = cdr.Decoder(cdr.JOINT_STATE)
    for k in range(3):                                             # ... and we read what rclpy writes
        msg.position = (p + k).tolist()
        msg.header.stamp.sec = k
        s = dec.decode(serialize_message(msg))
        assert s['name'] == tuple(names) and s['frame_id'] == frame and (s['sec'], s['nanosec']) == (k, 345678901)
        np.testing.assert_array_equal(s['position'], p + k)
        np.testing.assert_array_equal(s['effort'], e)
        assert s.stamp_ns == k * 1_000_000_000 + 345678901


def test_joint_state_decoder_notices_a_new_sender_or_layout() -> None:
    dec = cdr.Decoder(cdr.JOINT_STATE)
    a = JointState(name=['x', 'y'], position=[1.0, 2.0], velocity=[0.0, 0.0], effort=[3.0, 4.0])
    b = JointState(name=['x', 'z'], position=[5.0, 6.0], velocity=[0.0, 0.0], effort=[7.0, 8.0])
    c = JointState(name=['x', 'y'], position=[1.0, 2.0], velocity=[0.0, 0.0, 9.0, 9.0], effort=[])  # same size
    d = JointState(name=['x', 'y'], position=[], velocity=[], effort=[])
    for m in (a, b, a, c, a, d, c):
        s = dec.decode(serialize_message(m))
        assert s['name'] == tuple(m.name)
        for f in ('position', 'velocity', 'effort'):
            np.testing.assert_array_equal(s[f], np.array(getattr(m, f), dtype=float))


def test_wrench_round_trips() -> None:
    for frame in ('', 'l', 'left_ft_sensor'):
        w = np.array([1.0, -2.0, 3.5, 0.1, -0.2, 0.3])
        raw = cdr.Encoder(cdr.WRENCH_STAMPED, frame).encode(3, 7, wrench=w)
        msg = deserialize_message(raw, WrenchStamped)
        f, t = msg.wrench.force, msg.wrench.torque
        assert [f.x, f.y, f.z, t.x, t.y, t.z] == w.tolist() and msg.header.frame_id == frame
        np.testing.assert_array_equal(cdr.Decoder(cdr.WRENCH_STAMPED).decode(serialize_message(msg))['wrench'], w)
        np.testing.assert_array_equal(cdr.Decoder(cdr.WRENCH_STAMPED).decode(raw)['wrench'], w)


@pytest.mark.parametrize('frame', ['', 'base', 'waist_imu'])
def test_imu_round_trips(frame: str) -> None:
    quat, gyro, acc = np.array([0.1, -0.2, 0.3, 0.9]), np.array([1e-3, -2.5, 7.0]), np.array([0.2, -0.1, 9.81])
    raw = cdr.Encoder(cdr.IMU, frame).encode(-4, 999_999_999, orientation=quat, angular_velocity=gyro,
                                             linear_acceleration=acc)
    msg = deserialize_message(raw, Imu)
    o, w, a = msg.orientation, msg.angular_velocity, msg.linear_acceleration
    assert [o.x, o.y, o.z, o.w] == quat.tolist() and [w.x, w.y, w.z] == gyro.tolist()
    assert [a.x, a.y, a.z] == acc.tolist()
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (-4, 999_999_999, frame)
    for cov in (msg.orientation_covariance, msg.angular_velocity_covariance, msg.linear_acceleration_covariance):
        assert list(cov) == [0.0] * 9
    assert len(raw) == len(serialize_message(msg))          # (alignment padding is unspecified, not compared)
    s = cdr.Decoder(cdr.IMU).decode(serialize_message(msg))
    np.testing.assert_array_equal(s['linear_acceleration'], acc)
    np.testing.assert_array_equal(s['orientation_covariance'], np.zeros(9))


def test_clock_is_what_rclpy_writes() -> None:
    for sec, nsec in ((0, 0), (12, 345_678_901), (2**31 - 1, 999_999_999)):
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = sec, nsec
        assert cdr.encode_clock(sec, nsec) == serialize_message(msg)
        back = deserialize_message(cdr.encode_clock(sec, nsec), Clock)
        assert (back.clock.sec, back.clock.nanosec) == (sec, nsec)


@pytest.mark.parametrize('n', [0, 14])
def test_joint_impedance_command_round_trips(n: int) -> None:
    names = [f'J{i}' for i in range(14)]
    rng = np.random.default_rng(n)
    fields = ('position', 'velocity', 'stiffness', 'damping', 'effort')
    vals = {f: rng.normal(size=n) for f in fields}
    enc = cdr.Encoder(cdr.JOINT_IMPEDANCE_COMMAND, '', dict.fromkeys(fields, n), name=names)
    msg = deserialize_message(enc.encode(5, 6, **vals), JointImpedanceCommand)
    assert list(msg.name) == names and (msg.header.stamp.sec, msg.header.stamp.nanosec) == (5, 6)
    dec = cdr.Decoder(cdr.JOINT_IMPEDANCE_COMMAND)
    for _ in range(2):
        s = dec.decode(serialize_message(msg))
        for f in fields:
            np.testing.assert_array_equal(getattr(msg, f), vals[f])
            np.testing.assert_array_equal(s[f], vals[f])


@pytest.mark.parametrize('phase', ['hold', 'reach', 'rotate'])
@pytest.mark.parametrize('reset', [False, True])
def test_arm_targets_round_trip(phase: str, reset: bool) -> None:
    names = [f'A{i}' for i in range(14)]
    rng = np.random.default_rng(1)
    q, qd, lh, rh = rng.normal(size=14), rng.normal(size=14), rng.normal(size=7), rng.normal(size=7)
    enc = cdr.Encoder(cdr.ARM_TARGETS, 'torso', {'position': 14, 'velocity': 14}, phase=phase, joint_names=names)
    raw = enc.encode(1, 2, position=q, velocity=qd, left_hand=lh, right_hand=rh, reset_stiffness_adaptation=reset)
    msg = deserialize_message(raw, ArmTargets)
    assert msg.phase == phase and list(msg.joint_names) == names and msg.reset_stiffness_adaptation == reset
    assert msg.header.frame_id == 'torso'
    p, o = msg.left_hand.position, msg.left_hand.orientation
    assert [p.x, p.y, p.z, o.x, o.y, o.z, o.w] == lh.tolist()
    np.testing.assert_array_equal(msg.velocity, qd)
    dec = cdr.Decoder(cdr.ARM_TARGETS)
    for _ in range(2):
        s = dec.decode(serialize_message(msg))
        assert s['phase'] == phase and s['reset_stiffness_adaptation'] == reset and s['frame_id'] == 'torso'
        np.testing.assert_array_equal(s['right_hand'], rh)
        np.testing.assert_array_equal(s['position'], q)


def test_bad_bytes_raise_cdr_error() -> None:
    raw = serialize_message(JointState(name=['x', 'y'], position=[1.0, 2.0]))
    dec = cdr.Decoder(cdr.JOINT_STATE)
    for bad in (b'', b'\x01\x01\x00\x00' + raw[4:], raw[:30], raw[:-12], raw[:12] + b'\xff\xff\xff\x7f' + raw[16:]):
        with pytest.raises(cdr.CdrError):
            dec.decode(bad)
    with pytest.raises(cdr.CdrError):
        cdr.Decoder(cdr.WRENCH_STAMPED).decode(b'\x00\x01\x00\x00')
    enc = cdr.Encoder(cdr.JOINT_STATE, '', {'position': 2, 'velocity': 2, 'effort': 2}, name=['x', 'y'])
    with pytest.raises(ValueError, match='position'):
        enc.encode(0, 0, position=np.zeros(3), velocity=np.zeros(2), effort=np.zeros(2))


class _Logger:
    def __init__(self) -> None:
        self.errors: list[str] = []

    def error(self, text: str, **_: object) -> None:
        self.errors.append(text)


class _Node:
    def __init__(self) -> None:
        self.logger = _Logger()

    def get_logger(self) -> _Logger:
        return self.logger


def test_node_fallback_gives_the_same_fields_and_drops_garbage() -> None:
    """decode_raw (the nodes' boundary): what rclpy's deserializer gives on the fallback path has the same keys
    and values as the template decoder; bytes neither can read are dropped with a logged reason."""
    from coman_valve_ros.nodes.common import decode_raw, sample_of

    t = ArmTargets(phase='rotate', joint_names=['a', 'b'], position=[1.0, 2.0], velocity=[0.5, 0.25],
                   reset_stiffness_adaptation=True)
    t.header.frame_id = 'torso'
    t.left_hand.position.x, t.left_hand.orientation.w, t.right_hand.orientation.z = 0.3, 1.0, -1.0
    js = JointState(name=['x'], position=[1.0], velocity=[2.0], effort=[3.0])
    cmd = JointImpedanceCommand(name=['x'], position=[1.0], velocity=[0.0], stiffness=[100.0], damping=[2.0],
                                effort=[0.0])
    for msg, layout in ((t, cdr.ARM_TARGETS), (js, cdr.JOINT_STATE), (cmd, cdr.JOINT_IMPEDANCE_COMMAND)):
        a = cdr.Decoder(layout).decode(serialize_message(msg))
        b = sample_of(msg, layout)
        assert set(a) == set(b)
        for k in a:
            np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]), err_msg=k)
    node = _Node()
    assert decode_raw(node, serialize_message(js), cdr.Decoder(cdr.JOINT_STATE), JointState)['name'] == ('x',)
    assert decode_raw(node, b'\x00\x01\x00\x00\x01', cdr.Decoder(cdr.JOINT_STATE), JointState) is None
    assert len(node.logger.errors) == 1 and 'JointState dropped' in node.logger.errors[0]
    # A joint name that is not UTF-8 (hand-made bytes): a CdrError for the decoder, then whatever rclpy's
    # deserializer makes of it; never an exception into the node's callback.
    raw = serialize_message(JointImpedanceCommand(name=['ab'], position=[1.0]))
    bad = raw.replace(b'ab\x00', b'\xff\xfe\x00')
    with pytest.raises(cdr.CdrError, match='not UTF-8'):
        cdr.Decoder(cdr.JOINT_IMPEDANCE_COMMAND).decode(bad)
    out = decode_raw(node, bad, cdr.Decoder(cdr.JOINT_IMPEDANCE_COMMAND), JointImpedanceCommand)
    assert out is None or out['name'] != ('ab',)
    # The cached path checks the encapsulation too: the same bytes marked big-endian are not read as little.
    dec = cdr.Decoder(cdr.JOINT_STATE)
    good = serialize_message(js)
    dec.decode(good)
    with pytest.raises(cdr.CdrError, match='little-endian'):
        dec.decode(good[:1] + b'\x00' + good[2:])


@pytest.mark.parametrize('frames', [('torso', 'torso'), ('left_hand', 'right_hand')])
@pytest.mark.parametrize('n_joints', [7, 0])
def test_impedance_state_is_what_rclpy_writes(frames: tuple[str, str], n_joints: int) -> None:
    rng = np.random.default_rng(2)
    text = {'phase': 'rotate', 'mapping': 'realized'}
    numbers: dict = {'e_x': 0.004, 'k_x_d': 812.5, 'adapting': True}
    msg = ImpedanceState(phase='rotate', mapping='realized', e_x=0.004, k_x_d=812.5, adapting=True)
    msg.header.stamp.sec, msg.header.stamp.nanosec = 12, 345
    lengths = {}
    for arm, frame in zip(('left', 'right'), frames):
        a = ArmImpedance(frame_id=frame, joint_names=[f'{arm}{i}' for i in range(n_joints)])
        text[f'{arm}.frame_id'], text[f'{arm}.joint_names'] = frame, list(a.joint_names)
        for f in ('desired_stiffness', 'realized_stiffness', 'desired_damping'):
            m = rng.normal(size=(6, 6))
            setattr(a, f, m.reshape(36))
            numbers[f'{arm}.{f}'] = m            # a 6x6 matrix goes in row-major, as the planner hands it over
        for f in ('joint_stiffness', 'joint_damping'):
            v = rng.uniform(1.0, 900.0, size=n_joints)
            setattr(a, f, v.tolist())
            numbers[f'{arm}.{f}'], lengths[f'{arm}.{f}'] = v, n_joints
        a.tracking_error_x, a.stiffness_fit_error = rng.uniform(size=2).tolist()
        numbers[f'{arm}.tracking_error_x'] = np.array([a.tracking_error_x])
        numbers[f'{arm}.stiffness_fit_error'] = np.array([a.stiffness_fit_error])
        setattr(msg, arm, a)
    enc = cdr.Encoder(cdr.IMPEDANCE_STATE, '', lengths, **text)
    raw = enc.encode(12, 345, **numbers)
    # Fields, not bytes: rclpy leaves its alignment padding uninitialised.
    assert len(raw) == len(serialize_message(msg))
    assert deserialize_message(raw, ImpedanceState) == msg
    with pytest.raises(ValueError, match='encode-only'):
        cdr.Decoder(cdr.IMPEDANCE_STATE)
