"""The package's layers, lowest first: a module may import only from its own layer or
below, and the third-party stacks only from the layer that adapts them upwards.

``test/test_layers.py`` parses every import in the package and fails on an edge that
points upwards. Within a layer, packages are independent unless listed in
``SAME_LAYER_IMPORTS``.
"""

from __future__ import annotations

#: (layer name, the packages or top-level modules of creps_ros in it), lowest first
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("common", ("common", "layers")),
    ("core", ("core",)),
    ("perception and recording", ("perception", "bag")),
    ("simulation", ("sim",)),
    ("safety, control and learning", ("safety", "control", "learning")),
    ("experiments", ("experiments",)),
    ("ROS adapters", ("nodes",)),
    ("bring-up and tools", ("bringup", "cli", "bench", "__main__")),
)

#: allowed imports between packages of the same layer (importer -> imported)
SAME_LAYER_IMPORTS: frozenset[tuple[str, str]] = frozenset({
    ("control", "safety"),      # the loop verifies the gate's certificates
    ("learning", "safety"),     # the learner signs candidates, checks verdicts, runs the
                                # cautious simulator in its simulation phase
    ("bench", "bringup"),       # benchmarks start the graph the way users do
    ("bench", "cli"),
    ("__main__", "cli"),
    ("__main__", "bringup"),
    ("bringup", "cli"),
})

#: third-party stacks and the lowest layer allowed to import them
THIRD_PARTY_FLOOR: dict[str, str] = {
    "rclpy": "ROS adapters",
    "std_msgs": "ROS adapters",
    "sensor_msgs": "ROS adapters",
    "nav_msgs": "ROS adapters",
    "geometry_msgs": "ROS adapters",
    "tf2_msgs": "ROS adapters",
    "std_srvs": "ROS adapters",
    "rosgraph_msgs": "ROS adapters",
    "diagnostic_msgs": "ROS adapters",
    "visualization_msgs": "ROS adapters",
    "builtin_interfaces": "ROS adapters",
    "creps_ros_interfaces": "ROS adapters",
    "pybullet": "simulation",
    "octomap": "perception and recording",
    "mcap": "perception and recording",
    "mcap_ros2": "perception and recording",
    "yaml": "common",
    "matplotlib": "safety, control and learning",
}
