"""Benchmark: approach_valve from randomised starts (sim in lockstep, walking_node, in one process).

Starts: valve distance 0.8-2.5 m, bearing +-40 deg (direction of the valve seen from the robot), valve face yaw
+-45 deg (relative to facing the robot start); valve centre at torso height, rim radius 0.15 m, a 90 deg turn.
Success: the action succeeded (within tolerance AND the whole task IK-feasible from the planned stance), the
true valve is within 2 cm / 3 deg of where the stance wants it, and the 90 deg arc is IK-feasible from the true
pose. Prints one JSON object.

``--valve-source truth`` (default): ValveData published by this script from the simulator's ground truth,
camera off (isolates walking + placement; bearings up to 40 deg exceed the camera's +-29 deg field of view).
``--valve-source perception``: the real perception node on the simulated camera; bearings then +-25 deg so
that the valve is in view at the start.

Run: .venv/bin/python test/benchmarks/bench_walking.py [--runs 20] [--seed 1] [--valve-source truth]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))

from coman_valve_ros.testing.ros_harness import RosHarness, isolate_dds

isolate_dds()

import numpy as np  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from coman_valve_msgs.srv import ResetWorld  # noqa: E402
from coman_valve_ros import names  # noqa: E402
from coman_valve_ros.nodes.sim_node import SimNode  # noqa: E402
from coman_valve_ros.nodes.walking_node import WalkingNode  # noqa: E402
from coman_valve_ros.walking.placement import ValveEstimate  # noqa: E402
from test_walking_node import (TORSO_HEIGHT, TruthValvePublisher, placement_errors, run_approach,  # noqa: E402
                               truth_valve_in)


def yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def random_start(rng: np.random.Generator, camera: bool) -> tuple[float, float, float]:
    """Valve distance [m], bearing [rad] and face yaw [rad] of one run (drawn in this order)."""
    d = float(rng.uniform(0.8, 2.5))
    # perception: keep the valve inside the camera's +-29 deg horizontal field of view at the start
    max_bearing = math.radians(25 if camera else 40)
    bearing = float(rng.uniform(-max_bearing, max_bearing))
    face = float(rng.uniform(-math.radians(45), math.radians(45)))
    return d, bearing, face


def reset_request(d: float, bearing: float, face: float, seed: int) -> ResetWorld.Request:
    """The ResetWorld request putting the valve at distance ``d`` [m] and ``bearing`` [rad] from the robot,
    its face turned by ``face`` [rad] from facing the robot start, at torso height."""
    from coman_valve_ros.perception.geometry import rotation_to_quaternion

    vx, vy = d * math.cos(bearing), d * math.sin(bearing)
    # valve z toward the robot start (yaw of z = bearing + pi), then turned by `face` about the vertical
    yaw_z = bearing + math.pi + face
    R = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # hub: z along world +x, y up
    Rz = np.array([[math.cos(yaw_z), -math.sin(yaw_z), 0], [math.sin(yaw_z), math.cos(yaw_z), 0],
                   [0, 0, 1.0]])
    q = rotation_to_quaternion(Rz @ R)
    req = ResetWorld.Request()
    req.valve_pose.position.x, req.valve_pose.position.y = vx, vy
    o = req.valve_pose.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in q)
    req.stand_height = TORSO_HEIGHT
    req.spring_stiffness = req.viscous_damping = req.friction_torque = -1.0
    req.seed = seed
    return req


def approach_once(ros: RosHarness, helper, sim: SimNode, walking: WalkingNode, i: int, start: tuple) -> dict:
    """Run approach_valve from the world just reset; the run's record (an ``error`` when the action did not
    finish)."""
    d, bearing, face = start
    t_sim0, t0 = sim.world.time, time.monotonic()
    try:
        result, _ = run_approach(ros, helper, math.pi / 2, timeout_wall=300.0)
    except AssertionError as exc:
        return {'run': i, 'distance': d, 'bearing_deg': math.degrees(bearing),
                'face_deg': math.degrees(face), 'error': str(exc)}
    wall = time.monotonic() - t0
    pos_err, head_err = (placement_errors(sim, walking) if walking._approach.plan is not None
                         else (math.inf, math.inf))
    p, Rt = truth_valve_in(sim, names.FRAME_TORSO)
    feasible = walking._evaluator.evaluate(ValveEstimate(p, Rt, sim.world.valve.params.radius),
                                           math.pi / 2).feasible
    ok = bool(result.success and pos_err < 0.02 and abs(head_err) < math.radians(3.0) and feasible)
    return {'run': i, 'distance': round(d, 3), 'bearing_deg': round(math.degrees(bearing), 1),
            'face_deg': round(math.degrees(face), 1), 'success': ok,
            'action_success': bool(result.success), 'message': result.message,
            'position_error_mm': round(pos_err * 1000, 2),
            'heading_error_deg': round(math.degrees(head_err), 3), 'arc_feasible_at_truth': feasible,
            'steps': int(result.steps_taken), 'iterations': int(result.iterations),
            'sim_time_s': round(sim.world.time - t_sim0, 1), 'wall_time_s': round(wall, 1)}


def summary(valve_source: str, runs: list[dict]) -> dict:
    """The printed result: success rate against the target, median / max of each figure, the failures."""
    done = [r for r in runs if 'success' in r]
    ok = [r for r in done if r['success']]

    def stats(key: str) -> dict[str, float]:
        vals = [abs(r[key]) for r in done if math.isfinite(r[key])]
        if not vals:
            return {}
        return {'median': round(statistics.median(vals), 3), 'max': round(max(vals), 3)}

    return {
        'benchmark': 'walking approach_valve', 'valve_source': valve_source, 'runs': len(runs),
        'success_rate': round(len(ok) / max(1, len(runs)), 3), 'target_success_rate': 0.95,
        'position_error_mm': stats('position_error_mm'), 'heading_error_deg': stats('heading_error_deg'),
        'steps': stats('steps'), 'iterations': stats('iterations'), 'sim_time_s': stats('sim_time_s'),
        'wall_time_s': stats('wall_time_s'),
        'failures': [{k: r.get(k) for k in ('run', 'distance', 'bearing_deg', 'face_deg', 'message', 'error',
                                            'position_error_mm', 'arc_feasible_at_truth')}
                     for r in runs if not r.get('success')],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--runs', type=int, default=20)
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--valve-source', choices=('truth', 'perception'), default='truth')
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    ros = RosHarness.create()
    camera = args.valve_source == 'perception'
    sim = ros.add(SimNode(context=ros.context, parameter_overrides=[
        Parameter('clock_mode', value='lockstep'), Parameter('camera_enabled', value=camera),
        Parameter('camera_render_ground', value=False)]))
    if camera:
        from coman_valve_ros.nodes.perception_node import PerceptionNode
        ros.add(PerceptionNode(context=ros.context))
    walking = ros.add(WalkingNode(context=ros.context))
    helper = ros.make_node('bench_walking')
    client = helper.create_client(ResetWorld, names.SIM_RESET)
    if not camera:
        TruthValvePublisher(helper, sim)
    runs = []
    try:
        for i in range(args.runs):
            start = random_start(rng, camera)
            res = ros.call_service(client, reset_request(*start, seed=args.seed * 1000 + i), 10.0)
            if not res.success:
                runs.append({'run': i, 'error': res.message})
                continue
            runs.append(approach_once(ros, helper, sim, walking, i, start))
            if 'success' in runs[-1]:
                print(json.dumps(runs[-1]), file=sys.stderr)
    finally:
        ros.shutdown()
    print(json.dumps(summary(args.valve_source, runs), indent=1))

if __name__ == '__main__':
    main()
