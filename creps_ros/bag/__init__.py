"""rosbag2-compatible MCAP bags (ROS 2 Jazzy layout) without rclpy.

* :mod:`~creps_ros.bag.writer` — :class:`BagWriter`: serialized CDR in, ``metadata.yaml`` +
  split, chunk-compressed ``.mcap`` files out, crash-tolerant;
* :mod:`~creps_ros.bag.reader` — :class:`BagReader`: messages of a bag directory or file,
  every problem reported with file and byte offset (:class:`BagError`);
* :mod:`~creps_ros.bag.recover` — ``reindex``: a killed recorder's bag made readable;
* :mod:`~creps_ros.bag.info` — what a bag holds (``bag_tool info``, :mod:`creps_ros.cli.bag_tool`).

The learner's episode dataset from a bag is :mod:`creps_ros.learning.bag_episodes`.

The ROS side (recording from and replaying to a live graph) is in
``creps_ros.nodes.bag_record`` and ``creps_ros.nodes.bag_replay``.
"""

from creps_ros.bag.errors import BagError
from creps_ros.bag.reader import BagMessage, BagReader
from creps_ros.bag.writer import BagWriter

__all__ = ["BagError", "BagMessage", "BagReader", "BagWriter"]
