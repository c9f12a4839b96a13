cmake_minimum_required(VERSION 3.16)
project(coman_valve_msgs C CXX)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(action_msgs REQUIRED)

# The PyPI ROS wheels export Python include paths of the machine that built them; repoint
# them at this interpreter's headers. A no-op on an apt or source install of ROS 2.
include(cmake/fix_wheel_python_includes.cmake)
coman_fix_wheel_python_includes()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ValveData.msg"
  "msg/ValveGroundTruth.msg"
  "msg/JointImpedanceCommand.msg"
  "msg/SoftHandCommand.msg"
  "msg/FlatWalkCommand.msg"
  "msg/BaseStep.msg"
  "msg/BaseStepStatus.msg"
  "msg/WalkingState.msg"
  "msg/ManipulationCommand.msg"
  "msg/ManipulationState.msg"
  "msg/ArmTargets.msg"
  "msg/ArmImpedance.msg"
  "msg/ImpedanceState.msg"
  "srv/ResetWorld.srv"
  "srv/SetValveDynamics.srv"
  "action/ApproachValve.action"
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs action_msgs
)

# The PyPI ROS 2 wheels export Python include paths of the machine that built them; repoint
# them at this interpreter's headers. Runs after rosidl_generate_interfaces so that the targets it
# imports (service_msgs, action_msgs, ...) are fixed too. A no-op on an apt or source install of ROS 2.
include(cmake/fix_wheel_python_includes.cmake)
coman_fix_wheel_python_includes()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
