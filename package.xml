<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>coman_valve_ros</name>
  <version>0.1.0</version>
  <description>Compliant dual-arm valve turning for a COMAN-like humanoid (Ajoudani et al.): PyBullet
    simulation with 1 kHz joint impedance, RGB-D valve perception, flatWalk placement, the valveTurnModule
    state machine, the paper's impedance planner (Eqs. 1-8), MCAP recording and replay.</description>
  <maintainer email="dev@coman-valve.invalid">coman_valve_ros developers</maintainer>
  <license>Apache-2.0</license>

  <!-- 7.1.4: the first Jazzy rclpy with rclpy.experimental.EventsExecutor, which every node spins on -->
  <exec_depend version_gte="7.1.4">rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>coman_valve_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>pinocchio</exec_depend>
  <!-- Not in rosdep's keys (or without their Python module there): pybullet, qpsolvers, proxsuite, mcap,
       mcap-ros2-support. On a ROS install: pip install -r requirements-ros.txt (see README). -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
