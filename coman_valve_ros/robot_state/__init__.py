"""The robot's frames as ROS tools expect them (pure, no rclpy): the URDF's joint tree for /tf and /tf_static
(:mod:`.urdf_tree`, what robot_state_publisher computes) and a TF buffer that answers look-ups from recorded
transforms (:mod:`.tf_buffer`, what tf2 does), so a bag alone gives the frames at any time."""
