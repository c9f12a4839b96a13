r"""Benchmark of the valve detector on frames rendered by the simulator (PyBullet, 640x480, default noise).

Drives the pure simulation module directly (no ROS): for each randomised valve pose (distance 0.5-2.0 m,
lateral +-0.4 m, centre height 0.6-1.0 m, yaw and tilt of the face +-30 deg, radius 0.08-0.25 m) the world is
reset, one RGB-D frame is rendered from the torso camera, and the detector's single-frame estimate is compared
with the simulator's true valve pose expressed in ``torso`` (ground truth: allowed here, never in perception).

"Whole rim in view": >= 97 % of the true rim's centre-line points project onto red pixels with the whole tube
cross-section >= 3 px inside the image (so rims cut by the image border or hidden behind the robot's own arms
do not count as visible).
Besides the detection rate on visible rims, it reports how often a partly visible rim was accepted
(``partial_accepted``: partial views are fitted by default when the observed arc covers >= 50 % of the rim,
with the accuracy of those fits in ``partial_accepted_errors``) and false detections on frames without a
valve.

Close range (``close_range``, ``--close-poses``, default 40): the manipulation stance, hub 0.28-0.45 m ahead
of the torso origin, centre height 0.6-1.0 m, radius 0.10-0.20 m, face yaw/tilt +-10 deg, robot in its
initial posture. The rim is cut by the bottom image border there; grouped by the share of the true rim in
view (``rim_in_view`` >= 0.55: observable, the detector should fit it; < 0.45: a short arc, it should say so;
in between: either is fine). ``wrong_fits`` = accepted estimates with centre error > 10 mm or radius error
> 5 mm (never acceptable). Share of the rim's centre line inside the 640x480 image at the stance (geometry
only, valve facing the robot, hub d ahead of the torso origin, centre height h, radius R 0.10 / 0.15 / 0.20):

  | d \ h | 0.60 m | 0.69 m | 0.80 m | 0.90 m | 1.00 m |
  |---|---|---|---|---|---|
  | 0.30 m | 0 / 0 / 0 | 0 / 0 / .20 | .32 / .39 / .41 | .65 / .60 / .35 | .68 / .54 / .35 |
  | 0.33 m | 0 / 0 / 0 | 0 / .19 / .29 | .45 / .47 / .47 | .82 / .69 / .64 | 1 / .74 / .55 |
  | 0.36 m | 0 / 0 / .16 | .17 / .31 / .36 | .57 / .55 / .54 | 1 / .81 / .71 | 1 / 1 / .79 |
  | 0.40 m | 0 / .19 / .29 | .39 / .42 / .45 | .78 / .67 / .62 | 1 / 1 / .84 | 1 / 1 / 1 |
  | 0.45 m | .30 / .37 / .40 | .60 / .56 / .55 | 1 / .89 / .75 | 1 / 1 / 1 | 1 / 1 / 1 |

With min_angular_coverage 0.5 a valve at torso height (0.69 m) is observable from 0.45 m on, not at the
0.30-0.33 m stance: there the torso camera (30 deg down, 45 deg FOV) sees at most the top of the rim.

Times: wall time of ``detect`` per frame (all frames, and frames with the whole rim in view, where the full
fit runs), plus its CPU time: on a shared machine the wall time includes waiting for a core.

Also measured (``--compare-bare``): the same frames fitted with a bare circle (tube radius 0, plain distance
residual), which shows the bias the tube model removes.

Usage: .venv/bin/python test/benchmarks/bench_perception.py [--poses 120] [--close-poses 40] [--seed 1]
       [--compare-bare] [--width 640 --height 480]
(PyBullet's warnings go to stderr; stdout is the JSON alone.) About 40 % of the issue's
pose distribution shows the whole rim (the torso camera looks 35 deg down; near or high valves leave the view).
Prints one JSON object.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

from coman_valve_ros.perception import DetectorParams, PinholeCamera, ValveDetector
from coman_valve_ros.perception.camera_pose import CameraPoseSource
from coman_valve_ros.simulation.camera import CameraParams
from coman_valve_ros.simulation.valve import ValveParams
from coman_valve_ros.simulation.world import TORSO_X_IN_BASE, ComanWorld, ResetOptions, WorldConfig

FACING = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # hub z toward the robot (-x world)


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def random_valve(rng: np.random.Generator) -> ValveParams:
    """A valve pose/size from the issue's distribution (world frame, robot at the origin facing +x)."""
    dist, lateral, height = rng.uniform(0.5, 2.0), rng.uniform(-0.4, 0.4), rng.uniform(0.6, 1.0)
    yaw, tilt = np.radians(rng.uniform(-30.0, 30.0)), np.radians(rng.uniform(-30.0, 30.0))
    rot = rot_z(yaw) @ FACING @ rot_x(tilt)          # yaw about the vertical, tilt about the face's x
    return ValveParams(position=(float(dist), float(lateral), float(height)),
                       rotation=tuple(tuple(float(v) for v in row) for row in rot),
                       radius=float(rng.uniform(0.08, 0.25)))


