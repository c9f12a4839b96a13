"""coman_valve_ros: compliant dual-arm valve turning for a COMAN-like humanoid (Ajoudani et al.).

Layers (see README):
- ``core``, ``perception``, ``walking``, ``manipulation``, ``simulation``, ``recording``: pure modules,
  no rclpy import, testable without ROS.
- ``nodes``: thin rclpy shells, one Node class per file.
- ``tools``: executables for people (scenario runner, pilot CLI, bag replay, bag plots).
"""
