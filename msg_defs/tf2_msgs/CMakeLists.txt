cmake_minimum_required(VERSION 3.16)
project(tf2_msgs C CXX)

# Only TFMessage, the message of /tf and /tf_static, with the upstream definition (ros2/geometry2): built
# where no tf2_msgs is installed (the venv of the PyPI ROS wheels). A ROS 2 install has its own.
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)

include(${CMAKE_CURRENT_SOURCE_DIR}/../cmake/fix_wheel_python_includes.cmake)
coman_fix_wheel_python_includes()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES geometry_msgs
)

include(${CMAKE_CURRENT_SOURCE_DIR}/../cmake/fix_wheel_python_includes.cmake)
coman_fix_wheel_python_includes()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
