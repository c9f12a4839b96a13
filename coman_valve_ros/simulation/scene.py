"""Where the valve is mounted and what is around it (pure: no PyBullet): the DRC-style task board.

* ``open``: the valve on its post in an empty world (the default, as before);
* ``wall``: the valve on a wall panel through a pipe stub (no post), like the DRC task board;
* ``cluttered_wall``: the same wall with clutter a team meets on a site: pipes with flanges, a round pressure
  gauge, boxes and a lever, laid out by ``clutter_seed`` (round things that are not handwheels among them).

The valve's paint is ``material``: red, grey (steel), black or yellow. The light (direction and strength of the
renderer's lamp, in front of the wall) varies with ``clutter_seed`` in the wall scenes; the open scene keeps the
renderer's default. A wall valve's axis must be horizontal within ``MAX_AXIS_TILT_DEG``.

Everything is a :class:`Primitive` (box or cylinder, world pose, colour) that :mod:`.world` turns into static
bodies. The wall stands ``wall_gap`` behind the hub, parallel to the valve face; clutter stays at least
``CLEAR_MARGIN`` outside the rim, so a hand on the rim never meets it.
"""
from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass

import numpy as np

SCENES = ('open', 'wall', 'cluttered_wall')
#: valve paint [RGBA 0..1]: saturated red (the old default), steel grey, black, safety yellow
MATERIALS: dict[str, tuple[float, float, float, float]] = {
    'red': (200 / 255, 30 / 255, 30 / 255, 1.0),
    'grey': (0.55, 0.56, 0.58, 1.0),
    'black': (0.07, 0.07, 0.08, 1.0),
    'yellow': (0.86, 0.72, 0.12, 1.0),
}
WALL_GAP = 0.15              # [m] hub centre to the wall's face
MAX_AXIS_TILT_DEG = 5.0      # [deg] a wall valve's axis within this of horizontal (else its rim meets the wall)
WALL_SIZE = (2.4, 2.0)       # [m] width, height of the panel
WALL_THICKNESS = 0.05        # [m]
CLEAR_MARGIN = 0.15          # [m] clutter keeps this far outside the rim (in the wall plane)
WALL_RGBA = (0.72, 0.70, 0.64, 1.0)
#: clutter colours: none red (a colour hint must not be all a detector has, but red stays the valve's for now)
CLUTTER_RGBA = ((0.35, 0.38, 0.42, 1.0), (0.20, 0.35, 0.60, 1.0), (0.25, 0.45, 0.25, 1.0),
                (0.85, 0.85, 0.82, 1.0), (0.45, 0.33, 0.22, 1.0), (0.15, 0.15, 0.16, 1.0))


class SceneConfigError(ValueError):
    """A scene that cannot be built: ``field_name`` and ``value`` say which, ``allowed`` what would do."""

    def __init__(self, field_name: str, value: object, allowed: str) -> None:
        super().__init__(f'scene {field_name}={value!r} not allowed ({allowed})')
        self.field_name, self.value, self.allowed = field_name, value, allowed


@dataclass(frozen=True)
class SceneSpec:
    """The scene around the valve: ``scene`` (one of :data:`SCENES`), the valve's ``material`` (one of
    :data:`MATERIALS`) and the ``clutter_seed`` of the layout and the light."""

    scene: str = 'open'
    material: str = 'red'
    clutter_seed: int = 0

    def validate(self) -> None:
        if self.scene not in SCENES:
            raise SceneConfigError('scene', self.scene, ' | '.join(SCENES))
        if self.material not in MATERIALS:
            raise SceneConfigError('valve_material', self.material, ' | '.join(MATERIALS))
        if not 0 <= int(self.clutter_seed) < 2 ** 32:
            raise SceneConfigError('clutter_seed', self.clutter_seed, '0 .. 2^32-1')

    @property
    def on_wall(self) -> bool:
        return self.scene != 'open'


@dataclass(frozen=True)
class Primitive:
    """A static body: ``shape`` 'box' (``size`` = full x y z [m]) or 'cylinder' (``size`` = radius, length [m],
    along its z), at ``position`` [m] with ``rotation`` (3x3, world <- body) in the world, coloured ``rgba``;
    ``what`` names it (logs, tests)."""

    what: str
    shape: str
    size: tuple[float, ...]
    position: np.ndarray
    rotation: np.ndarray
    rgba: tuple[float, float, float, float]

    def __post_init__(self) -> None:
        R = np.asarray(self.rotation, float)
        if not (np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) > 0.0):
            raise ValueError(f'{self.what}: rotation is not a proper rotation (det {np.linalg.det(R):.3f})')


