"""sim_node's parameters (pure: no rclpy): the spec, and the world configuration its values build.

Where a pure dataclass of the simulation holds a default (WorldConfig, CameraParams, HandParams, WalkerLimits,
WatchdogConfig, ValveParams), the spec reads it from the field (:func:`coman_valve_ros.params.from_field`); the
per-joint impedance tables and the initial posture come from world.py's ``DEFAULT_*`` tables. config/sim.yaml
repeats them (test/test_foundation_parameters.py checks YAML = spec = dataclass).
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..interfaces import ClockMode
from ..params import ParamSpec, build, from_field
from .camera import CameraParams
from .softhand import HandParams
from .valve import ValveParams, facing_rotation
from .walker import WalkerLimits
from .watchdog import WatchdogConfig
from .world import (DEFAULT_D, DEFAULT_D_MAX, DEFAULT_K, DEFAULT_K_MAX, DEFAULT_POSTURE, TORQUE_JOINTS,
                    WORLD_HALF_SIZE, WorldConfig)

#: ranges of a position in the world, as ResetWorld accepts them [m]
_WORLD = (-WORLD_HALF_SIZE, WORLD_HALF_SIZE)
#: stream of the sim's publication schedule -> its rate parameter [Hz sim] (0 = with every tick)
STREAM_RATES = {'clock': 'clock_rate', 'wrench': 'wrench_rate', 'imu': 'imu_rate', 'gt': 'ground_truth_rate',
                'cam': 'camera_rate', 'status': 'step_status_rate'}
#: camera parameters settable at run time -> the CameraParams field they set
CAMERA_RUNTIME_FIELDS = {'depth_min_range': 'min_range', 'depth_max_range': 'max_range',
                         'depth_noise_std_1m': 'depth_noise_std_1m', 'depth_dropout': 'depth_dropout',
                         'depth_baseline': 'baseline', 'depth_ir_focal_px': 'ir_focal_px',
                         'depth_disparity_step_px': 'disparity_step_px', 'depth_dark_luminance': 'dark_luminance',
                         'depth_dark_dropout': 'dark_dropout', 'depth_max_incidence_deg': 'max_incidence_deg',
                         'depth_flying_pixel_jump': 'flying_pixel_jump',
                         'depth_flying_pixel_rate': 'flying_pixel_rate'}
#: valve fields a spec configures (parameter name -> ValveParams field)
_VALVE_FIELDS = ('radius', 'tube_radius', 'friction_torque', 'spring_stiffness', 'viscous_damping')

_CLOCK = (
    ParamSpec('clock_mode', 'paced', "'paced' (real-time factor) or 'lockstep' (driven by the controller)",
              choices=tuple(m.value for m in ClockMode)),
    ParamSpec('real_time_factor', 1.0, 'paced mode: sim seconds per wall second; 0 = as fast as possible',
              range=(0.0, 100.0)),
    ParamSpec('steps_per_tick', 5, 'lockstep: physics steps per control tick (5 at 1 kHz = 200 Hz)',
              range=(1, 100), read_only=True),
    ParamSpec('lockstep_timeout', 2.0, 'lockstep: advance anyway if no command answers a tick', 's wall',
              range=(0.001, 600.0)),
    ParamSpec('lockstep_wait_for_controller', False, 'lockstep: do not start before a command publisher and a '
              'joint_states subscriber are matched (reproducible starts in tests)'),
    from_field(WorldConfig, 'physics_hz', 'physics and joint impedance rate', 'Hz', name='physics_rate',
               range=(200.0, 5000.0), read_only=True),
    ParamSpec('joint_states_rate', 500.0, 'paced mode: joint_states/wrench/clock rate (lockstep: per tick)',
              'Hz sim', range=(10.0, 1000.0), read_only=True),
    ParamSpec('clock_rate', 50.0, '/clock rate; 0 = with every joint_states tick. Every /clock costs each sim-time '
              "node a delivery, and controllers are ticked by joint_states stamps, not by /clock (nodes' sim-time "
              'clocks advance in steps of 1/clock_rate: 20 ms by default)', 'Hz sim', range=(0.0, 1000.0),
              read_only=True),
    ParamSpec('wrench_rate', 0.0, 'wrist F/T wrench rate; 0 = with every joint_states tick', 'Hz sim',
              range=(0.0, 1000.0), read_only=True),
    ParamSpec('imu_rate', 200.0, 'IMU rate', 'Hz sim', range=(1.0, 1000.0), read_only=True),
    ParamSpec('ground_truth_rate', 50.0, 'ground-truth topics rate', 'Hz sim', range=(1.0, 1000.0), read_only=True),
    ParamSpec('step_status_rate', 20.0, 'BaseStepStatus EXECUTING rate while walking', 'Hz sim',
              range=(1.0, 200.0), read_only=True),
)
_CAMERA = (
    ParamSpec('camera_enabled', True, 'render and publish the RGB-D camera'),
    ParamSpec('camera_rate', 10.0, 'camera rate (settable at run time: a frame costs ~25 ms of this process at '
              '320x240, so a pilot lowers it while the camera is not needed)', 'Hz sim', range=(0.5, 30.0)),
    from_field(CameraParams, 'width', 'image width (640x480 renders ~4x slower, see sim/README.md)', 'px',
               name='camera_width', range=(16, 1280), read_only=True),
    from_field(CameraParams, 'height', 'image height', 'px', name='camera_height', range=(16, 960),
               read_only=True),
    from_field(CameraParams, 'fov_vertical_deg', 'vertical field of view (Xtion-like 58x45 at 4:3)', 'deg',
               name='camera_fov_vertical_deg', range=(10.0, 120.0), read_only=True),
    from_field(CameraParams, 'render_ground', 'draw the floor in the camera images (false: white, NaN depth; '
               '~3.5x cheaper frames)', name='camera_render_ground'),
    from_field(CameraParams, 'min_range', 'nearer depth -> NaN', 'm', name='depth_min_range', range=(0.0, 10.0)),
    from_field(CameraParams, 'max_range', 'farther depth -> NaN', 'm', name='depth_max_range', range=(0.1, 20.0)),
    from_field(CameraParams, 'depth_noise_std_1m', 'depth noise std at 1 m (scales with z^2)', 'm',
               range=(0.0, 0.1)),
    from_field(CameraParams, 'depth_dropout', 'probability that a valid depth pixel is NaN', range=(0.0, 0.99)),
    from_field(CameraParams, 'baseline', 'structured light: projector to IR camera', 'm', name='depth_baseline',
               range=(0.01, 0.5)),
    from_field(CameraParams, 'ir_focal_px', 'structured light: IR camera focal length at its native 640x480', 'px',
               name='depth_ir_focal_px', range=(50.0, 5000.0)),
    from_field(CameraParams, 'disparity_step_px', 'disparity resolution (depth steps of z^2 step / (f b)); 0 = '
               'not quantised', 'px', name='depth_disparity_step_px', range=(0.0, 2.0)),
    from_field(CameraParams, 'dark_luminance', 'rendered luminance below which the IR pattern is lost',
               name='depth_dark_luminance', range=(0.0, 1.0)),
    from_field(CameraParams, 'dark_dropout', 'probability that a dark pixel returns no depth',
               name='depth_dark_dropout', range=(0.0, 1.0)),
    from_field(CameraParams, 'max_incidence_deg', 'surfaces seen more obliquely return no depth (90: no limit)',
               'deg', name='depth_max_incidence_deg', range=(1.0, 90.0)),
    from_field(CameraParams, 'flying_pixel_jump', 'depth edge: a neighbour this much farther, per metre of range',
               'm/m', name='depth_flying_pixel_jump', range=(0.001, 1.0)),
    from_field(CameraParams, 'flying_pixel_rate', 'probability that a pixel on a depth edge returns a depth in '
               'between (flying pixel)', name='depth_flying_pixel_rate', range=(0.0, 1.0)),
)
_WORLD_SETUP = (
    ParamSpec('diagnostics_period', 1.0, '/diagnostics period: controller link statistics (ticks and commands '
              'per second, fraction of ticks answered, command age and latency); 0 = off', 's wall',
              range=(0.0, 60.0), read_only=True),
    from_field(WorldConfig, 'gui', 'PyBullet GUI instead of DIRECT', read_only=True),
    from_field(WorldConfig, 'seed', 'random seed (sensor noise) of the initial world; ResetWorld sets its own',
               range=(0, 2 ** 31 - 1), read_only=True),
    ParamSpec('robot_start.x', 0.0, 'initial base x in world', 'm', range=_WORLD, read_only=True),
    ParamSpec('robot_start.y', 0.0, 'initial base y in world', 'm', range=_WORLD, read_only=True),
    ParamSpec('robot_start.yaw', 0.0, 'initial base yaw in world', 'rad', range=(-math.pi, math.pi), read_only=True),
    ParamSpec('valve.present', True, 'initial world has a valve', read_only=True),
    ParamSpec('valve.x', 1.0, 'default valve hub x in world', 'm', range=_WORLD, read_only=True),
    ParamSpec('valve.y', 0.0, 'default valve hub y in world', 'm', range=_WORLD, read_only=True),
    ParamSpec('valve.height', 0.85, 'default valve centre height', 'm', range=(0.6, 1.0), read_only=True),
    from_field(ValveParams, 'radius', 'default rim radius', 'm', name='valve.radius', range=(0.08, 0.25),
               read_only=True),
    from_field(ValveParams, 'tube_radius', 'rim tube radius', 'm', name='valve.tube_radius', range=(0.005, 0.03),
               read_only=True),
    from_field(ValveParams, 'friction_torque', 'default Coulomb friction', 'Nm', name='valve.friction_torque',
               range=(0.0, 100.0), read_only=True),
    from_field(ValveParams, 'spring_stiffness', 'default torsional spring', 'Nm/rad', name='valve.spring_stiffness',
               range=(0.0, 1000.0), read_only=True),
    from_field(ValveParams, 'viscous_damping', 'default viscous damping', 'Nm s/rad', name='valve.viscous_damping',
               range=(0.0, 100.0), read_only=True),
    from_field(WorldConfig, 'k_min', 'lower stiffness bound of every joint', 'Nm/rad', name='impedance.k_min',
               range=(0.0, 100.0), read_only=True),
    from_field(WorldConfig, 'd_min', 'lower damping bound of every joint', 'Nm s/rad', name='impedance.d_min',
               range=(0.0, 10.0), read_only=True),
)
_HAND_WALK_WATCHDOG = (
    from_field(HandParams, 'default_grip_force', 'grip force bound when SoftHandCommand.max_grip_force <= 0', 'N',
               name='hand.default_grip_force', range=(1.0, 200.0), read_only=True),
    from_field(HandParams, 'max_grip_force', 'upper bound on requested grip force', 'N', name='hand.max_grip_force',
               range=(1.0, 500.0), read_only=True),
    from_field(HandParams, 'time_constant', 'synergy first-order lag', 's', name='hand.time_constant',
               range=(0.01, 5.0), read_only=True),
    from_field(HandParams, 'grasp_threshold', 'synergy at/above which a grasp can be made',
               name='hand.grasp_threshold', range=(0.05, 1.0), read_only=True),
    from_field(HandParams, 'release_threshold', 'synergy below which a grasp is released',
               name='hand.release_threshold', range=(0.0, 1.0), read_only=True),
    from_field(HandParams, 'capture_distance', 'max rim distance from the palm centre to grasp', 'm',
               name='hand.capture_distance', range=(0.001, 0.1), read_only=True),
    from_field(HandParams, 'break_distance', 'grasp lost when its attachment points drift apart more', 'm',
               name='hand.break_distance', range=(0.005, 0.5), read_only=True),
    from_field(WalkerLimits, 'max_linear_velocity', 'base speed limit', 'm/s', name='walk.max_linear_velocity',
               range=(0.01, 2.0), read_only=True),
    from_field(WalkerLimits, 'max_linear_acceleration', 'base acceleration limit', 'm/s^2',
               name='walk.max_linear_acceleration', range=(0.01, 10.0), read_only=True),
    from_field(WalkerLimits, 'max_angular_velocity', 'base yaw rate limit', 'rad/s', name='walk.max_angular_velocity',
               range=(0.01, 5.0), read_only=True),
    from_field(WalkerLimits, 'max_angular_acceleration', 'base yaw acceleration limit', 'rad/s^2',
               name='walk.max_angular_acceleration', range=(0.01, 20.0), read_only=True),
    from_field(WalkerLimits, 'max_step_forward', 'larger |forward| per step is rejected', 'm',
               name='walk.max_step_forward', range=(0.01, 5.0), read_only=True),
    from_field(WalkerLimits, 'max_step_lateral', 'larger |lateral| per step is rejected', 'm',
               name='walk.max_step_lateral', range=(0.01, 5.0), read_only=True),
    from_field(WalkerLimits, 'max_step_rotate', 'larger |rotate| per step is rejected', 'rad',
               name='walk.max_step_rotate', range=(0.01, 3.2), read_only=True),
    from_field(WatchdogConfig, 'command_timeout', 'no valid JointImpedanceCommand for this long: hold the measured '
               'posture compliantly; 0 = watchdog off', 's sim', name='watchdog.command_timeout', range=(0.0, 60.0)),
    from_field(WatchdogConfig, 'hold_stiffness', "watchdog hold: K = min(commanded K, this), then clamped to the "
               "joint's bounds", 'Nm/rad', name='watchdog.hold_stiffness', range=(0.0, 1000.0)),
    from_field(WatchdogConfig, 'hold_damping', "watchdog hold damping (clamped to the joint's bounds)", 'Nm s/rad',
               name='watchdog.hold_damping', range=(0.0, 100.0)),
    ParamSpec('watchdog.resume_ramp', 0.5, 'after a hold, and for the first command after a ResetWorld, the '
              'set-point moves from the held (fresh) pose to the command over this time (soft start); 0 = at once',
              's sim', range=(0.0, 10.0)),
)


def _joint_tables() -> tuple[ParamSpec, ...]:
    """Per joint group (world.py's DEFAULT_* tables): bounds and initial gains; per joint: initial posture."""
    specs = []
    for group in DEFAULT_K_MAX:
        specs += [
            ParamSpec(f'impedance.k_max.{group}', DEFAULT_K_MAX[group], f'stiffness upper bound of {group}',
                      'Nm/rad', range=(0.0, 10000.0), read_only=True),
            ParamSpec(f'impedance.d_max.{group}', DEFAULT_D_MAX[group], f'damping upper bound of {group}',
                      'Nm s/rad', range=(0.0, 500.0), read_only=True),
            ParamSpec(f'impedance.k_default.{group}', DEFAULT_K[group], f'initial stiffness of {group}', 'Nm/rad',
                      range=(0.0, 10000.0), read_only=True),
            ParamSpec(f'impedance.d_default.{group}', DEFAULT_D[group], f'initial damping of {group}', 'Nm s/rad',
                      range=(0.0, 500.0), read_only=True)]
    specs += [ParamSpec(f'initial_posture.{j}', DEFAULT_POSTURE.get(j, 0.0), f'initial position of {j}', 'rad',
                        range=(-3.5, 3.5), read_only=True) for j in TORQUE_JOINTS]
    return tuple(specs)


PARAMETERS: tuple[ParamSpec, ...] = (*_CLOCK, *_CAMERA, *_WORLD_SETUP, *_HAND_WALK_WATCHDOG, *_joint_tables())


def robot_start(values: Mapping[str, Any]) -> tuple[float, float, float]:
    """Initial base x, y [m], yaw [rad] in world."""
    return (float(values['robot_start.x']), float(values['robot_start.y']), float(values['robot_start.yaw']))


def default_valve(values: Mapping[str, Any]) -> tuple[ValveParams | None, ValveParams, tuple[float, float, float]]:
    """The initial world's valve (None if ``valve.present`` is false), the default valve of a ResetWorld, and
    the default hub position [m]. Without an initial valve the ResetWorld default keeps the dataclass's tube
    radius, pose and rotation (only the radius and the dynamics come from the parameters)."""
    position = (float(values['valve.x']), float(values['valve.y']), float(values['valve.height']))
    valve = None
    if values['valve.present']:
        pos = np.array(position, dtype=float)
        rotation = tuple(map(tuple, facing_rotation(pos, np.array(robot_start(values)[:2]))))
        valve = build(ValveParams, values, PARAMETERS, position=tuple(pos), rotation=rotation)
    reset_default = valve or ValveParams(**{f: float(values[f'valve.{f}']) for f in _VALVE_FIELDS
                                            if f != 'tube_radius'})
    return valve, reset_default, position


def world_config(values: Mapping[str, Any], valve: ValveParams | None) -> WorldConfig:
    """The WorldConfig of parameter ``values`` ({name: value} of :data:`PARAMETERS`) with initial ``valve``."""
    groups = list(DEFAULT_K_MAX)

    def table(prefix: str) -> dict[str, float]:
        return {g: float(values[f'impedance.{prefix}.{g}']) for g in groups}

    return build(
        WorldConfig, values, PARAMETERS, valve=valve, camera=build(CameraParams, values, PARAMETERS),
        hand=build(HandParams, values, PARAMETERS), walker=build(WalkerLimits, values, PARAMETERS),
        robot_start=robot_start(values), k_max=table('k_max'), d_max=table('d_max'), k_default=table('k_default'),
        d_default=table('d_default'), posture={j: float(values[f'initial_posture.{j}']) for j in TORQUE_JOINTS})


def watchdog_config(values: Mapping[str, Any]) -> WatchdogConfig:
    """The controller watchdog's configuration of parameter ``values``."""
    return build(WatchdogConfig, values, PARAMETERS)
