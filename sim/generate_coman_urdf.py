#!/usr/bin/env python3
"""Generate ``sim/coman.urdf``: a COMAN-like humanoid (31 DOF + 2 x 4 SoftHand finger joints).

Kinematics follow the public COMAN description quoted in issue 3 (all lengths [m], angles [rad]);
masses are COMAN's (about 32 kg); inertias are those of solid boxes bounding each link's geometry.
Geometry uses only boxes, cylinders and spheres so that both PyBullet and urdfdom (Pinocchio) parse it.

Run ``python sim/generate_coman_urdf.py`` after editing; the generated file is committed.
No link is red (perception segments the red valve).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

# ----------------------------------------------------------------------------------------------
# Colours (RGBA). Nothing red: the valve rim/spokes are the only saturated red objects in the world.
WHITE = (0.85, 0.85, 0.88, 1.0)
GREY = (0.45, 0.47, 0.50, 1.0)
DARK = (0.15, 0.15, 0.17, 1.0)
BLUE = (0.20, 0.35, 0.70, 1.0)

# Effort [Nm] and velocity [rad/s] limits (COMAN-like actuators).
ARM_EFFORT = {'ShSag': 55.0, 'ShLat': 55.0, 'ShYaw': 30.0, 'Elbj': 30.0, 'ForearmPlate': 15.0,
              'Wrj1': 10.0, 'Wrj2': 10.0}
ARM_VELOCITY = {'ShSag': 6.0, 'ShLat': 6.0, 'ShYaw': 6.0, 'Elbj': 6.0, 'ForearmPlate': 8.0,
                'Wrj1': 8.0, 'Wrj2': 8.0}
LEG_EFFORT = 100.0
LEG_VELOCITY = 6.0
WAIST_EFFORT = 60.0
WAIST_VELOCITY = 4.0
NECK_EFFORT = 5.0
NECK_VELOCITY = 4.0
FINGER_EFFORT = 2.0
FINGER_VELOCITY = 10.0

# Camera: optical frame fixed to the torso on a mast. With the default stance the torso origin is
# 0.5168 + 0.1666 = 0.683 m above ground, so z = 0.597 puts the camera at ~1.28 m.
CAMERA_XYZ = (-0.03, 0.0, 0.597)
CAMERA_PITCH_DOWN = math.radians(30.0)   # coverage table in sim/README.md


@dataclass
class Geom:
    """One primitive: kind 'box' (size xyz), 'cylinder' (radius, length along local z), 'sphere'."""

    kind: str
    dims: tuple[float, ...]
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rgba: tuple[float, float, float, float] = WHITE
    collide: bool = True


@dataclass
class Link:
    name: str
    mass: float
    geoms: list[Geom] = field(default_factory=list)
    com: tuple[float, float, float] | None = None   # default: centre of the geometry's bounding box
    # Reflected rotor inertia of the joint driving this link [kg m^2] (added isotropically). COMAN's geared
    # motors make this dominate the distal joints; it also keeps the explicit 1 kHz joint impedance stable at
    # realistic gains (see sim/README.md).
    armature: float = 0.0


@dataclass
class Joint:
    name: str
    kind: str                      # revolute | fixed
    parent: str
    child: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    lower: float = 0.0
    upper: float = 0.0
    effort: float = 0.0
    velocity: float = 0.0


def _fmt(v) -> str:
    return ' '.join(f'{x:.12g}' for x in v)


def _bbox(link: Link) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Axis-aligned bounding box (min, max) of a link's geometry in its frame (rotations ignored
    except for cylinders along x/y given by rpy = +-pi/2)."""
    lo = [math.inf] * 3
    hi = [-math.inf] * 3
    for g in link.geoms:
        if g.kind == 'box':
            half = [d / 2 for d in g.dims]
        elif g.kind == 'sphere':
            half = [g.dims[0]] * 3
        else:  # cylinder along local z, possibly turned onto x or y
            r, length = g.dims
            half = [r, r, length / 2]
            if abs(abs(g.rpy[1]) - math.pi / 2) < 1e-6:
                half = [length / 2, r, r]
            elif abs(abs(g.rpy[0]) - math.pi / 2) < 1e-6:
                half = [r, length / 2, r]
        for i in range(3):
            lo[i] = min(lo[i], g.xyz[i] - half[i])
            hi[i] = max(hi[i], g.xyz[i] + half[i])
    if not link.geoms:
        return (-0.01, -0.01, -0.01), (0.01, 0.01, 0.01)
    return tuple(lo), tuple(hi)