def random_close_valve(rng: np.random.Generator) -> ValveParams:
    """A valve at the manipulation stance: hub 0.28-0.45 m ahead of the torso origin (world frame)."""
    dist, lateral, height = rng.uniform(0.28, 0.45), rng.uniform(-0.05, 0.05), rng.uniform(0.6, 1.0)
    yaw, tilt = np.radians(rng.uniform(-10.0, 10.0)), np.radians(rng.uniform(-10.0, 10.0))
    rot = rot_z(yaw) @ FACING @ rot_x(tilt)
    return ValveParams(position=(float(TORSO_X_IN_BASE + dist), float(lateral), float(height)),
                       rotation=tuple(tuple(float(v) for v in row) for row in rot),
                       radius=float(rng.uniform(0.10, 0.20)))


def close_range(world: ComanWorld, cam: PinholeCamera, t_torso_cam: np.ndarray, detector: ValveDetector,
                poses: int, seed: int) -> dict:
    """The close-range group (see the module docstring)."""
    rng = np.random.default_rng(seed + 7)
    groups = {'observable': [], 'between': [], 'short_arc': []}
    accepted, wrong, reasons, times = [], 0, {}, []
    for i in range(poses):
        valve = random_close_valve(rng)
        world.reset(ResetOptions(valve=valve, seed=seed * 1000 + 500 + i))
        world.step(1)
        frame = world.render_camera()
        center_t, axis_t = truth_in_torso(world, valve)
        vis = rim_visible_fraction(frame, cam, t_torso_cam, center_t, axis_t, valve.radius, valve.tube_radius)
        det = detector.detect(frame.rgb, frame.depth, cam, t_torso_cam)
        times.append(det.elapsed)
        key = 'observable' if vis >= 0.55 else 'short_arc' if vis < 0.45 else 'between'
        groups[key].append(det.estimate is not None)
        if det.estimate is not None:
            e = errors(det.estimate, center_t, axis_t, valve.radius)
            accepted.append(e)
            wrong += int(e['center_mm'] > 10.0 or abs(e['radius_mm']) > 5.0)
        else:
            reasons[f'{key}:{det.reason}'] = reasons.get(f'{key}:{det.reason}', 0) + 1
    t = np.array(times or [np.nan]) * 1e3
    return {'poses': poses, 'range_ahead_of_torso_m': [0.28, 0.45], 'height_m': [0.6, 1.0],
            'radius_m': [0.10, 0.20],
            **{f'{k}_frames': len(v) for k, v in groups.items()},
            **{f'{k}_accepted': int(sum(v)) for k, v in groups.items()},
            'detection_rate_observable': sum(groups['observable']) / max(1, len(groups['observable'])),
            'wrong_fits': wrong, 'rejected_reasons': reasons, 'accepted_errors': summary(accepted),
            'time_per_frame_median_ms': float(np.median(t))}


