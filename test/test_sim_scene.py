"""The task board around the valve (pure layout, then in the PyBullet world): a wall behind the hub through a pipe
stub, clutter by seed that stays clear of the rim and is not red, the valve's paint, the lamp, bad choices
refused by name."""
from __future__ import annotations

import numpy as np
import pytest

from coman_valve_ros.simulation.scene import (CLEAR_MARGIN, MATERIALS, WALL_GAP, SceneConfigError, SceneSpec,
                                               is_reddish, scene_light, scene_primitives, wall_frame)
from coman_valve_ros.simulation.valve import facing_rotation

HUB = np.array([1.5, 0.3, 0.8])
ROT = facing_rotation(HUB, np.zeros(2))      # the valve faces the origin
RADIUS = 0.15


def _in_wall_coords(p: np.ndarray) -> np.ndarray:
    face, u, n = wall_frame(HUB, ROT)
    d = p - face
    return np.array([d @ u, d[2] - (HUB[2] - face[2]), d @ n])


def test_open_scene_has_no_bodies_and_the_default_light() -> None:
    assert scene_primitives(SceneSpec(), HUB, ROT, RADIUS) == [] and scene_light(SceneSpec(), ROT[:, 2]) is None


def test_wall_behind_the_hub_and_a_stub_holding_it() -> None:
    prims = {p.what: p for p in scene_primitives(SceneSpec('wall'), HUB, ROT, RADIUS)}
    assert set(prims) == {'wall panel', 'pipe stub', 'stub flange'}
    face, u, n = wall_frame(HUB, ROT)
    assert np.allclose(n, ROT[:, 2]) and np.isclose((HUB - face) @ n, WALL_GAP)
    wall = prims['wall panel']
    assert np.isclose((face - wall.position) @ n, wall.size[2] / 2)          # its front face is the wall's face
    assert wall.position[2] - wall.size[1] / 2 == pytest.approx(0.0)          # from the ground up
    stub = prims['pipe stub']
    assert np.allclose(stub.rotation[:, 2], n) and np.isclose((stub.position - face) @ n, stub.size[1] / 2)


@pytest.mark.parametrize('seed', range(8))
def test_clutter_by_seed_clear_of_the_rim_on_the_wall_and_not_red(seed: int) -> None:
    spec = SceneSpec('cluttered_wall', 'grey', seed)
    prims = scene_primitives(spec, HUB, ROT, RADIUS)
    clutter = [p for p in prims if p.what not in ('wall panel', 'pipe stub', 'stub flange')]
    kinds = {p.what.split()[0] for p in clutter}
    assert {'pipe', 'gauge', 'box', 'lever'} <= kinds, kinds
    for p in clutter:
        uvw = _in_wall_coords(p.position)
        extent = max(p.size) / 2 if p.shape == 'box' else max(p.size[0], p.size[1] / 2)
        # clear of the rim in the wall plane, in front of the wall, above the ground
        assert np.hypot(uvw[0], uvw[1]) > RADIUS + CLEAR_MARGIN - 1e-9, (p.what, uvw)
        assert uvw[2] > 0.0 and p.position[2] > 0.05, p.what
        assert extent < 0.6 and not is_reddish(p.rgba), p.what
    assert [p.position.tolist() for p in prims] == \
        [p.position.tolist() for p in scene_primitives(spec, HUB, ROT, RADIUS)]          # same seed, same layout
    other = scene_primitives(SceneSpec('cluttered_wall', 'grey', seed + 100), HUB, ROT, RADIUS)
    assert [p.position.tolist() for p in prims] != [p.position.tolist() for p in other]
    light = scene_light(spec, wall_frame(HUB, ROT)[2])
    assert light is not None and np.isclose(np.linalg.norm(light.direction), 1.0) and light.direction[2] > 0.4
    assert np.dot(light.direction[:2], wall_frame(HUB, ROT)[2][:2]) > 0.0        # in front of the wall
    assert all(np.isclose(np.linalg.det(p.rotation), 1.0) for p in prims)      # proper rotations
    for p in clutter:                                 # pipes lie along the wall; all on the panel, off the ground
        if p.what.startswith('pipe') and 'flange' not in p.what:
            assert abs(p.rotation[:, 2] @ wall_frame(HUB, ROT)[1]) > 0.999, p.what
        half = (np.abs(p.rotation) @ (np.array(p.size) / 2) if p.shape == 'box' else
                np.abs(p.rotation[:, 2]) * p.size[1] / 2 + p.size[0] * np.sqrt(1 - p.rotation[:, 2] ** 2))
        uvw = _in_wall_coords(p.position)
        extent_u = abs(half @ wall_frame(HUB, ROT)[1])
        assert abs(uvw[0]) + extent_u <= 1.2 + 1e-6, p.what                       # on the panel
        assert p.position[2] - half[2] > 0.05, p.what                             # above the ground


