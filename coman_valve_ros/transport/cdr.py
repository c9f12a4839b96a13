"""Serialized (CDR) form of the 1 kHz control messages and the simulator's other periodic streams, without
building Python message objects.

Why: at 1 kHz each of sim_node, manipulation_node and impedance_planner_node spent 25-50 % of its CPU in
rclpy's message conversion (Python message <-> C struct <-> CDR) of sensor_msgs/JointState (33 names),
geometry_msgs/WrenchStamped, coman_valve_msgs/ArmTargets and JointImpedanceCommand; in sim_node the typed
sensor_msgs/Imu (200 Hz) and rosgraph_msgs/Clock cost ~0.1 ms per publish in the conversion alone, the IMU
message's construction as much again (:data:`IMU`, :func:`encode_clock`). rclpy publishes ``bytes``
as they are and hands ``raw=True`` subscriptions the bytes, so these nodes encode from numpy into a per-content
template (names and strings fixed, numbers patched in) and decode straight into numpy views. The wire format
is unchanged: every other subscriber (recorder, ``ros2 topic echo``, tests) sees ordinary messages.

Format: XCDR1 little-endian as ROS 2 (Fast DDS) writes it: a 4-byte encapsulation header ``00 01 00 00``, then
the fields in order, each primitive aligned to its size counted from the end of that header; strings are
``uint32 length (with NUL) + bytes + NUL``; sequences ``uint32 count`` then the elements (doubles aligned to 8
when there is at least one). Anything else (big-endian, truncated, a count that does not fit) raises
:class:`CdrError`; the nodes then fall back to rclpy's deserializer, which gives the authoritative error.

Pure module (no rclpy); ``test_transport_cdr.py`` checks every codec against rclpy's own serializer.
"""
from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

_HEADER = b'\x00\x01\x00\x00'          # CDR little-endian, no options
_U32 = struct.Struct('<I')
_STAMP = struct.Struct('<iI')          # builtin_interfaces/Time: int32 sec, uint32 nanosec


class CdrError(ValueError):
    """Bytes this module does not decode (the caller falls back to rclpy's deserializer)."""

    def __init__(self, what: str, offset: int, size: int) -> None:
        super().__init__(f'CDR {what} at byte {offset} of {size}')
        self.what, self.offset, self.size = what, offset, size


# ------------------------------------------------------------------------------------------ writer
class _Writer:
    """Builds a CDR buffer and remembers where the numbers go (offsets from the buffer start)."""

    def __init__(self) -> None:
        self.buf = bytearray(_HEADER)

    def _align(self, n: int) -> None:
        self.buf += b'\x00' * (-(len(self.buf) - 4) % n)

    def u32(self, v: int) -> int:
        self._align(4)
        off = len(self.buf)
        self.buf += _U32.pack(v)
        return off

    def stamp(self) -> int:
        self._align(4)
        off = len(self.buf)
        self.buf += _STAMP.pack(0, 0)
        return off

    def string(self, s: str) -> None:
        b = s.encode('utf-8')
        self.u32(len(b) + 1)
        self.buf += b + b'\x00'

    def strings(self, items: Sequence[str]) -> None:
        self.u32(len(items))
        for s in items:
            self.string(s)

    def doubles(self, n: int) -> int:
        """Sequence of n doubles (zeros); returns the offset of its first element."""
        self.u32(n)
        if n:
            self._align(8)
        off = len(self.buf)
        self.buf += bytes(8 * n)
        return off

    def fixed_doubles(self, n: int) -> int:
        """n doubles of a struct (no count); returns the offset of the first."""
        self._align(8)
        off = len(self.buf)
        self.buf += bytes(8 * n)
        return off

    def boolean(self) -> int:
        off = len(self.buf)
        self.buf += b'\x00'
        return off


# ------------------------------------------------------------------------------------------ reader
class _Reader:
    __slots__ = ('raw', 'pos', 'size')

    def __init__(self, raw: bytes, pos: int = 4) -> None:
        if len(raw) < 4 or raw[0] != 0 or raw[1] != 1:
            raise CdrError('encapsulation is not CDR little-endian', 0, len(raw))
        self.raw, self.pos, self.size = raw, pos, len(raw)

    def _need(self, n: int, what: str) -> int:
        p = self.pos
        if p + n > self.size:
            raise CdrError(f'truncated {what}', p, self.size)
        self.pos = p + n
        return p

    def _align(self, n: int) -> None:
        self.pos += -(self.pos - 4) % n

    def u32(self, what: str = 'count') -> int:
        self._align(4)
        return _U32.unpack_from(self.raw, self._need(4, what))[0]

    def stamp(self) -> tuple[int, int]:
        self._align(4)
        return _STAMP.unpack_from(self.raw, self._need(8, 'stamp'))

    def string(self) -> str:
        n = self.u32('string length')
        p = self._need(n, 'string')
        if n == 0 or self.raw[p + n - 1] != 0:
            raise CdrError('string without NUL', p, self.size)
        try:
            return self.raw[p:p + n - 1].decode('utf-8')
        except UnicodeDecodeError:
            raise CdrError('string that is not UTF-8', p, self.size) from None

    def strings(self) -> tuple[str, ...]:
        n = self.u32('string count')
        if 5 * n > self.size - self.pos:
            raise CdrError(f'string count {n}', self.pos, self.size)
        return tuple(self.string() for _ in range(n))

    def doubles(self) -> tuple[int, int, int]:
        """A double sequence: (offset of its count, offset of its first element, count)."""
        self._align(4)
        c = self.pos
        n = self.u32('double count')
        if n:
            self._align(8)
        return c, self._need(8 * n, f'{n} doubles'), n

    def fixed_doubles(self, n: int) -> int:
        """n doubles of a struct (no count): the offset of the first."""
        self._align(8)
        return self._need(8 * n, f'{n} doubles')

    def boolean(self) -> int:
        """A bool: its offset."""
        return self._need(1, 'bool')