@dataclass(frozen=True)
class Light:
    """The renderer's lamp: unit ``direction`` toward the light (world), ambient / diffuse / specular shares."""

    direction: tuple[float, float, float]
    ambient: float
    diffuse: float
    specular: float


def wall_frame(hub: np.ndarray, rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The wall's face frame: its centre at the foot of the hub's wall point, ``u`` (horizontal, along the wall),
    ``n`` (the face's normal toward the robot: the hub's z made horizontal). Returns (point on the face at hub
    height [m], u, n)."""
    z = np.asarray(rotation, float)[:, 2]
    n = np.array([z[0], z[1], 0.0])
    tilt = math.degrees(math.atan2(abs(z[2]), float(np.linalg.norm(n))))
    if tilt > MAX_AXIS_TILT_DEG:
        raise SceneConfigError('valve orientation', z.round(3).tolist(), f'a wall valve needs an axis within '
                               f'{MAX_AXIS_TILT_DEG:g} deg of horizontal (vertical walls), not {tilt:.1f} deg')
    n /= np.linalg.norm(n)
    u = np.cross(np.array([0.0, 0.0, 1.0]), n)
    return np.asarray(hub, float) - WALL_GAP * n, u, n


def _frame(u: np.ndarray, n: np.ndarray, axis: str) -> np.ndarray:
    """A (right-handed) rotation whose z axis is the wall's ``n`` ('normal') or ``u`` ('along')."""
    up = np.array([0.0, 0.0, 1.0])
    if axis == 'normal':
        return np.column_stack([u, up, n])
    return np.column_stack([up, n, u])


def wall_primitives(hub: np.ndarray, rotation: np.ndarray) -> list[Primitive]:
    """The wall panel (from the ground up) and the pipe stub from the wall to the back of the hub."""
    face, u, n = wall_frame(hub, rotation)
    width, height = WALL_SIZE
    centre = face - 0.5 * WALL_THICKNESS * n
    centre[2] = 0.5 * height
    wall = Primitive('wall panel', 'box', (width, height, WALL_THICKNESS), centre, _frame(u, n, 'normal'),
                     WALL_RGBA)
    stub_len = WALL_GAP - 0.05          # the valve's own axle is the last 5 cm
    stub = Primitive('pipe stub', 'cylinder', (0.03, stub_len), face + 0.5 * stub_len * n, _frame(u, n, 'normal'),
                     (0.30, 0.30, 0.32, 1.0))
    flange = Primitive('stub flange', 'cylinder', (0.07, 0.02), face + 0.01 * n, _frame(u, n, 'normal'),
                       (0.30, 0.30, 0.32, 1.0))
    return [wall, stub, flange]


def _clear(p_uv: np.ndarray, reach: float, taken: list[tuple[np.ndarray, float]], radius: float) -> bool:
    """Is a thing of extent ``reach`` [m] at wall coordinates ``p_uv`` clear of the valve (at 0, 0) and of the
    things ``taken``?"""
    if np.linalg.norm(p_uv) < radius + CLEAR_MARGIN + reach:
        return False
    return all(np.linalg.norm(p_uv - q) > reach + r + 0.03 for q, r in taken)


def clutter_primitives(hub: np.ndarray, rotation: np.ndarray, radius: float, seed: int) -> list[Primitive]:
    """Pipes with flanges, a pressure gauge, boxes and a lever on the wall around the valve, laid out by ``seed``
    (rejection sampling in the wall plane; nothing within ``radius + CLEAR_MARGIN`` of the hub, nothing below
    0.1 m or above the panel)."""
    rng = np.random.default_rng(seed)
    face, u, n = wall_frame(hub, rotation)
    hub_h = float(hub[2])
    out: list[Primitive] = []
    taken: list[tuple[np.ndarray, float]] = []

    def at(uv: np.ndarray, depth: float) -> np.ndarray:     # wall coords (u, height above the hub) -> world
        return face + uv[0] * u + np.array([0.0, 0.0, uv[1]]) + depth * n

    def place(reach: float, tries: int = 200) -> np.ndarray | None:
        """A free spot for a thing of extent ``reach`` [m], wholly on the panel and 0.1 m above the ground."""
        half_w = 0.5 * WALL_SIZE[0] - reach
        low, high = 0.1 + reach - hub_h, WALL_SIZE[1] - reach - hub_h
        if half_w <= 0.0 or high <= low:
            return None
        for _ in range(tries):
            uv = np.array([rng.uniform(-half_w, half_w), rng.uniform(low, high)])
            if _clear(uv, reach, taken, radius):
                taken.append((uv, reach))
                return uv
        return None

    colour = lambda: CLUTTER_RGBA[int(rng.integers(len(CLUTTER_RGBA)))]
    # A lever: a pivot block and a 0.3 m arm from it, tilted within +-0.6 rad of the wall's horizontal (its whole
    # sweep, 0.33 m around the pivot, is kept clear).
    uv = place(0.33)
    if uv is not None:
        tilt = rng.uniform(-0.6, 0.6)
        arm_dir = math.cos(tilt) * u + math.sin(tilt) * np.array([0.0, 0.0, 1.0])
        base = at(uv, 0.04)
        out.append(Primitive('lever pivot', 'box', (0.06, 0.06, 0.08), base, _frame(u, n, 'normal'),
                             (0.25, 0.25, 0.27, 1.0)))
        axis = arm_dir / np.linalg.norm(arm_dir)
        R = np.column_stack([np.cross(n, axis), n, axis])          # z along the arm, right-handed
        out.append(Primitive('lever arm', 'cylinder', (0.012, 0.3), base + 0.15 * axis + 0.03 * n, R,
                             (0.86, 0.72, 0.12, 1.0) if rng.uniform() < 0.5 else (0.2, 0.2, 0.22, 1.0)))
    # Two pipes along the wall (horizontal), with a flange ring at each end of their visible run.
    for k in range(2):
        r_pipe, length, stand_off = rng.uniform(0.025, 0.05), rng.uniform(0.4, 0.8), rng.uniform(0.06, 0.12)
        uv = place(0.5 * length)
        if uv is None:
            continue
        rgba = colour()
        c = at(uv, stand_off)
        out.append(Primitive(f'pipe {k}', 'cylinder', (r_pipe, length), c, _frame(u, n, 'along'), rgba))
        for end in (-0.5, 0.5):
            out.append(Primitive(f'pipe {k} flange', 'cylinder', (r_pipe + 0.03, 0.025),
                                 c + end * (length - 0.03) * u, _frame(u, n, 'along'), rgba))
    # A round pressure gauge (a face disc in a dark bezel) on a short stem: round, and not a handwheel.
    r_gauge = rng.uniform(0.05, 0.09)
    uv = place(r_gauge + 0.02)
    if uv is not None:
        out.append(Primitive('gauge bezel', 'cylinder', (r_gauge + 0.01, 0.04), at(uv, 0.06), _frame(u, n, 'normal'),
                             (0.12, 0.12, 0.13, 1.0)))
        out.append(Primitive('gauge face', 'cylinder', (r_gauge, 0.042), at(uv, 0.06), _frame(u, n, 'normal'),
                             (0.95, 0.95, 0.92, 1.0)))
        out.append(Primitive('gauge stem', 'cylinder', (0.012, 0.04), at(uv, 0.02), _frame(u, n, 'normal'),
                             (0.5, 0.5, 0.5, 1.0)))
    # Boxes (junction boxes, a breaker panel) flat on the wall.
    for k in range(int(rng.integers(2, 4))):
        w, h, d = rng.uniform(0.1, 0.3), rng.uniform(0.1, 0.3), rng.uniform(0.05, 0.15)
        uv = place(0.5 * math.hypot(w, h))
        if uv is not None:
            out.append(Primitive(f'box {k}', 'box', (w, h, d), at(uv, 0.5 * d), _frame(u, n, 'normal'), colour()))
    return out


def scene_primitives(spec: SceneSpec, hub: np.ndarray, rotation: np.ndarray, radius: float) -> list[Primitive]:
    """Every static body of the scene (none for ``open``)."""
    spec.validate()
    if not spec.on_wall:
        return []
    out = wall_primitives(hub, rotation)
    if spec.scene == 'cluttered_wall':
        out += clutter_primitives(hub, rotation, radius, spec.clutter_seed)
    return out


def scene_light(spec: SceneSpec, normal: np.ndarray) -> Light | None:
    """The lamp of a wall scene, drawn from ``clutter_seed``: in front of the wall (within 60 deg of its
    ``normal`` in azimuth; a lamp behind the wall would leave its face in ambient light only), 30-80 deg above
    the horizon, ambient 0.45-0.7. None for the open scene (the renderer's default light, as before)."""
    if not spec.on_wall:
        return None
    rng = np.random.default_rng([spec.clutter_seed, 1])
    el = math.radians(rng.uniform(30.0, 80.0))
    az = math.atan2(normal[1], normal[0]) + math.radians(rng.uniform(-60.0, 60.0))
    d = (math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el))
    return Light(d, float(rng.uniform(0.45, 0.7)), float(rng.uniform(0.3, 0.6)), float(rng.uniform(0.0, 0.3)))


def is_reddish(rgba: tuple[float, ...]) -> bool:
    """Saturated and red in hue (what today's colour hint segments)."""
    h, s, v = colorsys.rgb_to_hsv(*rgba[:3])
    return s > 0.5 and v > 0.2 and (h < 0.06 or h > 0.94)
