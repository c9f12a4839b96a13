"""Walking placement (pure, no rclpy): flatWalk step planning, leg odometry and stance (placement) planning."""