def _inertial(link: Link) -> str:
    lo, hi = _bbox(link)
    size = [max(h - low, 0.01) for low, h in zip(lo, hi)]
    com = link.com or tuple((low + h) / 2 for low, h in zip(lo, hi))
    m = link.mass
    inertia = [[m * (size[1] ** 2 + size[2] ** 2) / 12, 0.0, 0.0],
               [0.0, m * (size[0] ** 2 + size[2] ** 2) / 12, 0.0],
               [0.0, 0.0, m * (size[0] ** 2 + size[1] ** 2) / 12]]
    # The rotor inertia is added isotropically: a rank-1 term about the axis alone would break the
    # triangle inequality of a rigid-body inertia, which Bullet rejects (it zeroes the tensor).
    for i in range(3):
        inertia[i][i] += link.armature
    (ixx, ixy, ixz), (_, iyy, iyz), (_, _, izz) = inertia
    return (f'    <inertial>\n      <origin xyz="{_fmt(com)}" rpy="0 0 0"/>\n'
            f'      <mass value="{m:.6g}"/>\n'
            f'      <inertia ixx="{ixx:.6g}" ixy="{ixy:.6g}" ixz="{ixz:.6g}" iyy="{iyy:.6g}" iyz="{iyz:.6g}"'
            f' izz="{izz:.6g}"/>\n    </inertial>\n')


def _geometry(g: Geom) -> str:
    if g.kind == 'box':
        return f'<box size="{_fmt(g.dims)}"/>'
    if g.kind == 'sphere':
        return f'<sphere radius="{g.dims[0]:.6g}"/>'
    return f'<cylinder radius="{g.dims[0]:.6g}" length="{g.dims[1]:.6g}"/>'


def _link_xml(link: Link) -> str:
    out = [f'  <link name="{link.name}">\n', _inertial(link)]
    for g in link.geoms:
        origin = f'<origin xyz="{_fmt(g.xyz)}" rpy="{_fmt(g.rpy)}"/>'
        out.append(f'    <visual>\n      {origin}\n      <geometry>{_geometry(g)}</geometry>\n'
                   f'      <material name="c{_fmt(g.rgba).replace(" ", "_")}">'
                   f'<color rgba="{_fmt(g.rgba)}"/></material>\n    </visual>\n')
        if g.collide:
            out.append(f'    <collision>\n      {origin}\n      <geometry>{_geometry(g)}</geometry>\n'
                       f'    </collision>\n')
    out.append('  </link>\n')
    return ''.join(out)


def _joint_xml(j: Joint) -> str:
    s = (f'  <joint name="{j.name}" type="{j.kind}">\n    <parent link="{j.parent}"/>\n'
         f'    <child link="{j.child}"/>\n    <origin xyz="{_fmt(j.xyz)}" rpy="{_fmt(j.rpy)}"/>\n')
    if j.kind == 'revolute':
        s += (f'    <axis xyz="{_fmt(j.axis)}"/>\n'
              f'    <limit lower="{j.lower:.6g}" upper="{j.upper:.6g}" effort="{j.effort:.6g}" '
              f'velocity="{j.velocity:.6g}"/>\n    <dynamics damping="0" friction="0"/>\n')
    return s + '  </joint>\n'


def segment(p0: tuple[float, float, float], p1: tuple[float, float, float], radius: float,
            rgba=WHITE, collide: bool = True) -> Geom:
    """A cylinder from p0 to p1 (axis-aligned segments only: along x, y or z)."""
    d = [b - a for a, b in zip(p0, p1)]
    mid = tuple((a + b) / 2 for a, b in zip(p0, p1))
    length = math.sqrt(sum(x * x for x in d))
    ax = max(range(3), key=lambda i: abs(d[i]))
    rpy = {0: (0.0, math.pi / 2, 0.0), 1: (math.pi / 2, 0.0, 0.0), 2: (0.0, 0.0, 0.0)}[ax]
    return Geom('cylinder', (radius, max(length, 1e-3)), mid, rpy, rgba, collide)


