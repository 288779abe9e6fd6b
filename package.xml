<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>creps_ros</name>
  <version>0.1.0</version>
  <description>
    Constrained Relative Entropy Policy Search (CREPS) for safe autonomous flipper control of
    a tracked search-and-rescue rover: CREPS library, cautious PyBullet simulator, and ROS 2
    nodes (flipper controller, safety gate, learner, simulated rover).
  </description>
  <maintainer email="creps-ros@example.org">creps_ros developers</maintainer>
  <license>BSD-3-Clause</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>action_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>creps_ros_interfaces</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-pil</exec_depend>
  <exec_depend>python3-lz4</exec_depend>
  <exec_depend>python3-zstandard</exec_depend>
  <!-- pip-only: pybullet (imports pybullet, pybullet_utils), octomap-python (octomap),
       mcap, mcap-ros2-support (mcap_ros2), cma (the experiment's CMA-ES arm), ray
       (optional executor); tests: cvxpy-base, clarabel, rosbags. Pinned in
       requirements*.txt: pip install -r requirements.txt -r requirements-test.txt.
       test/test_package_xml.py checks this list against the imports. -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
