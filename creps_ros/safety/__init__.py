"""Safety plumbing shared by the gate and the controller (no rclpy): certificates."""