class _Builder:
    """Collects links and joints; ``rev`` / ``fixed`` append joints with the URDF fields in order."""

    def __init__(self) -> None:
        self.links: list[Link] = []
        self.joints: list[Joint] = []

    def rev(self, name, parent, child, xyz, axis, lower, upper, effort, velocity, rpy=(0.0, 0.0, 0.0)):
        self.joints.append(Joint(name, 'revolute', parent, child, xyz, rpy, axis, lower, upper, effort,
                                 velocity))

    def fixed(self, name, parent, child, xyz, rpy=(0.0, 0.0, 0.0)):
        self.joints.append(Joint(name, 'fixed', parent, child, xyz, rpy))


def _trunk(b: _Builder) -> None:
    """Waist (the root), torso, neck, head and the camera mast."""
    links, rev, fixed = b.links, b.rev, b.fixed
    # --- waist (root) and torso ---------------------------------------------------------------
    links.append(Link('base', 1.8, [Geom('box', (0.12, 0.20, 0.10), (0.0, 0.0, 0.04), rgba=GREY)],
                      com=(0.0, 0.0, 0.0)))  # COM at the link origin: PyBullet's base pose = link pose
    links.append(Link('imu_link', 0.0 + 1e-3, []))
    fixed('imu_joint', 'base', 'imu_link', (0.0, 0.0, 0.05))
    links.append(Link('waist_lat_link', 0.1, [Geom('sphere', (0.03,), rgba=DARK, collide=False)]))
    links.append(Link('waist_sag_link', 0.1, [Geom('sphere', (0.03,), rgba=DARK, collide=False)]))
    rev('WaistLat', 'base', 'waist_lat_link', (0.0203, 0.0, 0.1191),
        (math.cos(math.radians(20)), 0.0, math.sin(math.radians(20))), -0.52, 0.52,
        WAIST_EFFORT, WAIST_VELOCITY)
    rev('WaistSag', 'waist_lat_link', 'waist_sag_link', (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), -0.35, 0.87,
        WAIST_EFFORT, WAIST_VELOCITY)
    links.append(Link('torso', 6.4, [Geom('box', (0.14, 0.22, 0.22), (-0.01, 0.0, 0.09), rgba=WHITE)],
                      com=(-0.01, 0.0, 0.08)))
    rev('WaistYaw', 'waist_sag_link', 'torso', (0.0, 0.0, 0.0475), (0.0, 0.0, 1.0), -1.40, 1.40,
        WAIST_EFFORT, WAIST_VELOCITY)

    # --- neck, head and the camera mast ------------------------------------------------------
    links.append(Link('neck_yaw_link', 0.1, [Geom('cylinder', (0.02, 0.03), (0.0, 0.0, 0.015),
                                                  rgba=DARK, collide=False)]))
    links.append(Link('head', 0.3, [Geom('box', (0.09, 0.12, 0.09), (0.01, 0.0, 0.045), rgba=WHITE)]))
    rev('NeckYawj', 'torso', 'neck_yaw_link', (0.0, 0.0, 0.21), (0.0, 0.0, 1.0), -1.0, 1.0,
        NECK_EFFORT, NECK_VELOCITY)
    rev('NeckPitchj', 'neck_yaw_link', 'head', (0.0, 0.0, 0.03), (0.0, 1.0, 0.0), -0.5, 0.8,
        NECK_EFFORT, NECK_VELOCITY)
    # The camera is rigid on the torso (its pose in torso is known from the model), not on the neck.
    mast_top = CAMERA_XYZ[2] - 0.03
    links.append(Link('camera_mast', 0.25, [
        segment((-0.09, 0.0, 0.20), (-0.09, 0.0, mast_top), 0.008, GREY, collide=False),
        segment((-0.09, 0.0, mast_top), (CAMERA_XYZ[0], 0.0, mast_top), 0.008, GREY, collide=False),
        Geom('box', (0.04, 0.18, 0.03), (CAMERA_XYZ[0], 0.0, CAMERA_XYZ[2]), rgba=DARK, collide=False),
    ]))
    fixed('camera_mast_joint', 'torso', 'camera_mast', (0.0, 0.0, 0.0))
    # Optical frame: z forward (pitched down), x right, y down. R = Ry_torso(pitch) * R_opt, with
    # R_opt mapping optical axes to torso (z_opt = x_t, x_opt = -y_t, y_opt = -z_t): rpy (-pi/2, 0, -pi/2).
    links.append(Link('camera', 1e-3, []))
    fixed('camera_joint', 'torso', 'camera', CAMERA_XYZ, _camera_rpy())


