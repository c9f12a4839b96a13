"""Camera acceptance (issue 3): intrinsics reproject a known 3D point within 1 px; depth at the valve rim
matches the geometric distance (ray cast) within the configured noise; the valve is the only red."""
from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from coman_valve_ros.simulation.camera import CameraParams
from coman_valve_ros.simulation.valve import ValveParams
from coman_valve_ros.simulation.world import ComanWorld, ResetOptions, WorldConfig, valve_from_request


@pytest.fixture(scope='module')
def world():
    w = ComanWorld(WorldConfig(camera=CameraParams(width=320, height=240, depth_dropout=0.0)))
    yield w
    w.close()


def _to_cam(frame, p_world: np.ndarray) -> np.ndarray:
    return frame.rotation.T @ (p_world - frame.position)


def test_known_point_reprojects_within_one_pixel(world):
    world.reset(ResetOptions(valve=None))
    f0 = world.render_camera()
    # A small green sphere at a known world point ahead of and below the camera, off the optical axis.
    target = f0.position + f0.rotation @ np.array([0.12, -0.07, 1.1])
    vis = pb.createVisualShape(pb.GEOM_SPHERE, radius=0.015, rgbaColor=[0.0, 1.0, 0.0, 1.0],
                               physicsClientId=world.cid)
    body = pb.createMultiBody(0, -1, vis, target.tolist(), physicsClientId=world.cid)
    try:
        f = world.render_camera()
        rgb = f.rgb.astype(int)
        mask = (rgb[:, :, 1] > 150) & (rgb[:, :, 0] < 80) & (rgb[:, :, 2] < 80)
        assert mask.sum() > 10
        vs, us = np.nonzero(mask)
        centroid = np.array([us.mean(), vs.mean()])
        expected = f.intrinsics.project(_to_cam(f, target))
        assert np.linalg.norm(centroid - expected) < 1.0, (centroid, expected)
        k = f.intrinsics
        assert k.width == 320 and k.height == 240
        assert abs(np.degrees(2 * np.arctan(k.height / 2 / k.fy)) - 45.0) < 1e-6
    finally:
        pb.removeBody(body, physicsClientId=world.cid)


