"""Pure PyBullet world of the COMAN valve-turning simulation (no rclpy): robot, valve, sensors."""
