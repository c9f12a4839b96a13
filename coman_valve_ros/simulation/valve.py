"""The procedural wheel valve: geometry (a URDF written at run time) and joint dynamics.

Valve frame ("hub frame"): origin at the hub centre, z = rotation axis pointing out of the face
(toward the robot), the wheel lies in the x-y plane. Positive angle is right-handed about z.

Joint dynamics, applied every physics step:
  * Coulomb friction: PyBullet's velocity motor with target velocity 0 and max force = friction torque
    (it holds the wheel still below the friction torque and brakes with exactly that torque above it);
  * torsional spring ``-k theta`` and viscous damping ``-b theta_dot`` as joint torques.

Colours: rim and spokes painted ``material`` (simulation/scene.py: red RGB 200, 30, 30 by default, grey,
black, yellow); stand and hub dark grey. Mount: on a post from the ground (``mount`` 'post'), or only an axle
stub, the scene's wall and pipe holding it (``mount`` 'wall').
"""
from __future__ import annotations

import hashlib
import math
import os
from dataclasses import dataclass

import numpy as np

from coman_valve_ros.simulation.scene import MATERIALS

STAND_RGBA = (0.25, 0.25, 0.27, 1.0)
RADIUS_RANGE = (0.08, 0.25)          # [m]
MAX_FRICTION_TORQUE = 100.0          # [Nm] (sim_node's valve.friction_torque range)
CENTRE_HEIGHT_RANGE = (0.6, 1.0)     # [m] valve centre above ground (stand height)


class ValveConfigError(ValueError):
    """Valve parameters out of range; ``field_name`` and ``value`` say which."""

    def __init__(self, field_name: str, value: float, allowed: str) -> None:
        super().__init__(f'valve {field_name}={value} not allowed ({allowed})')
        self.field_name = field_name
        self.value = value


