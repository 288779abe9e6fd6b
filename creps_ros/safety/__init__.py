"""Safety plumbing shared by the gate, the controller and the learner (no rclpy):
certificates, signed candidates and verdicts."""