def truth_in_torso(world: ComanWorld, valve: ValveParams) -> tuple[np.ndarray, np.ndarray]:
    p_t, r_t = world.link_pose('torso')
    return r_t.T @ (np.asarray(valve.position) - p_t), r_t.T @ np.asarray(valve.rotation)[:, 2]


def rim_visible_fraction(frame, cam: PinholeCamera, t_torso_cam: np.ndarray, center_t: np.ndarray,
                         axis_t: np.ndarray, radius: float, tube_radius: float) -> float:
    """Share of the true rim centre line that projects onto a red pixel AND whose whole tube cross-section
    (the simulator's rim is 24 capsules: their ends stick out by up to ~0.9 % of R) lies >= 3 px inside."""
    t_cam_torso = np.linalg.inv(t_torso_cam)
    c = t_cam_torso[:3, :3] @ center_t + t_cam_torso[:3, 3]
    n = t_cam_torso[:3, :3] @ axis_t
    e1 = np.cross(n, [1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.cross(n, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    t = np.linspace(0.0, 2.0 * np.pi, 144, endpoint=False)
    u = np.cos(t)[:, None] * e1 + np.sin(t)[:, None] * e2
    pts = c + radius * u
    extent = tube_radius + 0.009 * radius
    section = [c + (radius + a * extent) * u + b * extent * n for a in (-1, 0, 1) for b in (-1, 0, 1)]
    if any(np.any(p[:, 2] <= 0.05) for p in section):
        return 0.0
    inside = np.ones(len(pts), bool)
    for p in section:
        uv_s = cam.project(p)
        inside &= ((uv_s[:, 0] >= 3) & (uv_s[:, 0] <= cam.width - 4) & (uv_s[:, 1] >= 3)
                   & (uv_s[:, 1] <= cam.height - 4))
    uv = np.round(cam.project(pts)).astype(int)
    rgb = frame.rgb
    red = np.zeros(len(pts), bool)
    u_px, v_px = uv[inside, 0], uv[inside, 1]
    px = rgb[v_px, u_px].astype(int)
    red[inside] = (px[:, 0] > 90) & (px[:, 0] > 2.5 * px[:, 1]) & (px[:, 0] > 2.5 * px[:, 2])
    return float(red.mean())


def errors(est, center_t: np.ndarray, axis_t: np.ndarray, radius: float) -> dict[str, float]:
    d = est.center - center_t
    return {'center_mm': 1e3 * float(np.linalg.norm(d)),
            'center_along_axis_mm': 1e3 * float(d @ axis_t),       # + = toward the robot (the camera side)
            'axis_deg': float(np.degrees(np.arccos(np.clip(est.axis @ axis_t, -1.0, 1.0)))),
            'radius_mm': 1e3 * float(est.radius - radius)}


def summary(rows: list[dict[str, float]]) -> dict[str, float]:
    if not rows:
        return {}
    c = np.array([r['center_mm'] for r in rows])
    a = np.array([r['axis_deg'] for r in rows])
    r = np.array([r['radius_mm'] for r in rows])
    along = np.array([r['center_along_axis_mm'] for r in rows])
    return {'n': len(rows), 'center_err_median_mm': float(np.median(c)),
            'center_err_p95_mm': float(np.percentile(c, 95)),
            'center_err_max_mm': float(c.max()), 'center_bias_along_axis_mean_mm': float(along.mean()),
            'axis_err_median_deg': float(np.median(a)), 'axis_err_p95_deg': float(np.percentile(a, 95)),
            'radius_err_median_abs_mm': float(np.median(np.abs(r))),
            'radius_err_p95_abs_mm': float(np.percentile(np.abs(r), 95)),
            'radius_bias_mean_mm': float(r.mean())}


class CStdoutToStderr:
    """PyBullet's C code prints warnings on fd 1; send them to stderr so stdout is only the JSON."""

    def __enter__(self) -> 'CStdoutToStderr':
        sys.stdout.flush()
        self._saved = os.dup(1)
        os.dup2(2, 1)
        return self

    def __exit__(self, *exc: object) -> None:
        sys.stdout.flush()
        os.dup2(self._saved, 1)
        os.close(self._saved)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--poses', type=int, default=120)
    ap.add_argument('--empty', type=int, default=6, help='frames without a valve / valve behind the robot')
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--close-poses', type=int, default=40, help='manipulation-stance poses (0.28-0.45 m)')
    ap.add_argument('--min-angular-coverage', type=float, default=None,
                    help='detector min_angular_coverage (default: the DetectorParams default)')
    ap.add_argument('--width', type=int, default=640, help='image width [px] (sim_node default: 320)')
    ap.add_argument('--height', type=int, default=480, help='image height [px] (sim_node default: 240)')
    ap.add_argument('--compare-bare', action='store_true', help='also fit a bare circle (no tube model)')
    ap.add_argument('--mask-source', default=None, help="detector's candidate pixels: colour | depth | both "
                    '(default: the DetectorParams default)')
    args = ap.parse_args()
    with CStdoutToStderr():
        out = run(args)
    json.dump(out, sys.stdout, indent=1)
    print()


def random_poses(world: ComanWorld, cam: PinholeCamera, t_torso_cam: np.ndarray, detector: ValveDetector,
                 bare: ValveDetector | None, rng: np.random.Generator, poses: int, seed: int) -> dict:
    """The issue's pose distribution: per frame the detector's estimate against the truth, tallied by how much
    of the rim is in view (whole rim, partly, not at all); ``bare`` (when given) fits the whole-rim frames
    again with a bare circle."""
    tally: dict = {'visible_rows': [], 'visible_bare': [], 'times': [], 'times_visible': [], 'cpu_visible': [],
                   'reasons_missed': {}, 'n_visible': 0, 'n_detected': 0, 'n_partial': 0, 'n_partial_accepted': 0,
                   'partial_rows': []}
    for i in range(poses):
        valve = random_valve(rng)
        world.reset(ResetOptions(valve=valve, seed=seed * 1000 + i))
        world.step(1)
        frame = world.render_camera()
        center_t, axis_t = truth_in_torso(world, valve)
        vis = rim_visible_fraction(frame, cam, t_torso_cam, center_t, axis_t, valve.radius, valve.tube_radius)
        c0 = time.process_time()
        det = detector.detect(frame.rgb, frame.depth, cam, t_torso_cam)
        cpu = time.process_time() - c0
        tally['times'].append(det.elapsed)
        if vis >= 0.97:
            tally['n_visible'] += 1
            tally['times_visible'].append(det.elapsed)
            tally['cpu_visible'].append(cpu)
            if det.estimate is not None:
                tally['n_detected'] += 1
                tally['visible_rows'].append(errors(det.estimate, center_t, axis_t, valve.radius))
            else:
                tally['reasons_missed'][det.reason] = tally['reasons_missed'].get(det.reason, 0) + 1
            if bare is not None:
                b = bare.detect(frame.rgb, frame.depth, cam, t_torso_cam)
                if b.estimate is not None:
                    tally['visible_bare'].append(errors(b.estimate, center_t, axis_t, valve.radius))
        elif vis > 0.05:
            tally['n_partial'] += 1
            if det.estimate is not None:
                tally['n_partial_accepted'] += 1
                tally['partial_rows'].append(errors(det.estimate, center_t, axis_t, valve.radius))
    return tally


def false_detections(world: ComanWorld, cam: PinholeCamera, t_torso_cam: np.ndarray, detector: ValveDetector,
                     frames: int) -> int:
    """Estimates on ``frames`` frames without a valve in view (no valve, or one behind the robot)."""
    found = 0
    for j in range(frames):
        if j % 2 == 0:
            opts = ResetOptions(valve=None, seed=j)
        else:   # a valve behind the robot
            rot = rot_z(math.pi) @ FACING
            opts = ResetOptions(valve=ValveParams(position=(-1.0, 0.1 * j, 0.8),
                                                  rotation=tuple(tuple(float(v) for v in r) for r in rot)), seed=j)
        world.reset(opts)
        world.step(1)
        frame = world.render_camera()
        det = detector.detect(frame.rgb, frame.depth, cam, t_torso_cam)
        found += int(det.estimate is not None)
    return found


def run(args: argparse.Namespace) -> dict:
    """The benchmark proper; returns the JSON object."""
    rng = np.random.default_rng(args.seed)
    world = ComanWorld(WorldConfig(camera=CameraParams(width=args.width, height=args.height)))
    k = world.camera_intrinsics()
    cam = PinholeCamera.from_k(k.k, k.width, k.height)
    t_torso_cam = CameraPoseSource().pose()
    overrides = {k: v for k, v in (('min_angular_coverage', args.min_angular_coverage),
                                   ('mask_source', args.mask_source)) if v is not None}
    detector = ValveDetector(DetectorParams(**overrides))
    bare = ValveDetector(DetectorParams(tube_radius=0.0, visible_residual=False, band_floor=0.015,
                                        max_residual=0.015, max_hole_occupancy=1.0))
    tally = random_poses(world, cam, t_torso_cam, detector, bare if args.compare_bare else None, rng,
                         args.poses, args.seed)
    n_false = false_detections(world, cam, t_torso_cam, detector, args.empty)
    close = close_range(world, cam, t_torso_cam, detector, args.close_poses, args.seed)
    world.close()
    t = np.array(tally['times']) * 1e3
    tv = np.array(tally['times_visible'] or [np.nan]) * 1e3
    n_visible, n_detected, partial_rows = tally['n_visible'], tally['n_detected'], tally['partial_rows']
    out = {
        'benchmark': 'perception', 'poses': args.poses, 'seed': args.seed,
        'image': f'{cam.width}x{cam.height}', 'min_angular_coverage': detector.params.min_angular_coverage,
        'noise': {'depth_noise_std_1m': CameraParams().depth_noise_std_1m, 'dropout': CameraParams().depth_dropout},
        'whole_rim_visible': n_visible, 'detected_when_visible': n_detected,
        'detection_rate_visible': n_detected / max(1, n_visible), 'missed_reasons': tally['reasons_missed'],
        **summary(tally['visible_rows']),
        'partial_views': tally['n_partial'], 'partial_accepted': tally['n_partial_accepted'],
        'partial_accepted_center_err_max_mm': max((r['center_mm'] for r in partial_rows), default=None),
        'partial_accepted_errors': summary(partial_rows),
        'empty_frames': args.empty, 'false_detections': n_false,
        'time_per_frame_median_ms': float(np.median(t)), 'time_per_frame_p95_ms': float(np.percentile(t, 95)),
        'time_per_frame_min_ms': float(t.min()),
        'time_visible_rim_median_ms': float(np.median(tv)), 'time_visible_rim_p95_ms': float(np.percentile(tv, 95)),
        'cpu_time_visible_rim_median_ms': 1e3 * float(np.median(tally['cpu_visible'] or [np.nan])),
        'load_average_1min': os.getloadavg()[0],
        'targets': {'center_err_median_mm': 5.0, 'center_err_p95_mm': 10.0, 'axis_err_median_deg': 2.0,
                    'radius_err_median_abs_mm': 3.0, 'detection_rate_visible': 0.95, 'time_per_frame_ms': 30.0},
    }
    out['close_range'] = close
    if args.compare_bare:
        out['bare_circle'] = summary(tally['visible_bare'])
    return out

if __name__ == '__main__':
    t0 = time.time()
    main()
    print(f'# wall time {time.time() - t0:.1f} s', file=sys.stderr)
