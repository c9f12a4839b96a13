"""Test support: a private rclpy Context with its executor, and bounded waits (see ros_harness)."""
