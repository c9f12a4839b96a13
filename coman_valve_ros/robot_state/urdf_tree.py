"""The URDF's kinematic tree, one transform per joint, as robot_state_publisher publishes it (pure).

Each joint gives ``parent link -> child link`` = its ``<origin>`` times its motion: a rotation by the joint
angle about ``<axis>`` (revolute, continuous) or a translation along it (prismatic). Fixed joints go to
/tf_static once, the others to /tf from joint_states. Floating and planar joints are not in the COMAN model
and are refused by name.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

MOVING_TYPES = ('revolute', 'continuous', 'prismatic')


class UrdfTreeError(ValueError):
    """A URDF this module does not turn into a transform tree; ``joint`` names the joint ('' for the file)."""

    def __init__(self, message: str, joint: str = '') -> None:
        super().__init__(message)
        self.joint = joint


@dataclass(frozen=True)
class UrdfJoint:
    """One URDF joint: ``origin`` [4, 4] (parent link -> joint frame at zero motion, [m]), unit ``axis`` [3] in
    the joint frame, ``type`` one of 'fixed' or :data:`MOVING_TYPES`."""

    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray

    def transform(self, position: float = 0.0) -> np.ndarray:
        """``parent -> child`` [4, 4] at joint ``position`` [rad] or [m] (ignored for a fixed joint)."""
        if self.type == 'fixed':
            return self.origin
        motion = np.eye(4)
        if self.type == 'prismatic':
            motion[:3, 3] = self.axis * position
        else:
            motion[:3, :3] = _axis_angle(self.axis, position)
        return self.origin @ motion


def _rpy(r: float, p: float, y: float) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes x, y, z) -> rotation matrix."""
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    x, y, z = axis
    c, s = math.cos(angle), math.sin(angle)
    C = 1.0 - c
    return np.array([[c + x * x * C, x * y * C - z * s, x * z * C + y * s],
                     [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
                     [z * x * C - y * s, z * y * C + x * s, c + z * z * C]])


def _floats(text: str | None, n: int, what: str, joint: str) -> list[float]:
    values = [float(v) for v in (text or '').split()] if text else [0.0] * n
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise UrdfTreeError(f'joint {joint!r}: {what} {text!r} is not {n} finite numbers', joint)
    return values


def parse_joints(urdf_xml: str) -> list[UrdfJoint]:
    """The joints of a URDF document, in file order. Raises :class:`UrdfTreeError` on a malformed file or
    joint (missing parent/child, bad origin or axis, a zero axis, an unsupported type)."""
    try:
        root = ET.fromstring(urdf_xml)
    except ET.ParseError as exc:
        raise UrdfTreeError(f'URDF is not XML: {exc}') from exc
    if root.tag != 'robot':
        raise UrdfTreeError(f'URDF root element is <{root.tag}>, not <robot>')
    joints = []
    for el in root.findall('joint'):
        name, kind = el.get('name', ''), el.get('type', '')
        if kind not in ('fixed', *MOVING_TYPES):
            raise UrdfTreeError(f'joint {name!r}: type {kind!r} is not supported (fixed, {", ".join(MOVING_TYPES)})',
                                name)
        parent, child = el.find('parent'), el.find('child')
        if parent is None or child is None or not parent.get('link') or not child.get('link'):
            raise UrdfTreeError(f'joint {name!r}: no parent or child link', name)
        origin = el.find('origin')
        xyz = _floats(origin.get('xyz') if origin is not None else None, 3, 'origin xyz', name)
        rpy = _floats(origin.get('rpy') if origin is not None else None, 3, 'origin rpy', name)
        axis_el = el.find('axis')
        axis = np.array(_floats(axis_el.get('xyz') if axis_el is not None else '1 0 0', 3, 'axis', name))
        norm = float(np.linalg.norm(axis))
        if kind != 'fixed' and norm < 1e-9:
            raise UrdfTreeError(f'joint {name!r}: zero axis', name)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = _rpy(*rpy), xyz
        joints.append(UrdfJoint(name, kind, parent.get('link'), child.get('link'), T,
                                axis / norm if norm > 0 else axis))
    return joints


class RobotTree:
    """The transforms of a URDF's joint tree: :meth:`fixed` once, :meth:`moving` per joint_states sample."""

    def __init__(self, urdf_xml: str) -> None:
        self.joints = parse_joints(urdf_xml)
        children = [j.child for j in self.joints]
        if len(set(children)) != len(children):
            dup = next(c for c in children if children.count(c) > 1)
            raise UrdfTreeError(f'link {dup!r} is the child of more than one joint: not a tree')
        self.root = sorted({j.parent for j in self.joints} - set(children))
        self.movable = tuple(j.name for j in self.joints if j.type != 'fixed')

    def fixed(self) -> list[tuple[str, str, np.ndarray]]:
        """``(parent, child, T [4, 4])`` of every fixed joint (/tf_static)."""
        return [(j.parent, j.child, j.origin) for j in self.joints if j.type == 'fixed']

    def moving(self, positions: Mapping[str, float]) -> list[tuple[str, str, np.ndarray]]:
        """``(parent, child, T [4, 4])`` of every moving joint with a finite entry in ``positions`` (joint name
        -> [rad] or [m]; /tf). Joints without one are left out: a transform that was not measured is not
        published (tf2 then reports the gap instead of a made-up pose)."""
        out = []
        for j in self.joints:
            if j.type == 'fixed':
                continue
            q = positions.get(j.name)
            if q is not None and math.isfinite(q):
                out.append((j.parent, j.child, j.transform(float(q))))
        return out


def link_poses(tree: RobotTree, positions: Mapping[str, float]) -> dict[str, np.ndarray]:
    """Every link's pose [4, 4] [m] in the tree's (first) root link at joint ``positions`` (name -> [rad] or
    [m]); a moving joint without a finite position is drawn at zero (a viewer shows the robot whole)."""
    children: dict[str, list[UrdfJoint]] = {}
    for j in tree.joints:
        children.setdefault(j.parent, []).append(j)
    root = tree.root[0] if tree.root else ''
    poses, todo = {root: np.eye(4)}, [root]
    while todo:
        parent = todo.pop()
        for j in children.get(parent, []):
            q = positions.get(j.name, 0.0)
            poses[j.child] = poses[parent] @ j.transform(float(q) if math.isfinite(q) else 0.0)
            todo.append(j.child)
    return poses


@dataclass(frozen=True)
class UrdfVisual:
    """One ``<visual>`` of a link: ``shape`` 'box' (``size`` x y z), 'cylinder' (radius, length; along z) or
    'sphere' (radius), at ``origin`` [4, 4] in the link frame [m], colour ``rgba`` [0..1]."""

    link: str
    shape: str
    size: tuple[float, ...]
    origin: np.ndarray
    rgba: tuple[float, float, float, float]


def parse_visuals(urdf_xml: str) -> list[UrdfVisual]:
    """The box, cylinder and sphere visuals of a URDF (meshes are skipped: this model has none)."""
    try:
        root = ET.fromstring(urdf_xml)
    except ET.ParseError as exc:
        raise UrdfTreeError(f'URDF is not XML: {exc}') from exc
    out = []
    for link in root.findall('link'):
        name = link.get('name', '')
        for vis in link.findall('visual'):
            geo = vis.find('geometry')
            shape = next(iter(geo), None) if geo is not None else None
            if shape is None or shape.tag not in ('box', 'cylinder', 'sphere'):
                continue
            if shape.tag == 'box':
                size = tuple(_floats(shape.get('size'), 3, 'box size', name))
            elif shape.tag == 'cylinder':
                size = (float(shape.get('radius', 0)), float(shape.get('length', 0)))
            else:
                size = (float(shape.get('radius', 0)),)
            origin = vis.find('origin')
            T = np.eye(4)
            T[:3, :3] = _rpy(*_floats(origin.get('rpy') if origin is not None else None, 3, 'visual rpy', name))
            T[:3, 3] = _floats(origin.get('xyz') if origin is not None else None, 3, 'visual xyz', name)
            color = vis.find('material/color')
            rgba = tuple(_floats(color.get('rgba'), 4, 'rgba', name)) if color is not None else (0.7, 0.7, 0.7, 1.0)
            out.append(UrdfVisual(name, shape.tag, size, T, rgba))  # type: ignore[arg-type]
    return out