def _arm(b: _Builder, side: str, s: float, P: str) -> None:
    """One arm (``s`` = -1 right, +1 left) down to its SoftHand."""
    links, joints, rev, fixed = b.links, b.joints, b.rev, b.fixed

    def lat(lo, hi):   # mirror lateral limits for the left side
        return (lo, hi) if s < 0 else (-hi, -lo)
    links.append(Link(f'{P}_shoulder_sag', 0.57, [Geom('cylinder', (0.04, 0.06), (0.0, s * 0.03, 0.0),
                                                       (math.pi / 2, 0, 0), GREY, collide=False)]))
    links.append(Link(f'{P}_shoulder_lat', 0.78, [segment((0, 0, 0), (0, 0, -0.04), 0.038, WHITE,
                                                          collide=False)]))
    links.append(Link(f'{P}_upper_arm', 1.05, [segment((0, 0, 0), (0.0, 0, -0.12), 0.035, WHITE)]))
    links.append(Link(f'{P}_elbow', 0.63, [Geom('sphere', (0.035,), rgba=GREY, collide=False),
                                           segment((0, 0, -0.02), (0, 0, -0.07), 0.032, WHITE)]))
    links.append(Link(f'{P}_forearm', 0.83, [segment((0, 0, -0.01), (0, 0, -0.03), 0.032, WHITE)]))
    links.append(Link(f'{side}_ft_sensor', 0.10, [segment((0, 0, 0.005), (0, 0, 0.045), 0.03, BLUE)],
                      com=(0.0, 0.0, 0.0)))   # COM at the sensor origin (wrench reference point)
    links.append(Link(f'{P}_wrist1', 0.26, [Geom('sphere', (0.025,), rgba=DARK, collide=False)]))
    links.append(Link(f'{P}_wrist2', 0.05, [Geom('sphere', (0.02,), rgba=DARK, collide=False)]))
    rev(f'{P}ShSag', 'torso', f'{P}_shoulder_sag', (-0.015, s * 0.0825, 0.1577), (0, 1, 0), -3.40, 1.66,
        ARM_EFFORT['ShSag'], ARM_VELOCITY['ShSag'])
    rev(f'{P}ShLat', f'{P}_shoulder_sag', f'{P}_shoulder_lat', (0.0, s * 0.0733, 0.0), (1, 0, 0),
        *lat(-2.09, 0.31), ARM_EFFORT['ShLat'], ARM_VELOCITY['ShLat'])
    rev(f'{P}ShYaw', f'{P}_shoulder_lat', f'{P}_upper_arm', (0.0, 0.0, -0.0448), (0, 0, 1), -1.57, 1.57,
        ARM_EFFORT['ShYaw'], ARM_VELOCITY['ShYaw'])
    rev(f'{P}Elbj', f'{P}_upper_arm', f'{P}_elbow', (0.015, 0.0, -0.1352), (0, 1, 0), -2.36, 0.0,
        ARM_EFFORT['Elbj'], ARM_VELOCITY['Elbj'])
    rev(f'{P}ForearmPlate', f'{P}_elbow', f'{P}_forearm', (-0.015, 0.0, -0.1078), (0, 0, 1), -1.57, 1.57,
        ARM_EFFORT['ForearmPlate'], ARM_VELOCITY['ForearmPlate'])
    # F/T sensor 0.057 m above Wrj1; frame oriented like the hand frame at zero wrist angles
    # (z toward the fingers, x forward, y = z x x), see sim/README.md.
    fixed(f'{P}_ft_sensor_joint', f'{P}_forearm', f'{side}_ft_sensor', (0.0, 0.0, -0.0869 + 0.057),
          (math.pi, 0.0, 0.0))
    # Wrj1 is 0.057 m along the sensor's z (= forearm -z) below the sensor; the sensor frame is
    # rotated by pi about x, so the wrist joints are expressed back in forearm-aligned axes.
    rev(f'{P}Wrj1', f'{side}_ft_sensor', f'{P}_wrist1', (0.0, 0.0, 0.057), (0, 1, 0), -0.52, 0.52,
        ARM_EFFORT['Wrj1'], ARM_VELOCITY['Wrj1'], rpy=(math.pi, 0.0, 0.0))
    rev(f'{P}Wrj2', f'{P}_wrist1', f'{P}_wrist2', (0.0, 0.0, 0.0), (1, 0, 0), *lat(-1.40, 0.79),
        ARM_EFFORT['Wrj2'], ARM_VELOCITY['Wrj2'])
    _soft_hand(links, joints, side, P, f'{P}_wrist2')


