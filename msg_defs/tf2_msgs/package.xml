<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <!-- Stand-in for ROS 2's own tf2_msgs where none is installed (the PyPI ROS wheels have none): the upstream
       definition of TFMessage, so /tf and /tf_static are wire-identical (same type hash) to a real install's.
       On a ROS 2 install, do not build this folder: the installed tf2_msgs serves. -->
  <name>tf2_msgs</name>
  <version>0.36.0</version>
  <description>tf2_msgs/TFMessage (the definition of ros2/geometry2), for the /tf and /tf_static topics.</description>
  <maintainer email="dev@coman-valve.invalid">coman_valve_ros developers</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>geometry_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