def test_rim_depth_matches_ray_cast_within_noise(world):
    """The geometry of the depth image: each rim pixel's depth is the ray cast's within the noise and the
    disparity step (flying pixels off: they are the edge effect tested in test_structured_light_effects)."""
    world.reset(ResetOptions(valve=ValveParams(), seed=3))
    cam = world.config.camera
    rate, cam.flying_pixel_rate = cam.flying_pixel_rate, 0.0
    try:
        f = world.render_camera()
    finally:
        cam.flying_pixel_rate = rate
    rgb = f.rgb.astype(int)
    red = (rgb[:, :, 0] > 120) & (rgb[:, :, 1] < 60) & (rgb[:, :, 2] < 60)
    assert red.sum() > 200, 'valve rim not in view'
    vs, us = np.nonzero(red)
    k = f.intrinsics
    errs, sigmas, steps = [], [], []
    for u, v in list(zip(us, vs))[::max(1, len(us) // 60)]:
        ray = np.array([(u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0])
        d_world = f.rotation @ (ray / np.linalg.norm(ray))
        hit = pb.rayTest(f.position.tolist(), (f.position + 6.0 * d_world).tolist(), physicsClientId=world.cid)[0]
        if hit[0] != world.valve.body:
            continue
        z_geo = float(_to_cam(f, np.array(hit[3]))[2])
        if not np.isfinite(f.depth[v, u]):
            continue
        errs.append(f.depth[v, u] - z_geo)
        sigmas.append(cam.depth_noise_std_1m * z_geo ** 2)
        steps.append(z_geo ** 2 * cam.disparity_step_px / (cam.ir_focal_px * cam.baseline))
    assert len(errs) > 20
    errs, sigmas, steps = np.array(errs), np.array(sigmas), np.array(steps)
    # Noise model: N(0, sigma(z)), then the depth of the nearest disparity step; a few mm for the rim's curvature
    # within one pixel.
    assert np.all(np.abs(errs) < 4 * sigmas + steps + 0.004), np.max(np.abs(errs))
    assert abs(np.mean(errs)) < 0.003


def test_only_the_valve_is_red_and_valve_in_view_at_working_distance(world):
    world.reset(ResetOptions(valve=None))
    f = world.render_camera()
    rgb = f.rgb.astype(int)
    red = (rgb[:, :, 0] > 120) & (rgb[:, :, 0] - rgb[:, :, 1] > 80) & (rgb[:, :, 0] - rgb[:, :, 2] > 80)
    assert red.sum() == 0
    # Valve 0.45 m ahead of the torso at shoulder height (the manipulation distance): whole rim in view.
    torso, _ = world.link_pose('torso')
    v = valve_from_request(np.array([torso[0] + 0.45, 0.0, 0.84]), None, 0.0, (0.0, 0.0, 0.0), ValveParams())
    world.reset(ResetOptions(valve=v))
    f = world.render_camera()
    for ang in np.linspace(0, 2 * np.pi, 12, endpoint=False):
        p = np.asarray(v.position) + np.asarray(v.rotation) @ (v.radius * np.array([np.cos(ang), np.sin(ang), 0]))
        u, vv = f.intrinsics.project(_to_cam(f, p))
        assert 0 <= u < f.intrinsics.width and 0 <= vv < f.intrinsics.height, (ang, u, vv)


def test_floor_can_be_hidden_from_the_camera(world):
    world.reset(ResetOptions(valve=None))
    with_floor = np.isfinite(world.render_camera().depth).mean()
    world.set_ground_visible(False)
    try:
        f = world.render_camera()
        assert np.isfinite(f.depth).mean() < 0.5 * with_floor
        assert f.rgb[-1, 0].tolist() == [255, 255, 255]
    finally:
        world.set_ground_visible(True)


def test_structured_light_effects() -> None:
    """The Xtion-like model on synthetic depth: disparity steps that grow with z^2, no return from oblique or
    dark surfaces, flying pixels between the two sides of a depth edge only, and the parameters checked."""
    from coman_valve_ros.simulation.camera import CameraParams, intrinsics, sensor_depth

    quiet = dict(depth_noise_std_1m=0.0, depth_dropout=0.0, flying_pixel_rate=0.0, dark_dropout=0.0,
                 max_incidence_deg=90.0)
    p = CameraParams(**quiet)
    rng = np.random.default_rng(0)
    ramp = np.linspace(0.8, 3.0, 240 * 320, dtype=np.float32).reshape(240, 320)
    levels = np.unique(sensor_depth(ramp, p, rng))
    gaps = np.diff(levels)
    step = lambda z: z ** 2 * p.disparity_step_px / (p.ir_focal_px * p.baseline)
    assert gaps[0] == pytest.approx(step(0.8), rel=0.05) and gaps[-1] == pytest.approx(step(3.0), rel=0.05)
    # A wall seen ever more obliquely (tilted about the camera's y axis): no return beyond max_incidence_deg.
    k = intrinsics(p)
    u = (np.arange(320) - k.cx) / k.fx
    oblique = CameraParams(**{**quiet, 'max_incidence_deg': 70.0, 'disparity_step_px': 0.0})
    for tilt, returned in ((40.0, True), (80.0, False)):
        t = np.tan(np.radians(tilt))              # plane z = 1.5 + x t  ->  z = 1.5 / (1 - u t)
        z = np.tile((1.5 / (1.0 - u * t)).astype(np.float32), (240, 1))
        z[(z <= 0) | (z > 3.5)] = np.nan
        centre = sensor_depth(z, oblique, rng)[120, 150:170]
        assert np.isfinite(centre).all() == returned, tilt
    # Dark paint: mostly no return; bright paint: all returns.
    flat = np.full((240, 320), 1.2, np.float32)
    dark = CameraParams(**{**quiet, 'dark_dropout': 0.8})
    black, white = np.full((240, 320, 3), 10, np.uint8), np.full((240, 320, 3), 200, np.uint8)
    assert 0.7 < np.isnan(sensor_depth(flat, dark, rng, black)).mean() < 0.9
    assert np.isfinite(sensor_depth(flat, dark, rng, white)).all()
    # A box 0.8 m in front of a wall at 2 m: flying pixels on the box's border only, between 0.8 and 2 m.
    scene = np.full((240, 320), 2.0, np.float32)
    scene[80:160, 100:220] = 0.8
    fly = CameraParams(**{**quiet, 'flying_pixel_rate': 1.0, 'disparity_step_px': 0.0})
    out = sensor_depth(scene, fly, rng)
    moved = np.abs(out - scene) > 1e-6
    assert moved.any() and ((out[moved] > 0.8) & (out[moved] < 2.0)).all()
    border = np.zeros_like(moved)
    border[80:160, 100:220] = True
    border[81:159, 101:219] = False
    assert (moved <= border).all()                # inside the box and on the wall: untouched
    with pytest.raises(ValueError, match='baseline'):
        CameraParams(baseline=0.0).validate()
