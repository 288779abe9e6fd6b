"""creps_ros: Constrained Relative Entropy Policy Search for safe flipper control.

Layers (imports point downwards only): ``nodes`` (rclpy adapters) -> ``bag``,
``perception``, ``sim`` -> ``core`` (numpy/scipy only).
"""

__version__ = "0.1.0"
