"""Manipulation layer (pure, no rclpy): valveTurnModule's state machine and phase motion generation."""
