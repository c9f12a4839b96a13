"""What a mission is asked (:class:`ScenarioConfig`, and the ResetWorld request it makes) and what it reports
(:class:`MissionResult`, written as summary.json beside the bag)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: A mission succeeds when the valve (ground truth) turned at least the target minus this [deg].
ANGLE_TOLERANCE_DEG = 5.0


class MissionFailed(RuntimeError):
    """The mission stopped; the message says where and why."""


@dataclass
class ScenarioConfig:
    """One mission. Distances [m], angles [deg] (human-facing), friction [Nm], spring [Nm/rad]."""

    valve_distance: float = 1.5      # valve centre from the robot's start, horizontal [m]
    valve_bearing: float = 15.0      # direction of the valve seen from the start, left positive [deg]
    valve_height: float = 0.69       # valve centre above ground [m] (torso height: where 90 deg turns fit)
    valve_radius: float = 0.15       # rim radius [m]
    valve_face_yaw: float = 0.0      # valve face turned away from the start direction [deg]
    friction: float = 2.0            # Coulomb friction torque of the valve joint [Nm]
    spring: float = 0.0              # torsional spring [Nm/rad]
    valve_material: str = 'red'      # rim paint: red | grey | black | yellow (simulation/scene.py)
    scene: str = 'open'              # open | wall | cluttered_wall
    clutter_seed: int = 0            # layout of the clutter and the light of the wall scenes
    mask_source: str = 'colour'      # perception_node's candidate pixels: colour | depth | both
    start_x: float = 0.0             # robot base start in world [m]
    start_y: float = 0.0
    start_yaw: float = 0.0           # [deg]
    target_angle: float = 360.0      # total valve opening to reach [deg]
    rotate_step: float = 60.0        # valve rotation per Reach-Grasp-Rotate-Release-Disengage cycle [deg]
                                     # (60: with 3 spokes the hands meet the same spoke pattern each cycle);
                                     # halved (down to min_rotate_step) while no stance allows it
    min_rotate_step: float = 20.0    # [deg]
    grasp_retries: int = 3           # grasp attempts after one that ended back in 'reached'
    max_reapproaches: int = 2        # when a cycle's grasps all failed: back off, look again, approach anew
    reapproach_backoff: float = 0.5  # [m] walked backwards before a re-approach (the camera sees the valve again)
    max_faults: int = 3              # safety faults acknowledged ('start') and recovered from per mission
    seed: int = 1
    gui: bool = False
    processes: bool = False
    record: bool = True
    record_all: bool = False         # camera streams at full rate too
    camera_record_rate: float = 1.0  # [Hz] camera streams in the default bag
    camera_rate_manipulating: float = 1.0   # [Hz] sim camera while manipulating (0: unchanged). At the stance
                                     # the valve is below the camera's view and perception is not needed; a
                                     # frame costs the sim ~25 ms (~1/4 of the loop at 10 Hz)
    run_name: str = ''
    bags_dir: str = 'bags'
    clock_mode: str = 'lockstep'     # lockstep: as fast as the nodes keep up; paced: real time
    real_time_factor: float = 1.0
    domain_id: int = -1              # ROS_DOMAIN_ID of the mission's nodes; -1: $ROS_DOMAIN_ID if set, else a
                                     # free one (two missions on one machine must not hear each other's /clock)
    mission_timeout: float = 900.0   # [s] of wall time
    step_timeout: float = 240.0      # [s] of wall time per primitive
    progress: bool = True
    plots: bool = True
    after_death: float = 3.0         # [s sim] after a node died, the others keep running this long, so the
                                     # bag records how the robot comes to rest (bounded in wall time)
    console: bool = False            # serve the web pilot console (console_node) during the mission
    console_port: int = 8080         # its TCP port (0: a free one)
    screenshots: bool = False        # console screenshots at three phases into <bag>/screenshots (a console too)

    def valve_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The valve centre [m] and rotation (columns x, y, z; z out of the face, toward the start position turned
        by valve_face_yaw) in the world, from distance / bearing / height / face yaw."""
        direction = math.radians(self.start_yaw) + math.radians(self.valve_bearing)
        centre = np.array([self.start_x + self.valve_distance * math.cos(direction),
                           self.start_y + self.valve_distance * math.sin(direction), self.valve_height])
        facing = direction + math.pi + math.radians(self.valve_face_yaw)
        z_axis = np.array([math.cos(facing), math.sin(facing), 0.0])
        x_axis = np.cross([0.0, 0.0, 1.0], z_axis)
        x_axis /= np.linalg.norm(x_axis)
        y_axis = np.cross(z_axis, x_axis)
        return centre, np.column_stack([x_axis, y_axis, z_axis])

    def world_request(self) -> Any:
        """The ResetWorld request for this mission (valve pose from :meth:`valve_pose`)."""
        from geometry_msgs.msg import Pose2D

        from coman_valve_msgs.srv import ResetWorld
        from coman_valve_ros.core.rotations import matrix_to_quaternion

        centre, rotation = self.valve_pose()
        qx, qy, qz, qw = matrix_to_quaternion(rotation)
        request = ResetWorld.Request()
        request.valve_pose.position.x, request.valve_pose.position.y, request.valve_pose.position.z = map(
            float, centre)
        request.valve_pose.orientation.x = qx
        request.valve_pose.orientation.y = qy
        request.valve_pose.orientation.z = qz
        request.valve_pose.orientation.w = qw
        request.valve_radius = float(self.valve_radius)
        request.stand_height = float(self.valve_height)
        request.friction_torque = float(self.friction)
        request.spring_stiffness = float(self.spring)
        request.viscous_damping = -1.0
        request.robot_start = Pose2D(x=float(self.start_x), y=float(self.start_y),
                                     theta=math.radians(self.start_yaw))
        request.seed = int(self.seed)
        request.valve_material, request.scene, request.clutter_seed = self.valve_material, self.scene, self.clutter_seed
        return request


