"""The learner's logic and state (no rclpy): what the learner node runs."""
