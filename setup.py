"""ament_python package definition for creps_ros.

colcon installs console scripts into lib/creps_ros (see setup.cfg) so that
``ros2 run creps_ros <node>`` finds them; pip installs the same entry points into
the environment's bin/.
"""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "creps_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        # parameters, and the RViz and Foxglove layouts
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.rviz")
         + glob("config/*.json")),
        (f"share/{PACKAGE}/urdf", glob("urdf/*.urdf")),
        (f"share/{PACKAGE}/config/policies", glob("config/policies/*.json")),
        (f"share/{PACKAGE}/launch_scripts", glob("launch_scripts/*")),
    ],
    install_requires=["setuptools"],
    extras_require={"ray": ["ray==2.60.0"]},
    zip_safe=True,
    maintainer="creps_ros developers",
    maintainer_email="creps-ros@example.org",
    description="Constrained REPS for safe flipper control of a tracked rover (ROS 2 Jazzy).",
    license="BSD-3-Clause",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "creps_demo = creps_ros.bringup.demo:main",
            "creps_learn = creps_ros.cli.learn:main",
            "creps_experiment = creps_ros.cli.experiment:main",
            "creps_launch = creps_ros.bringup.runner:main",
            "flipper_controller = creps_ros.nodes.flipper_controller:main",
            "safety_gate = creps_ros.nodes.safety_gate:main",
            "learner = creps_ros.nodes.learner:main",
            "sim_rover = creps_ros.nodes.sim_rover:main",
            "bag_record = creps_ros.nodes.bag_record:main",
            "bag_replay = creps_ros.nodes.bag_replay:main",
            "bag_tool = creps_ros.cli.bag_tool:main",
        ],
    },
)