def test_bad_choices_are_refused_by_name() -> None:
    for spec, field in ((SceneSpec('garden'), 'scene'), (SceneSpec('wall', 'blue'), 'valve_material'),
                        (SceneSpec('wall', 'red', -1), 'clutter_seed')):
        with pytest.raises(SceneConfigError) as err:
            spec.validate()
        assert err.value.field_name == field
    vertical = np.eye(3)     # hub z = world up: a valve lying flat cannot hang on a wall
    with pytest.raises(SceneConfigError, match='horizontal'):
        scene_primitives(SceneSpec('wall'), HUB, vertical, RADIUS)
    c, s = np.cos(np.radians(20.0)), np.sin(np.radians(20.0))
    tilted = ROT @ np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])      # axis 20 deg off horizontal
    with pytest.raises(SceneConfigError, match='20.0 deg'):
        scene_primitives(SceneSpec('wall'), HUB, tilted, RADIUS)
    assert is_reddish(MATERIALS['red']) and not any(is_reddish(MATERIALS[m]) for m in ('grey', 'black', 'yellow'))


def test_the_world_builds_a_cluttered_wall_and_paints_the_valve() -> None:
    """In PyBullet: the scene's bodies exist, the camera sees the wall behind the valve, the rim has the grey
    paint, and the valve still turns freely on its stub (the wall does not hold it)."""
    import pybullet as pb

    from coman_valve_ros.simulation.world import ComanWorld, ResetRequest, WorldConfig, reset_options

    world = ComanWorld(WorldConfig())
    try:
        req = ResetRequest(scene='cluttered_wall', valve_material='grey', clutter_seed=3)
        opts = reset_options(req, world.config.valve, world.config.valve.position, world.dt)
        world.reset(opts)
        assert len(world.scene_bodies) >= 8 and world.light is not None
        assert 'cluttered_wall' in opts.describe() and 'grey' in opts.describe()
        vis = pb.getVisualShapeData(world.valve.body, physicsClientId=world.cid)
        rim = [v for v in vis if v[1] == 0]                  # the wheel link's shapes
        assert any(np.allclose(v[7], MATERIALS['grey'], atol=1e-3) for v in rim)
        frame = world.render_camera()
        pipe = world.scene_bodies[world.scene_parts.index('pipe 0')]
        lo, hi = (np.array(v) for v in pb.getAABB(pipe, physicsClientId=world.cid))
        axis = world.valve.rotation[:, 2]
        along = np.cross([0.0, 0.0, 1.0], axis / np.linalg.norm(axis[:2]))
        assert abs((hi - lo) @ along) > 0.45 and (hi - lo)[2] < 0.15      # PyBullet's pipe lies along the wall
        open_world = ComanWorld(WorldConfig())
        try:
            open_share = np.isfinite(open_world.render_camera().depth).mean()
        finally:
            open_world.close()
        assert np.isfinite(frame.depth).mean() > open_share + 0.1   # the wall fills the view behind the valve
        axis = world.valve.rotation[:, 2]
        for _ in range(300):                                 # 4 Nm about the axis, against 2 Nm of friction
            pb.applyExternalTorque(world.valve.body, 0, (4.0 * axis).tolist(), pb.WORLD_FRAME,
                                   physicsClientId=world.cid)
            world.step()
        assert world.valve.angle > 0.3, world.valve.angle
        with pytest.raises(ValueError, match='valve_material'):
            reset_options(ResetRequest(scene='wall', valve_material='chrome'), world.config.valve,
                          world.config.valve.position, world.dt)
    finally:
        world.close()
