"""Generate test/data/coman_like.urdf: a small COMAN-like URDF for the control-core unit tests.

It follows the team conventions (link/joint names of names.py, `base` root, `torso` after WaistYaw, hand frames
z = -z_torso / x = +x_torso at zero, optical `camera` frame, forearm F/T links 0.057 m above Wrj1) so the core can
be tested independently of sim/coman.urdf. Dimensions are rough COMAN-like values [m, kg]. Run it to regenerate.
"""
from __future__ import annotations

import math
from pathlib import Path


def inertial(mass: float, r: float = 0.04) -> str:
    i = 0.4 * mass * r * r
    return (f'<inertial><origin xyz="0 0 0"/><mass value="{mass}"/>'
            f'<inertia ixx="{i}" iyy="{i}" izz="{i}" ixy="0" ixz="0" iyz="0"/></inertial>')


def link(name: str, mass: float = 0.0, com: str = '0 0 0') -> str:
    if mass <= 0.0:
        return f'<link name="{name}"/>'
    i = 0.4 * mass * 0.04 ** 2
    return (f'<link name="{name}"><inertial><origin xyz="{com}"/><mass value="{mass}"/>'
            f'<inertia ixx="{i}" iyy="{i}" izz="{i}" ixy="0" ixz="0" iyz="0"/></inertial></link>')


def joint(name: str, parent: str, child: str, xyz: str, axis: str | None, lim: tuple[float, float] = (0, 0),
          effort: float = 40.0, vel: float = 5.0, rpy: str = '0 0 0') -> str:
    if axis is None:
        return (f'<joint name="{name}" type="fixed"><parent link="{parent}"/><child link="{child}"/>'
                f'<origin xyz="{xyz}" rpy="{rpy}"/></joint>')
    return (f'<joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>'
            f'<limit lower="{lim[0]}" upper="{lim[1]}" effort="{effort}" velocity="{vel}"/></joint>')


def build() -> str:
    out = ['<?xml version="1.0"?>', '<robot name="coman_like">', link('base', 5.0)]
    out += [link('waist_lat', 0.5), link('waist_sag', 0.5), link('torso', 8.0, '0 0 0.15')]
    out += [joint('WaistLat', 'base', 'waist_lat', '0 0 0.05', '1 0 0', (-0.5, 0.5), 80),
            joint('WaistSag', 'waist_lat', 'waist_sag', '0 0 0', '0 1 0', (-0.3, 0.8), 80),
            joint('WaistYaw', 'waist_sag', 'torso', '0 0 0.05', '0 0 1', (-0.8, 0.8), 80)]
    for side, s in (('L', 1.0), ('R', -1.0)):
        arm = side.lower() + ('eft' if side == 'L' else 'ight')
        lat = (-0.3, 2.0) if s > 0 else (-2.0, 0.3)
        yaw = (-1.6, 1.6)
        chain = [
            ('ShSag', 'torso', f'0 {0.15 * s} 0.25', '0 1 0', (-3.4, 1.6), 40.0),
            ('ShLat', None, '0 0 0', '1 0 0', lat, 40.0),
            ('ShYaw', None, '0 0 -0.12', '0 0 1', yaw, 30.0),
            ('Elbj', None, '0 0 -0.1', '0 1 0', (-2.4, 0.05), 30.0),
            ('ForearmPlate', None, '0 0 -0.08', '0 0 1', (-1.6, 1.6), 15.0),
            ('Wrj1', None, '0 0 -0.14', '0 1 0', (-1.4, 1.4), 10.0),
            ('Wrj2', None, '0 0 0', '1 0 0', (-1.0, 1.0), 10.0),
        ]
        parent = 'torso'
        masses = (0.6, 0.6, 1.0, 0.5, 0.8, 0.2, 0.3)
        for (suffix, _p, xyz, axis, lim, eff), m in zip(chain, masses):
            child = f'{side}{suffix}_link'
            out.append(link(child, m, '0 0 -0.04'))
            out.append(joint(side + suffix, parent, child, xyz, axis, lim, eff))
            parent = child
        # F/T sensor on the forearm, 0.057 m above Wrj1 (i.e. Wrj1 origin is 0.057 m below it).
        out.append(link(f'{arm}_ft_sensor'))
        out.append(joint(f'{side}FtSensorFixed', f'{side}ForearmPlate_link', f'{arm}_ft_sensor',
                         f'0 0 {-0.14 + 0.057}', None))
        # Hand frame: z = -z_torso, x = +x_torso, y = -y_torso at zero (rotation pi about x).
        out.append(link(f'{arm}_hand', 0.4))
        out.append(joint(f'{side}HandFixed', f'{side}Wrj2_link', f'{arm}_hand', '0 0 -0.10', None,
                         rpy=f'{math.pi} 0 0'))
        # A non-robot joint (finger synergy stand-in) that the kinematics must lock.
        out.append(link(f'{arm}_finger', 0.05))
        out.append(joint(f'{side}SoftHandSynergy', f'{arm}_hand', f'{arm}_finger', '0 0 0.03', '0 1 0',
                         (0.0, 1.0), 2.0))
        # Legs (inputs only for the core).
        leg = [('HipSag', f'0 {0.08 * s} -0.05', '0 1 0'), ('HipLat', '0 0 0', '1 0 0'),
               ('HipYaw', '0 0 -0.1', '0 0 1'), ('KneeSag', '0 0 -0.12', '0 1 0'),
               ('AnkLat', '0 0 -0.22', '1 0 0'), ('AnkSag', '0 0 0', '0 1 0')]
        parent = 'base'
        for suffix, xyz, axis in leg:
            child = f'{side}{suffix}_link'
            out.append(link(child, 1.0, '0 0 -0.05'))
            out.append(joint(side + suffix, parent, child, xyz, axis, (-1.5, 1.5), 80.0))
            parent = child
    out += [link('neck_yaw', 0.2), link('head', 0.8),
            joint('NeckYawj', 'torso', 'neck_yaw', '0 0 0.35', '0 0 1', (-1.0, 1.0), 5.0),
            joint('NeckPitchj', 'neck_yaw', 'head', '0 0 0.03', '0 1 0', (-0.5, 0.8), 5.0)]
    # Camera fixed to the torso, optical frame (z forward, x right, y down), pitched 0.5 rad down.
    # rpy = (-pi/2 - pitch, 0, -pi/2) maps optical z to forward-and-down.
    pitch = 0.5
    out += [link('camera'),
            joint('CameraFixed', 'torso', 'camera', '0.08 0 0.40', None,
                  rpy=f'{-math.pi / 2 - pitch} 0 {-math.pi / 2}')]
    out.append('</robot>')
    return '\n'.join(out) + '\n'


if __name__ == '__main__':
    Path(__file__).with_name('coman_like.urdf').write_text(build())