@dataclass
class ValveParams:
    """Geometry and joint dynamics of the valve.

    position [m] world hub centre; rotation 3x3 world<-hub (columns x, y, z of the hub frame).
    """

    position: tuple[float, float, float] = (1.0, 0.0, 0.85)
    rotation: tuple[tuple[float, ...], ...] = ((0.0, 0.0, -1.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    radius: float = 0.15                 # rim radius (tube centre line) [m]
    tube_radius: float = 0.012           # rim tube radius [m]
    spokes: int = 3
    friction_torque: float = 2.0         # Coulomb [Nm]
    spring_stiffness: float = 0.0        # [Nm/rad]
    viscous_damping: float = 0.05        # [Nm s/rad]
    wheel_mass: float = 1.5              # [kg]
    material: str = 'red'                # rim and spoke paint: a key of simulation.scene.MATERIALS
    mount: str = 'post'                  # 'post' (stand on the ground) | 'wall' (the scene's wall holds it)

    def validate(self) -> None:
        if not all(math.isfinite(float(v)) for v in self.position):
            raise ValveConfigError('position', float('nan'), 'finite x, y, z')
        lo, hi = RADIUS_RANGE
        if not (lo <= self.radius <= hi):
            raise ValveConfigError('radius', self.radius, f'{lo}..{hi} m')
        lo, hi = CENTRE_HEIGHT_RANGE
        if not (lo - 1e-9 <= self.position[2] <= hi + 1e-9):
            raise ValveConfigError('centre height', self.position[2], f'{lo}..{hi} m')
        for name in ('friction_torque', 'spring_stiffness', 'viscous_damping'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValveConfigError(name, v, 'finite, >= 0')
        if self.material not in MATERIALS:
            raise ValveConfigError('material', float('nan'), ' | '.join(MATERIALS))
        if self.mount not in ('post', 'wall'):
            raise ValveConfigError('mount', float('nan'), 'post | wall')
        if self.friction_torque > MAX_FRICTION_TORQUE:
            raise ValveConfigError('friction_torque', self.friction_torque, f'<= {MAX_FRICTION_TORQUE:g} Nm')

    def dynamics_text(self) -> str:
        """The joint dynamics in one line (the SetValveDynamics answer)."""
        return (f'valve friction {self.friction_torque:g} Nm, spring {self.spring_stiffness:g} Nm/rad, '
                f'damping {self.viscous_damping:g} Nm s/rad')

    def check_stable(self, dt: float) -> None:
        """The spring and damper are applied as explicit joint torques each physics step of ``dt`` [s]: beyond
        k dt^2 / I = 1 or b dt / I = 1 (half the stability limits) the wheel angle diverges to inf/NaN within
        a few steps. I = the wheel's inertia about its axis [kg m^2]. Raises :class:`ValveConfigError`."""
        inertia = self.wheel_mass * self.radius ** 2
        k_max, b_max = inertia / dt ** 2, inertia / dt
        if self.spring_stiffness > k_max:
            raise ValveConfigError('spring_stiffness', self.spring_stiffness,
                                   f'<= {k_max:.4g} Nm/rad for this wheel at a {dt * 1e3:g} ms physics step')
        if self.viscous_damping > b_max:
            raise ValveConfigError('viscous_damping', self.viscous_damping,
                                   f'<= {b_max:.4g} Nm s/rad for this wheel at a {dt * 1e3:g} ms physics step')
        r = np.asarray(self.rotation, dtype=float)
        if r.shape != (3, 3) or not np.allclose(r.T @ r, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            raise ValveConfigError('rotation', float('nan'), 'a proper rotation matrix')


def facing_rotation(valve_position: np.ndarray, toward: np.ndarray) -> np.ndarray:
    """World<-hub rotation whose z axis is horizontal and points from the valve to ``toward`` (x, y)."""
    d = np.asarray(toward[:2], dtype=float) - np.asarray(valve_position[:2], dtype=float)
    if np.linalg.norm(d) < 1e-6:
        d = np.array([-1.0, 0.0])
    z = np.array([d[0], d[1], 0.0]) / np.linalg.norm(d)
    y = np.array([0.0, 0.0, 1.0])
    x = np.cross(y, z)
    return np.column_stack([x, y, z])


def _rpy_from_matrix(r: np.ndarray) -> tuple[float, float, float]:
    """URDF rpy (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    pitch = math.asin(max(-1.0, min(1.0, -r[2, 0])))
    if abs(math.cos(pitch)) < 1e-9:
        return (math.atan2(-r[1, 2], r[1, 1]), pitch, 0.0)
    return (math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0]))


def _z_to(u: np.ndarray) -> tuple[float, float, float]:
    """rpy of a frame whose z axis is the unit vector ``u``."""
    u = u / np.linalg.norm(u)
    a = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(a, u)
    x /= np.linalg.norm(x)
    y = np.cross(u, x)
    return _rpy_from_matrix(np.column_stack([x, y, u]))


def _f(v) -> str:
    return ' '.join(f'{x:.9g}' for x in v)


def valve_urdf(p: ValveParams) -> str:
    """URDF text of the valve: fixed stand (base link = hub frame) + revolute wheel."""
    r_wh = np.asarray(p.rotation, dtype=float)
    up = r_wh.T @ np.array([0.0, 0.0, 1.0])               # world up in the hub frame
    height = p.position[2]
    geoms_stand: list[str] = []

    rim_rgba = MATERIALS[p.material]

    def geom(kind: str, dims: str, xyz, rpy, rgba) -> tuple[str, str]:
        origin = f'<origin xyz="{_f(xyz)}" rpy="{_f(rpy)}"/>'
        mat = 'rim' if rgba == rim_rgba else 'stand'   # PyBullet's parser trips over some long names
        vis = (f'<visual>{origin}<geometry><{kind} {dims}/></geometry>'
               f'<material name="{mat}"><color rgba="{_f(rgba)}"/></material></visual>')
        col = f'<collision>{origin}<geometry><{kind} {dims}/></geometry></collision>'
        return vis, col

    # Stand: an axle from the hub back to a vertical post, the post down to the ground, a foot plate.
    back = np.array([0.0, 0.0, -0.10])
    if p.mount == 'wall':       # an axle stub only: the scene's pipe reaches it from the wall
        geoms_stand.append(geom('cylinder', 'radius="0.02" length="0.05"', (0, 0, -0.025), (0, 0, 0), STAND_RGBA))
    else:
        geoms_stand.append(geom('cylinder', 'radius="0.02" length="0.10"', (0, 0, -0.05), (0, 0, 0), STAND_RGBA))
        post_mid = back - up * (height / 2)
        geoms_stand.append(geom('cylinder', f'radius="0.03" length="{height:.6g}"', post_mid, _z_to(up),
                                STAND_RGBA))
        plate = back - up * (height - 0.01)
        geoms_stand.append(geom('box', 'size="0.3 0.3 0.02"', plate, _z_to(up), STAND_RGBA))

    wheel: list[tuple[str, str]] = []
    wheel.append(geom('cylinder', 'radius="0.035" length="0.05"', (0, 0, 0), (0, 0, 0), STAND_RGBA))
    n_seg = 24
    seg_len = 2 * p.radius * math.sin(math.pi / n_seg) + 0.002
    for k in range(n_seg):
        phi = 2 * math.pi * (k + 0.5) / n_seg
        c = (p.radius * math.cos(phi), p.radius * math.sin(phi), 0.0)
        wheel.append(geom('capsule', f'radius="{p.tube_radius:.6g}" length="{seg_len:.6g}"', c,
                          (-math.pi / 2, 0.0, phi), rim_rgba))
    for k in range(p.spokes):
        phi = math.pi / 2 + 2 * math.pi * k / p.spokes
        r0 = 0.03
        mid = (r0 + p.radius) / 2
        wheel.append(geom('cylinder', f'radius="0.008" length="{p.radius - r0:.6g}"',
                          (mid * math.cos(phi), mid * math.sin(phi), 0.0), (0.0, math.pi / 2, phi), rim_rgba))
    m = p.wheel_mass
    izz = m * p.radius ** 2
    link_stand = ('<link name="stand"><inertial><origin xyz="0 0 0"/><mass value="0"/>'
                  '<inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>'
                  + ''.join(v + c for v, c in geoms_stand) + '</link>')
    link_wheel = (f'<link name="wheel"><inertial><origin xyz="0 0 0"/><mass value="{m:.6g}"/>'
                  f'<inertia ixx="{izz / 2:.6g}" ixy="0" ixz="0" iyy="{izz / 2:.6g}" iyz="0" izz="{izz:.6g}"/>'
                  '</inertial>' + ''.join(v + c for v, c in wheel) + '</link>')
    joint = ('<joint name="valve_joint" type="continuous"><parent link="stand"/><child link="wheel"/>'
             '<origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>'
             '<dynamics damping="0" friction="0"/></joint>')
    text = f'<robot name="valve">{link_stand}{link_wheel}{joint}</robot>'
    # One element per line: PyBullet's URDF reader fails on very long lines.
    return '<?xml version="1.0"?>\n' + text.replace('><', '>\n<') + '\n'


def write_valve_urdf(p: ValveParams, folder: str) -> str:
    """Write the valve URDF into ``folder`` (file name from a hash of the text); returns the path."""
    text = valve_urdf(p)
    path = os.path.join(folder, f'valve_{hashlib.sha1(text.encode()).hexdigest()[:12]}.urdf')
    if not os.path.exists(path):
        with open(path, 'w', encoding='utf-8') as f:
            f.write(text)
    return path


def nearest_rim_point(p_hub: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Nearest point of the rim centre circle to ``p_hub`` (hub-frame point [m]).

    Returns (point, unit tangent (right-handed about z), distance [m])."""
    rho = math.hypot(p_hub[0], p_hub[1])
    if rho < 1e-9:
        u = np.array([1.0, 0.0, 0.0])
    else:
        u = np.array([p_hub[0] / rho, p_hub[1] / rho, 0.0])
    c = radius * u
    t = np.array([-u[1], u[0], 0.0])
    return c, t, float(np.linalg.norm(np.asarray(p_hub) - c))
