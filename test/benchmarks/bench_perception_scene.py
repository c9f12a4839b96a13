r"""Benchmark of issue 22's acceptance: the valve detector on the cluttered wall, for every valve paint, and on
cluttered walls without a valve. Prints one JSON object.

Drives the pure simulation directly (no ROS), camera model as in sim_node (structured-light depth, see
sim/README.md "Sensors"). For each of ``--poses`` random valve poses (distance 0.6-2.0 m, lateral +-0.4 m, centre
height 0.6-1.0 m, face yaw +-30 deg, axis horizontal as on a wall, radius 0.08-0.25 m) and each paint (red, grey,
black, yellow) the world is reset with ``scene=cluttered_wall`` (clutter seed = pose index) and one RGB-D frame is
rendered at 320x240 and at 640x480; the detector's single-frame estimate is compared with the simulator's truth
in ``torso`` (ground truth: allowed here, never in perception).

"Visible rim": >= 97 % of 72 points on the rim's centre line project >= 3 px inside the image and a ray cast from
the camera to each hits the valve first (geometry, not colour: a grey rim is as visible as a red one).
Per paint: ``detection_rate_visible`` (target 0.95), centre error median / p95 (5 / 10 mm), axis error median
(2 deg), radius error median (3 mm), over the 640x480 frames. ``empty_walls``: ``--empty`` cluttered walls whose
valve wheel is removed (the pipe stub stays): single-frame detections there (target 0; stricter than confirmed
ones). ``time_per_frame_ms``: detector wall time per frame at each size, median and p95 (targets 30 ms at
320x240, 60 ms at 640x480). The head camera's share of fresh estimates at the manipulation stance (the
issue's last figure) is not measured: the robot has no head camera yet.

  .venv/bin/python test/benchmarks/bench_perception_scene.py [--poses 200] [--empty 100] [--seed 1]
"""
from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np
import pybullet as pb
from bench_perception import CStdoutToStderr, errors, summary, truth_in_torso

from coman_valve_ros.perception import DetectorParams, PinholeCamera, ValveDetector
from coman_valve_ros.perception.camera_pose import CameraPoseSource
from coman_valve_ros.simulation.camera import CameraParams
from coman_valve_ros.simulation.scene import MATERIALS, SceneSpec
from coman_valve_ros.simulation.valve import ValveParams
from coman_valve_ros.simulation.world import ComanWorld, ResetOptions, WorldConfig

FACING = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # hub z toward the robot (-x world)
SIZES = ((320, 240), (640, 480))


def random_wall_valve(rng: np.random.Generator, material: str) -> ValveParams:
    dist, lateral, height = rng.uniform(0.6, 2.0), rng.uniform(-0.4, 0.4), rng.uniform(0.6, 1.0)
    yaw = math.radians(rng.uniform(-30.0, 30.0))
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ FACING
    return ValveParams(position=(float(dist), float(lateral), float(height)),
                       rotation=tuple(tuple(float(v) for v in row) for row in rot),
                       radius=float(rng.uniform(0.08, 0.25)), material=material, mount='wall')


def rim_visible(world: ComanWorld, frame, cam: PinholeCamera, valve: ValveParams) -> bool:
    """Geometric visibility of the rim (see the module docstring)."""
    R, c = np.asarray(valve.rotation), np.asarray(valve.position)
    t = np.linspace(0.0, 2 * math.pi, 72, endpoint=False)
    pts = c + valve.radius * (np.cos(t)[:, None] * R[:, 0] + np.sin(t)[:, None] * R[:, 1])
    p_cam = (pts - frame.position) @ frame.rotation            # world -> optical
    if np.any(p_cam[:, 2] <= 0.05):
        return False
    uv = cam.project(p_cam)
    inside = (uv[:, 0] >= 3) & (uv[:, 0] <= cam.width - 4) & (uv[:, 1] >= 3) & (uv[:, 1] <= cam.height - 4)
    hits = pb.rayTestBatch([frame.position.tolist()] * len(pts), (frame.position + 1.02 * (pts - frame.position))
                           .tolist(), physicsClientId=world.cid)
    seen = np.array([h[0] == world.valve.body for h in hits])
    return bool((inside & seen).mean() >= 0.97)


