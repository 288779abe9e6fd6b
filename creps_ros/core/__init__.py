"""Pure CREPS library: dual solver, upper- and lower-level policies, Algorithm 1.

numpy/scipy only. Nothing in this package imports rclpy or pybullet.
"""
