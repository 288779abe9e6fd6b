"""ROS 2 adapters (the only place rclpy is imported): thin nodes around the core."""