def run(args: argparse.Namespace) -> dict:
    worlds = {size: ComanWorld(WorldConfig(camera=CameraParams(width=size[0], height=size[1]))) for size in SIZES}
    cams = {}
    for size, w in worlds.items():
        k = w.camera_intrinsics()
        cams[size] = PinholeCamera.from_k(k.k, k.width, k.height)
    t_torso_cam = CameraPoseSource().pose()
    detector = ValveDetector(DetectorParams(mask_source=args.mask_source))
    times: dict[str, list[float]] = {f'{w}x{h}': [] for w, h in SIZES}
    per_material = {}
    for material in MATERIALS:
        rng = np.random.default_rng(args.seed)           # the same poses for every paint
        rows, visible, detected, reasons = [], 0, 0, {}
        for i in range(args.poses):
            valve = random_wall_valve(rng, material)
            scene = SceneSpec('cluttered_wall', material, args.seed * 1000 + i)
            for size, world in worlds.items():
                world.reset(ResetOptions(valve=valve, seed=i, scene=scene))
                frame = world.render_camera()
                det = detector.detect(frame.rgb, frame.depth, cams[size], t_torso_cam)
                times[f'{size[0]}x{size[1]}'].append(1e3 * det.elapsed)
                if size != SIZES[-1] or not rim_visible(world, frame, cams[size], valve):
                    continue
                visible += 1
                if det.estimate is None:
                    reasons[det.reason] = reasons.get(det.reason, 0) + 1
                    continue
                detected += 1
                center_t, axis_t = truth_in_torso(world, valve)
                rows.append(errors(det.estimate, center_t, axis_t, valve.radius))
        per_material[material] = {'visible': visible, 'detected': detected,
                                  'detection_rate_visible': detected / visible if visible else None,
                                  'missed_because': reasons, **summary(rows)}
    false = 0
    world, cam = worlds[SIZES[-1]], cams[SIZES[-1]]
    rng = np.random.default_rng(args.seed + 99)
    for j in range(args.empty):
        valve = random_wall_valve(rng, 'grey')
        world.reset(ResetOptions(valve=valve, seed=j, scene=SceneSpec('cluttered_wall', 'grey', 50_000 + j)))
        pb.removeBody(world.valve.body, physicsClientId=world.cid)          # the wheel goes; the stub stays
        frame = world.render_camera()
        false += int(detector.detect(frame.rgb, frame.depth, cam, t_torso_cam).estimate is not None)
    for w in worlds.values():
        w.close()
    return {'benchmark': 'perception_scene', 'poses': args.poses, 'seed': args.seed, 'scene': 'cluttered_wall',
            'mask_source': args.mask_source,
            'materials': per_material, 'empty_walls': args.empty, 'false_detections_empty_walls': false,
            'time_per_frame_ms': {k: {'median': float(np.median(v)), 'p95': float(np.percentile(v, 95))}
                                  for k, v in times.items()},
            'head_camera_fresh_share': None,
            'targets': {'detection_rate_visible': 0.95, 'center_err_median_mm': 5.0, 'center_err_p95_mm': 10.0,
                        'axis_err_median_deg': 2.0, 'radius_err_median_abs_mm': 3.0,
                        'false_detections_empty_walls': 0, 'time_per_frame_ms': {'320x240': 30.0, '640x480': 60.0}}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--poses', type=int, default=200)
    ap.add_argument('--empty', type=int, default=100)
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--mask-source', default='colour', help="detector's candidate pixels: colour | depth | both")
    args = ap.parse_args()
    with CStdoutToStderr():
        out = run(args)
    json.dump(out, sys.stdout, indent=1)
    print()


if __name__ == '__main__':
    main()
