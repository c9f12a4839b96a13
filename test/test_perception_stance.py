"""The detector on simulator frames at the manipulation stance (pure: ComanWorld + detector, no ROS).

At the stance the valve hub is ~0.30 m ahead of the torso origin and the torso camera (1.28 m up, 30 deg
down, 45 deg vertical FOV) sees the rim cut by the bottom image border: a partial view. Where the observed
arc covers >= min_angular_coverage of the rim the default detector must fit it within the issue's
tolerances; where only a short arc is in view (the valve at torso height, 0.69 m) it must say so instead of
fitting a meaningless circle (the refinement used to diverge there: radius -0.7 m, +11 m).
The truth comes from the simulator (tests only); the robot holds its initial posture (arms down).
"""
from __future__ import annotations

import numpy as np
import pytest

from coman_valve_ros import names
from coman_valve_ros.perception import PinholeCamera, ValveDetector
from coman_valve_ros.perception.camera_pose import CameraPoseSource
from coman_valve_ros.simulation.valve import ValveParams
from coman_valve_ros.simulation.world import (ComanWorld, ResetOptions, WorldConfig, valve_from_request,
                                              valve_position_ahead_of_torso)


@pytest.fixture(scope='module')
def world():
    w = ComanWorld(WorldConfig())          # sim_node's default camera: 320x240
    yield w
    w.close()


def frame_at(world: ComanWorld, distance: float, height: float, radius: float, seed: int = 1):
    """Reset with the valve ``distance`` ahead of the torso, facing the robot; one frame + truth in torso."""
    hub = valve_position_ahead_of_torso((0.0, 0.0, 0.0), distance, height)
    valve = valve_from_request(hub, None, 0.0, (0.0, 0.0, 0.0), ValveParams(radius=radius))
    world.reset(ResetOptions(valve=valve, seed=seed))
    world.step(5)
    frame = world.render_camera()
    p_t, r_t = world.link_pose(names.FRAME_TORSO)
    return frame, r_t.T @ (np.asarray(valve.position) - p_t), r_t.T @ np.asarray(valve.rotation)[:, 2]


def camera(world: ComanWorld) -> PinholeCamera:
    k = world.camera_intrinsics()
    return PinholeCamera.from_k(k.k, k.width, k.height)


# Close-range stances where the observed arc is long enough (cf. the table of the rim share in view in
# test/benchmarks/bench_perception.py): distance ahead of the torso [m], centre height [m], radius [m].
VISIBLE = [(0.30, 0.90, 0.15), (0.33, 1.00, 0.20), (0.36, 0.80, 0.10)]


@pytest.mark.parametrize('distance, height, radius', VISIBLE)
def test_stance_partial_view_within_tolerance(world, distance, height, radius):
    frame, c_true, ax_true = frame_at(world, distance, height, radius)
    det = ValveDetector().detect(frame.rgb, frame.depth, camera(world), CameraPoseSource().pose())
    assert det.reason == 'ok', det.detail
    est = det.estimate
    assert est.partial_view                                   # the rim is cut by the image border
    assert np.linalg.norm(est.center - c_true) < 0.005
    assert np.degrees(np.arccos(np.clip(est.axis @ ax_true, -1.0, 1.0))) < 2.0
    assert abs(est.radius - radius) < 0.003
    assert est.quality <= min(est.angular_coverage, 0.9)      # confidence scaled by the coverage


@pytest.mark.parametrize('radius', [0.15, 0.20])
def test_stance_at_torso_height_is_a_short_arc_and_rejected(world, radius):
    # Hub 0.30 m ahead at 0.69 m: the rim centre line is below the image; only the top of the tube shows.
    frame, _, _ = frame_at(world, 0.30, 0.69, radius)
    det = ValveDetector().detect(frame.rgb, frame.depth, camera(world), CameraPoseSource().pose())
    assert det.estimate is None
    assert det.reason in ('low_angular_coverage', 'no_candidate', 'too_few_points'), (det.reason, det.detail)


@pytest.mark.parametrize('distance, height, radius', [(0.28, 0.69, 0.20), (0.28, 0.80, 0.10), (0.30, 0.69, 0.15)])
def test_short_arc_refinement_stays_sane(world, distance, height, radius):
    """Without the arc-coverage gate the torus least squares must still behave on these short arcs: it
    used to run off to R = -22 m, -29 m, -0.74 m here (unbounded Gauss-Newton steps)."""
    from dataclasses import replace

    from coman_valve_ros.perception import DetectorParams
    from coman_valve_ros.perception.rim_fit import fit_rim
    from coman_valve_ros.perception.segmentation import find_candidates, red_mask

    frame, _, _ = frame_at(world, distance, height, radius)
    cam, p = camera(world), DetectorParams()
    cand = find_candidates(red_mask(frame.rgb, p.segmentation()), p.segmentation())[0]
    z = frame.depth[cand.v, cand.u].astype(float)
    ok = np.isfinite(z) & (z >= p.min_range)
    pts = cam.backproject(cand.u[ok].astype(float), cand.v[ok].astype(float), z[ok])
    params = replace(p.rim_fit(float(np.median(z[ok])), cam.fx), min_arc_coverage=0.0)
    fit = fit_rim(pts, params, np.random.default_rng(0))
    assert abs(fit.radius - radius) < 0.04, fit.radius
    assert fit.angular_coverage < p.min_angular_coverage     # ... and the detector rejects it by coverage