def _leg(b: _Builder, side: str, s: float, P: str) -> None:
    """One leg (``s`` = -1 right, +1 left) down to its sole frame."""
    links, rev, fixed = b.links, b.rev, b.fixed

    def lat(lo, hi):
        return (lo, hi) if s < 0 else (-hi, -lo)
    links.append(Link(f'{P}_hip_sag', 0.2, [Geom('sphere', (0.03,), rgba=DARK, collide=False)]))
    links.append(Link(f'{P}_hip_lat', 0.5, [segment((0, 0, 0), (0, 0, -0.06), 0.04, GREY, collide=False)]))
    links.append(Link(f'{P}_thigh', 2.5, [segment((0, 0, 0.0), (0, 0, -0.12), 0.045, WHITE)]))
    links.append(Link(f'{P}_shank', 1.8, [segment((0, 0, -0.01), (0, 0, -0.19), 0.04, WHITE)]))
    links.append(Link(f'{P}_ankle', 0.2, [Geom('sphere', (0.025,), rgba=DARK, collide=False)]))
    links.append(Link(f'{P}_foot', 1.2, [
        segment((0, 0, 0), (0, 0, -0.06), 0.03, GREY, collide=False),
        Geom('box', (0.20, 0.10, 0.03), (0.02, 0.0, -0.075), rgba=DARK)]))
    links.append(Link(f'{side}_sole', 1e-3, []))
    rev(f'{P}HipSag', 'base', f'{P}_hip_sag', (0.0, s * 0.023, 0.0), (0, 1, 0), -2.0, 0.8,
        LEG_EFFORT, LEG_VELOCITY)
    rev(f'{P}HipLat', f'{P}_hip_sag', f'{P}_hip_lat', (0.0, s * 0.0496, 0.0), (1, 0, 0), *lat(-0.6, 0.45),
        LEG_EFFORT, LEG_VELOCITY)
    rev(f'{P}HipYaw', f'{P}_hip_lat', f'{P}_thigh', (0.0, 0.0, -0.1024), (0, 0, 1), -0.8, 0.8,
        LEG_EFFORT, LEG_VELOCITY)
    rev(f'{P}KneeSag', f'{P}_thigh', f'{P}_shank', (0.0, 0.0, -0.1234), (0, 1, 0), 0.0, 2.2,
        LEG_EFFORT, LEG_VELOCITY)
    rev(f'{P}AnkLat', f'{P}_shank', f'{P}_ankle', (0.0, 0.0, -0.201), (1, 0, 0), *lat(-0.5, 0.5),
        LEG_EFFORT, LEG_VELOCITY)
    rev(f'{P}AnkSag', f'{P}_ankle', f'{P}_foot', (0.0, 0.0, 0.0), (0, 1, 0), -1.0, 0.7,
        LEG_EFFORT, LEG_VELOCITY)
    fixed(f'{P}_sole_joint', f'{P}_foot', f'{side}_sole', (0.0, 0.0, -0.09))


def build() -> tuple[list[Link], list[Joint]]:
    b = _Builder()
    _trunk(b)
    for side, s, P in (('right', -1.0, 'R'), ('left', 1.0, 'L')):
        _arm(b, side, s, P)
    for side, s, P in (('right', -1.0, 'R'), ('left', 1.0, 'L')):
        _leg(b, side, s, P)
    links, joints = b.links, b.joints
    by_name = {link.name: link for link in links}
    for j in joints:
        if j.kind == 'revolute':
            child = by_name[j.child]
            child.armature = _armature(j.name)
    return links, joints



# Reflected rotor inertia per joint [kg m^2] (geared brushless motors, COMAN-like ratios ~100).
ARMATURE = {'Waist': 0.05, 'ShSag': 0.03, 'ShLat': 0.03, 'ShYaw': 0.02, 'Elbj': 0.02,
            'ForearmPlate': 0.01, 'Wrj1': 0.01, 'Wrj2': 0.01, 'Neck': 0.005, 'Finger': 0.0005,
            'Hip': 0.05, 'Knee': 0.05, 'Ank': 0.05}


def _armature(joint: str) -> float:
    for key, value in ARMATURE.items():
        if key in joint:
            return value
    raise KeyError(joint)