@dataclass
class MissionResult:
    """Summary of one mission (also written as summary.json beside the bag)."""

    success: bool = False
    failure_reason: str = ''
    angle_turned_deg: float = 0.0            # ground truth valve angle change [deg]
    angle_commanded_deg: float = 0.0         # the module's Rotates completed, as commanded [deg]
    angle_measured_deg: float = 0.0          # what the module measured turned with its hands [deg]
    target_angle_deg: float = 0.0
    cycles: int = 0
    grasp_retries: int = 0
    reapproaches: list[str] = field(default_factory=list)   # why each re-approach was made
    faults: list[str] = field(default_factory=list)  # safety faults recovered from (cycle, primitive: reason)
    peak_force_hand_y: dict[str, float] = field(default_factory=dict)  # [N] per arm, during rotate
    peak_force_hand_z: dict[str, float] = field(default_factory=dict)
    k_x_d_final: float = float('nan')        # [N/m] at the end of the last rotate
    k_x_d_peak: float = float('nan')
    sim_time: float = 0.0                    # [s]
    wall_time: float = 0.0                   # [s]
    real_time_factor: float = 0.0
    approach: dict[str, Any] = field(default_factory=dict)
    dead_nodes: list[str] = field(default_factory=list)
    node_exit_codes: dict[str, int] = field(default_factory=dict)   # --processes: each node's exit status at the
                                             # end (0 = clean; -9 = SIGKILLed after not exiting on SIGINT)
    search_turns_deg: list[float] = field(default_factory=list)  # turns in place made to find the valve [deg]
    domain_id: int = -1                      # ROS_DOMAIN_ID the mission ran on
    bag: str = ''
    plots: list[str] = field(default_factory=list)
    #: median realized / desired translational stiffness during Rotate, per arm and hand axis [-] (from the bag)
    stiffness_ratio_rotate: dict[str, dict[str, float]] = field(default_factory=dict)
    #: hand position errors |p_d - p_m| [mm] at the end of each Reach and during Rotate (tools.hand_errors)
    hand_position_error: dict[str, Any] = field(default_factory=dict)
    console_url: str = ''                    # where the console was served ('' = no console)
    screenshots: list[str] = field(default_factory=list)     # console screenshots saved (--screenshots)
    config: dict[str, Any] = field(default_factory=dict)