def _view(raw: bytes, off: int, n: int) -> np.ndarray:
    return np.frombuffer(raw, dtype='<f8', count=n, offset=off)


# ------------------------------------------------------------------------------------- message layouts
@dataclass(frozen=True)
class Layout:
    """A message as CDR sees it: ``std_msgs/Header`` first, then ``text`` fields (each 'string' or 'strings'),
    then ``numbers`` fields (each ('seq', name): float64[], ('fixed', name, n): n float64 of nested structs,
    ('zeros', name, n): the same, always zero when encoded, ('bool', name)). All the messages here have this
    shape: their text comes before their numbers, so one sender's messages share the bytes from the frame id
    to the first number."""

    type_name: str
    text: tuple[tuple[str, str], ...]          # (kind, field name)
    numbers: tuple[tuple, ...]


JOINT_STATE = Layout('sensor_msgs/msg/JointState', (('strings', 'name'),),
                     (('seq', 'position'), ('seq', 'velocity'), ('seq', 'effort')))
WRENCH_STAMPED = Layout('geometry_msgs/msg/WrenchStamped', (), (('fixed', 'wrench', 6),))
JOINT_IMPEDANCE_COMMAND = Layout('coman_valve_msgs/msg/JointImpedanceCommand', (('strings', 'name'),),
                                 (('seq', 'position'), ('seq', 'velocity'), ('seq', 'stiffness'),
                                  ('seq', 'damping'), ('seq', 'effort')))
#: the covariances stay zero (not reported, as sim_node always sent them)
IMU = Layout('sensor_msgs/msg/Imu', (),
             (('fixed', 'orientation', 4), ('zeros', 'orientation_covariance', 9),
              ('fixed', 'angular_velocity', 3), ('zeros', 'angular_velocity_covariance', 9),
              ('fixed', 'linear_acceleration', 3), ('zeros', 'linear_acceleration_covariance', 9)))
#: poses as 7 doubles: position x y z, orientation x y z w
ARM_TARGETS = Layout('coman_valve_msgs/msg/ArmTargets', (('string', 'phase'), ('strings', 'joint_names')),
                     (('seq', 'position'), ('seq', 'velocity'), ('fixed', 'left_hand', 7),
                      ('fixed', 'right_hand', 7), ('bool', 'reset_stiffness_adaptation')))


#: Its arms' strings sit between numbers, so the text goes in ``numbers`` too (('string' | 'strings', name): the
#: encoder's fixed text); ('fixed', name, 1) is a float64 field. Encode only: nothing decodes it at a high rate.
IMPEDANCE_STATE = Layout('coman_valve_msgs/msg/ImpedanceState', (), (
    ('string', 'phase'), ('string', 'mapping'),
    *((kind, f'{arm}.{name}', *n) for arm in ('left', 'right') for kind, name, *n in (
        ('string', 'frame_id'), ('fixed', 'desired_stiffness', 36), ('fixed', 'realized_stiffness', 36),
        ('fixed', 'desired_damping', 36), ('strings', 'joint_names'), ('seq', 'joint_stiffness'),
        ('seq', 'joint_damping'), ('fixed', 'tracking_error_x', 1), ('fixed', 'stiffness_fit_error', 1))),
    ('fixed', 'e_x', 1), ('fixed', 'k_x_d', 1), ('bool', 'adapting')))


class Sample(dict):
    """A decoded message: ``sec``, ``nanosec`` (header stamp [s], [ns]), ``frame_id``, the text fields (str,
    tuple of str), float64 fields as read-only numpy views of the bytes, bool fields as bool."""

    __slots__ = ()

    @property
    def stamp_ns(self) -> int:
        return self['sec'] * 1_000_000_000 + self['nanosec']


