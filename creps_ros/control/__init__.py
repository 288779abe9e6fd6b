"""Flipper control logic (no rclpy): what the controller node runs each step."""