def _camera_rpy() -> tuple[float, float, float]:
    """URDF rpy of the optical frame in torso: optical->torso base map, then pitched down."""
    import numpy as np
    r_opt = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # columns: x_opt, y_opt, z_opt
    c, s = math.cos(CAMERA_PITCH_DOWN), math.sin(CAMERA_PITCH_DOWN)
    r_pitch = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])       # +y rotation tips x down
    r = r_pitch @ r_opt
    # URDF rpy: R = Rz(yaw) Ry(pitch) Rx(roll)
    pitch = math.asin(-r[2, 0])
    roll = math.atan2(r[2, 1], r[2, 2])
    yaw = math.atan2(r[1, 0], r[0, 0])
    return (roll, pitch, yaw)


# SoftHand geometry in the hand frame (z approach, x across the palm / along the grasped tube, y the
# closing direction). The grasped tube sits at the hand-frame origin, 0.07 m below the wrist.
PALM_SIZE = (0.085, 0.03, 0.057)          # [m] x, y, z
# palm spans z in [-0.07, -0.013]: a 12 mm tube resting on it is centred at the hand origin
PALM_CENTRE_Z = -0.0415
KNUCKLE_Y = 0.03                           # finger bases at y = -+0.03 (main fingers at -y, thumb at +y)
KNUCKLE_Z = -0.025
PROX_LEN = 0.035
DIST_LEN = 0.03
FINGER_T = 0.014                           # finger thickness along y


def _soft_hand(links: list[Link], joints: list[Joint], side: str, P: str, parent: str) -> None:
    hand = f'{side}_hand'
    links.append(Link(hand, 0.40, [Geom('box', PALM_SIZE, (0.0, 0.0, PALM_CENTRE_Z), rgba=DARK)],
                      com=(0.0, 0.0, PALM_CENTRE_Z)))
    # Hand frame convention: at zero configuration z_hand = -z_torso, x_hand = x_torso, y_hand = -y_torso.
    joints.append(Joint(f'{P}_hand_joint', 'fixed', parent, hand, (0.0, 0.0, -0.07), (math.pi, 0.0, 0.0)))
    # Two finger groups: "Main" (index..little as one 7 cm wide block) on -y closing toward +y, and the
    # thumb on +y closing toward -y. Axes chosen so that closing is a positive angle for every joint.
    for group, sign, width in (('Main', -1.0, 0.075), ('Thumb', 1.0, 0.03)):
        axis = (1.0, 0.0, 0.0) if sign > 0 else (-1.0, 0.0, 0.0)
        prox, dist = f'{P}_finger_{group.lower()}_prox', f'{P}_finger_{group.lower()}_dist'
        links.append(Link(prox, 0.03, [Geom('box', (width, FINGER_T, PROX_LEN), (0.0, 0.0, PROX_LEN / 2),
                                            rgba=GREY)]))
        links.append(Link(dist, 0.02, [Geom('box', (width, FINGER_T, DIST_LEN), (0.0, 0.0, DIST_LEN / 2),
                                            rgba=GREY)]))
        joints.append(Joint(f'{P}Finger{group}Prox', 'revolute', hand, prox,
                            (0.0, sign * KNUCKLE_Y, KNUCKLE_Z), (0.0, 0.0, 0.0), axis, -0.6, 1.8,
                            FINGER_EFFORT, FINGER_VELOCITY))
        joints.append(Joint(f'{P}Finger{group}Dist', 'revolute', prox, dist, (0.0, 0.0, PROX_LEN),
                            (0.0, 0.0, 0.0), axis, 0.0, 1.8, FINGER_EFFORT, FINGER_VELOCITY))


def render() -> str:
    links, joints = build()
    head = ('<?xml version="1.0"?>\n'
            '<!-- GENERATED by sim/generate_coman_urdf.py - edit that script, not this file. -->\n'
            '<!-- COMAN-like humanoid: 31 actuated joints (COMAN naming) + 4 SoftHand finger joints per hand. -->\n'
            '<robot name="coman">\n')
    return head + ''.join(_link_xml(link) for link in links) + ''.join(_joint_xml(j) for j in joints) + '</robot>\n'


def main() -> None:
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'coman.urdf')
    with open(path, 'w', encoding='utf-8') as f:
        f.write(render())
    print(path)


if __name__ == '__main__':
    main()