class Encoder:
    """Serializes one :class:`Layout` with fixed text (frame id, strings) and fixed sequence lengths: a template
    built once, whose stamp and numbers :meth:`encode` patches."""

    def __init__(self, layout: Layout, frame_id: str = '', lengths: dict[str, int] | None = None,
                 **text: str | Sequence[str]) -> None:
        w = _Writer()
        self._stamp = w.stamp()
        w.string(frame_id)
        for kind, name in layout.text:
            v = text[name]
            w.string(v) if kind == 'string' else w.strings(list(v))  # type: ignore[arg-type]
        lengths = lengths or {}
        slots = []
        for item in layout.numbers:
            kind, name = item[0], item[1]
            if kind in ('string', 'strings'):   # fixed text between numbers (IMPEDANCE_STATE)
                v = text[name]
                w.string(v) if kind == 'string' else w.strings(list(v))  # type: ignore[arg-type]
            elif kind == 'seq':
                n = int(lengths[name])
                slots.append((name, 'f', w.doubles(n), n))
            elif kind == 'fixed':
                slots.append((name, 'f', w.fixed_doubles(item[2]), item[2]))
            elif kind == 'zeros':
                w.fixed_doubles(item[2])        # left as zeros in the template
            else:
                slots.append((name, 'b', w.boolean(), 1))
        self.layout = layout
        self._template = bytes(w.buf)
        self._slots = tuple(slots)

    def encode(self, sec: int, nanosec: int, **numbers: np.ndarray | bool) -> bytes:
        """Serialized message with stamp ``sec`` [s] + ``nanosec`` [ns]; every number field must be given (float64
        fields with their template length), except the sequences of length 0."""
        buf = bytearray(self._template)
        _STAMP.pack_into(buf, self._stamp, sec, nanosec)
        for name, kind, off, n in self._slots:
            if kind == 'f' and n == 0:          # an empty sequence has nothing to patch
                continue
            v = numbers.get(name)
            if v is None:
                raise ValueError(f'{self.layout.type_name}: {name} not given')
            if kind == 'b':
                buf[off] = 1 if v else 0
            else:
                _put(buf, off, n, v, name)  # type: ignore[arg-type]
        return bytes(buf)


class Decoder:
    """Deserializes one :class:`Layout` into :class:`Sample` views. The text of a sender's messages is parsed
    once: later messages whose bytes from the frame id to the first number are identical (one memcmp) and
    whose sequence counts match reuse it and the number offsets."""

    def __init__(self, layout: Layout) -> None:
        if any(item[0] in ('string', 'strings') for item in layout.numbers):
            raise ValueError(f'{layout.type_name}: text among the numbers is encode-only')
        self.layout = layout
        self._prefix = b''
        self._cache: tuple | None = None

    def decode(self, raw: bytes) -> Sample:
        """Raises :class:`CdrError` on bytes it does not decode."""
        c = self._cache
        if not (c is not None and len(raw) == c[0] and raw[1] == 1 and raw.startswith(self._prefix, 12)
                and all(_U32.unpack_from(raw, off)[0] == n for off, n in c[2])):
            c = self._parse(raw)
        _, text, _, slots = c
        out = Sample(text)
        out['sec'], out['nanosec'] = _STAMP.unpack_from(raw, 4)
        for name, kind, off, n in slots:
            out[name] = _view(raw, off, n) if kind == 'f' else raw[off] != 0
        return out

    def _parse(self, raw: bytes) -> tuple:
        """Read the text and locate the numbers of ``raw``; cache them (the sender's next messages match)."""
        r = _Reader(raw)
        r.stamp()
        text = {'frame_id': r.string()}
        for kind, name in self.layout.text:
            text[name] = r.string() if kind == 'string' else r.strings()
        end_text = r.pos
        counts, slots = [], []
        for item in self.layout.numbers:
            kind, name = item[0], item[1]
            if kind == 'seq':
                c0, off, n = r.doubles()
                counts.append((c0, n))
                slots.append((name, 'f', off, n))
            elif kind in ('fixed', 'zeros'):
                slots.append((name, 'f', r.fixed_doubles(item[2]), item[2]))
            else:
                slots.append((name, 'b', r.boolean(), 1))
        self._prefix = raw[12:end_text]
        self._cache = (len(raw), text, tuple(counts), tuple(slots))
        return self._cache


def peek_stamp(raw: bytes) -> tuple[int, int]:
    """``(sec [s], nanosec [ns])`` of a serialized message that starts with a std_msgs/Header, without decoding
    the rest. Raises :class:`CdrError` on bytes that are not little-endian CDR or too short for a stamp."""
    return _Reader(raw).stamp()


def encode_clock(sec: int, nanosec: int) -> bytes:
    """A serialized rosgraph_msgs/Clock (no header: one builtin_interfaces/Time) for ``sec`` [s] + ``nanosec``
    [ns]."""
    return _HEADER + _STAMP.pack(sec, nanosec)


def _put(buf: bytearray, off: int, n: int, values: np.ndarray, what: str) -> None:
    v = np.asarray(values, dtype='<f8')
    if v.size != n:
        raise ValueError(f'{what}: {v.size} values for {n} slots')
    buf[off:off + 8 * n] = v.tobytes()
