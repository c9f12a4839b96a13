# robot_state_node defaults (coman_valve_ros/nodes/robot_state_node.py PARAMETERS; test/test_foundation_parameters.py
# checks they agree). Run: robot_state_node --ros-args --params-file config/robot_state.yaml
robot_state_node:
  ros__parameters:
    use_sim_time: true
    urdf_path: ''                       # the robot's URDF; '' = the package's sim/coman.urdf
    publish_rate: 50.0                  # [Hz sim] /tf rate (at most one per joint_states)
