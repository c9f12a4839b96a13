"""The public contract in code: topic, service and action names, frames, and joint names.

Pure module (no rclpy). Every node and test takes names from here so that a rename is one edit.
Topic names are part of the public interface documented in README.md; do not change them lightly.
"""
from __future__ import annotations

NAMESPACE = '/coman'

# --- Topics -------------------------------------------------------------------------------------
JOINT_STATES = '/coman/joint_states'                      # sensor_msgs/JointState, sim -> all
JOINT_IMPEDANCE_CMD = '/coman/joint_impedance_cmd'        # coman_valve_msgs/JointImpedanceCommand -> sim
HANDS_COMMAND = '/coman/hands/command'                    # coman_valve_msgs/SoftHandCommand -> sim
WRIST_WRENCH = {'left': '/coman/wrist/left/wrench',       # geometry_msgs/WrenchStamped, sim -> all
                'right': '/coman/wrist/right/wrench'}
IMU = '/coman/imu'                                        # sensor_msgs/Imu
CAMERA_COLOR = '/coman/camera/color/image_raw'            # sensor_msgs/Image rgb8
CAMERA_DEPTH = '/coman/camera/depth/image_raw'            # sensor_msgs/Image 32FC1 [m], NaN = no return
CAMERA_INFO = '/coman/camera/color/camera_info'           # sensor_msgs/CameraInfo (depth is registered)
VALVE_DATA = '/coman/valve/data'                          # coman_valve_msgs/ValveData (frame torso)
PERCEPTION_OVERLAY = '/coman/perception/overlay'          # sensor_msgs/Image rgb8
WALK_COMMAND = '/coman/walk/command'                      # coman_valve_msgs/FlatWalkCommand
WALK_STATE = '/coman/walk/state'                          # coman_valve_msgs/WalkingState (latched)
WALK_ODOMETRY = '/coman/walk/odometry'                    # nav_msgs/Odometry (walking node's estimate)
BASE_STEP = '/coman/base/step'                            # coman_valve_msgs/BaseStep, walking -> sim
BASE_STEP_STATUS = '/coman/base/step_status'              # coman_valve_msgs/BaseStepStatus, sim -> walking
MANIPULATION_SWITCH = '/coman/manipulation/switch'        # std_msgs/String: "start" | "stop"
MANIPULATION_COMMAND = '/coman/manipulation/command'      # coman_valve_msgs/ManipulationCommand
MANIPULATION_STATE = '/coman/manipulation/state'          # coman_valve_msgs/ManipulationState (latched)
ARM_TARGETS = '/coman/manipulation/arm_targets'           # coman_valve_msgs/ArmTargets, manip -> planner
IMPEDANCE_STATE = '/coman/impedance/state'                # coman_valve_msgs/ImpedanceState
MARKERS = '/coman/markers'                                # visualization_msgs/MarkerArray, markers_node -> viewers
IMPEDANCE_FAULT = '/coman/impedance/fault'                # std_msgs/String (latched): safety stop reason, '' = ok
CLOCK = '/clock'                                          # rosgraph_msgs/Clock, sim -> all
# Ground truth: tests and benchmarks only. No robot node subscribes to these.
GROUND_TRUTH_PREFIX = '/coman/sim/ground_truth'
GROUND_TRUTH_VALVE = '/coman/sim/ground_truth/valve'      # coman_valve_msgs/ValveGroundTruth
GROUND_TRUTH_BASE = '/coman/sim/ground_truth/base_pose'   # geometry_msgs/PoseStamped (world)

# --- Services and actions -----------------------------------------------------------------------
SIM_RESET = '/coman/sim/reset'                            # coman_valve_msgs/srv/ResetWorld
SIM_SET_VALVE_DYNAMICS = '/coman/sim/set_valve_dynamics'  # coman_valve_msgs/srv/SetValveDynamics
WALK_APPROACH_VALVE = '/coman/walk/approach_valve'        # coman_valve_msgs/action/ApproachValve

# --- Frames -------------------------------------------------------------------------------------
FRAME_WORLD = 'world'       # simulator only
FRAME_BASE = 'base'         # the waist (floating base), x forward, z up
FRAME_TORSO = 'torso'       # paper's Sigma_t: torso link after WaistYaw, x forward, y left, z up
FRAME_CAMERA = 'camera'     # optical: z forward, x right, y down
FRAME_LEFT_HAND = 'left_hand'
FRAME_RIGHT_HAND = 'right_hand'

# --- Joints (COMAN naming) ----------------------------------------------------------------------
WAIST_JOINTS = ('WaistLat', 'WaistSag', 'WaistYaw')
ARM_JOINT_SUFFIXES = ('ShSag', 'ShLat', 'ShYaw', 'Elbj', 'ForearmPlate', 'Wrj1', 'Wrj2')
LEFT_ARM_JOINTS = tuple('L' + s for s in ARM_JOINT_SUFFIXES)
RIGHT_ARM_JOINTS = tuple('R' + s for s in ARM_JOINT_SUFFIXES)
ARM_JOINTS = {'left': LEFT_ARM_JOINTS, 'right': RIGHT_ARM_JOINTS}
LEG_JOINT_SUFFIXES = ('HipSag', 'HipLat', 'HipYaw', 'KneeSag', 'AnkLat', 'AnkSag')
LEFT_LEG_JOINTS = tuple('L' + s for s in LEG_JOINT_SUFFIXES)
RIGHT_LEG_JOINTS = tuple('R' + s for s in LEG_JOINT_SUFFIXES)
NECK_JOINTS = ('NeckYawj', 'NeckPitchj')
# The 31 actuated joints of COMAN (6 per leg, 3 waist, 7 per arm, 2 neck).
ROBOT_JOINTS = (*WAIST_JOINTS, *LEFT_LEG_JOINTS, *RIGHT_LEG_JOINTS, *LEFT_ARM_JOINTS,
                *RIGHT_ARM_JOINTS, *NECK_JOINTS)
# SoftHand synergy positions reported in /coman/joint_states [0..1] (not impedance-controlled joints).
HAND_SYNERGY_JOINTS = {'left': 'LSoftHandSynergy', 'right': 'RSoftHandSynergy'}

MANIPULATION_SWITCH_WORDS = ('start', 'stop')
SIM_WATCHDOG = '/coman/sim/watchdog'                      # std_msgs/String (latched): ok|disabled|tripped: why
# ROS conventions (REP 105; robot_state_publisher's and tf2's topics): the URDF, and the frames of the robot
ROBOT_DESCRIPTION = '/robot_description'                  # std_msgs/String (latched): the URDF text
TF = '/tf'                                                # tf2_msgs/TFMessage: the moving joints' transforms
TF_STATIC = '/tf_static'                                  # tf2_msgs/TFMessage (latched): the fixed joints'
FRAME_VALVE_ESTIMATE = 'valve_estimate'                   # perception's valve frame (ValveData.center), in torso
SIM_CLOCK_MODE = '/coman/sim/clock_mode'                  # std_msgs/String (latched): interfaces.ClockMode
# diagnostic_msgs/DiagnosticArray, sim -> users: controller link statistics (1 Hz wall, see simulation/link_stats.py)
DIAGNOSTICS = '/diagnostics'
